"""The record of a flight the emulator flew: its telemetry (GLOBAL_POSITION_INT, SERVO_OUTPUT_RAW
at 20 Hz as the links ask, packed and logged as a vehicle-<sysid>.tlog) against what the emulated
vehicle knows, its tank's use and its own position and pump output at every 0.05 s physics step."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import box

from cropduster.link.codec import new_mavlink
from cropduster.link.tlog import TlogWriter
from cropduster.record.as_applied import build_as_applied
from cropduster.record.calibration import FlowCalibration
from cropduster.record.flightlog import DroneLog
from cropduster.record.job import FlowModel, Job
from cropduster.record.record import make_record, read_run
from cropduster_sim.emulator import DEFAULT_HOME
from cropduster_sim.testing import Direct, M, spray_drone

VELOCITY = 0b110111000111  # SET_POSITION_TARGET_LOCAL_NED: velocity only
WALL0_S = 1_798_000_000.0


class LoggedFlight:
    """One emulated spray drone driven directly, its telemetry logged as the link logs it, and
    its true state (t, east, north, pump PWM) kept at every physics step: the PWM the step that
    ends at t pumped at (a command lands between steps; the next step's tank draws by it)."""

    def __init__(self, run: Path, sysid: int = 1) -> None:
        self.d = Direct(params=spray_drone())
        for mid in (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW):
            assert self.d.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 50_000) == M.MAV_RESULT_ACCEPTED
        self.enc = new_mavlink(self.d.v.sysid, 1)
        self.tlog = TlogWriter(run / f"vehicle-{self.d.v.sysid}.tlog")
        self.truth: list[tuple[float, float, float, float]] = []
        self.d.run = self.run  # type: ignore[method-assign]

    def run(self, secs: float) -> None:
        v = self.d.v
        end = v.t + secs
        while v.t < end - 1e-9:
            v.update(min(v.t + 0.05, end))
            self.truth.append((v.t, v.e, v.n, float(v.servo[9])))
            n = len(self.d.ch.out)
            v.emit(self.d.ch)
            for m in self.d.ch.out[n:]:
                self.tlog.write(bytes(m.pack(self.enc)), t_s=WALL0_S + v.t)

    def fly(self, ve: float, vn: float, seconds: float) -> None:
        for _ in range(int(seconds / 0.5)):  # a velocity stream (GUID_TIMEOUT is 3 s)
            self.d.local(0, 0, 0, mask=VELOCITY, vn=vn, ve=ve)
            self.d.run(0.5)

    def pump(self, pwm: int) -> None:
        assert self.d.command(M.MAV_CMD_DO_SET_SERVO, 9, pwm) == M.MAV_RESULT_ACCEPTED


def the_job(f: LoggedFlight, no_spray=()) -> Job:
    """The job the emulated pump calibrates to: linear, 0 at 1000 us, SIM_PUMP_LPS at 2000 us."""
    lps = f.d.v.params["SIM_PUMP_LPS"]
    cal = FlowCalibration((1000.0, 2000.0), (0.0, 60.0 * lps))
    return Job(
        "emulated", box(-40, -40, 120, 120), DEFAULT_HOME, FlowModel(cal), 10.0, no_spray=tuple(no_spray)
    )


def flight(tmp_path: Path, legs) -> LoggedFlight:
    f = LoggedFlight(tmp_path)
    f.d.fly(4.0)
    for pwm, ve, vn, seconds in legs:
        f.pump(pwm)
        f.fly(ve, vn, seconds)
    f.pump(1000)
    f.fly(0, 0, 3)
    f.tlog.close()
    return f


def test_the_litres_are_the_tanks_use_and_the_cells_the_vehicles_truth(tmp_path):
    f = flight(tmp_path, [(1500, 0.0, 4.0, 20.0), (1800, 3.0, 0.0, 10.0), (1300, 0.0, -4.0, 15.0)])
    job = the_job(f)
    rec = make_record(tmp_path, job)
    used = f.d.v.sprayed_l
    assert used > 1.0 and f.d.v.tank_l == pytest.approx(f.d.v.params["SIM_TANK_L"] - used)
    assert rec["total_l"] == pytest.approx(used, rel=0.02)
    t, e, n, pwm = np.array(f.truth).T
    pumped_from = np.append(pwm[1:], pwm[-1])  # each step's PWM from the step's start on
    truth = build_as_applied(
        [DroneLog.from_local(1, DEFAULT_HOME, t, np.column_stack([e, n]), pumped_from)], job
    )
    mapped = build_as_applied(read_run(tmp_path, job), job)
    assert truth.total_l == pytest.approx(used, rel=0.01)
    assert mapped.grid.shape == truth.grid.shape
    cells = truth.grid.l_ha > 1.0
    assert cells.sum() > 300
    err = np.abs(mapped.grid.l_ha[cells] / truth.grid.l_ha[cells] - 1)
    # measured: median 0.2 %, 99.8 % of cells within 5 %, the worst 7 % (the one cell over 5 %,
    # at the turn north to east where the pump changes too: the boom's direction from the
    # reported velocity and from the true track part there)
    assert (err < 0.05).mean() >= 0.99 and err.max() < 0.10
    assert rec["outside_field_l"] == 0.0 and rec["findings"] == []


def test_a_drone_pushed_off_course_is_measured_and_named(tmp_path):
    zone = box(-20, 30, 20, 50)
    f = flight(tmp_path, [(1500, 0.0, 4.0, 20.0), (1500, 4.0, 0.0, 40.0)])  # north, east off the field
    rec = make_record(tmp_path, the_job(f, no_spray=[zone]))
    assert rec["total_l"] == pytest.approx(f.d.v.sprayed_l, rel=0.02)
    assert rec["no_spray_l"] > 0.1 and rec["outside_field_l"] > 0.1
    assert any(s.startswith("drone 1:") and "outside the field" in s for s in rec["findings"])
    assert any(s.startswith("drone 1:") and "no-spray" in s for s in rec["findings"])
