"""PX4 SITL against the emulator's PX4 flavour on the same mission: the planner-visible figures
of a run directory's vehicle-N.tlog (take-off time, OFFBOARD entry, tracking error, pump
readback, RTL), printed per vehicle, on the vehicle's clock (time_boot_ms).

    python bench/px4_differential.py rows RUN_DIR [RUN_DIR ...]
    python bench/px4_differential.py emulator OUT_DIR [--drones 2] [--speedup 3] [--set K=V ...]
    python bench/px4_differential.py probe CONN [--out ROWS.json]

``probe`` flies one PX4 vehicle by a pymavlink script (bench/px4_probe.py): modes and their
custom_mode, take-off and goto, OFFBOARD loss, LAND to disarmed, re-arming after it, parameter
defaults. PX4 SITL: `udpin:127.0.0.1:14540` (PWM_MAIN_FUNC9 = 301 for the pump row); the
emulator: `cropduster_sim --autopilot px4 --base-port 5760`, then `tcp:127.0.0.1:5760`.

``emulator`` flies the demo mission's first N drones on `cropduster_sim --autopilot px4` with
`cropduster fly --autopilot px4` (its world in-process) and prints the truth's final/peak; a
`demo --px4-sitl` run directory is the PX4 side (sim/README.md#emulator-vs-px4-sitl).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import time
from pathlib import Path

from pymavlink import mavutil

MAIN_OFFBOARD, MAIN_AUTO = 6, 4
SUB_TAKEOFF, SUB_RTL = 2, 5
ARMED = 128


def mode(custom_mode: int) -> tuple[int, int]:
    """PX4's (main, sub) mode of a HEARTBEAT custom_mode (main << 16 | sub << 24)."""
    return custom_mode >> 16 & 0xFF, custom_mode >> 24 & 0xFF


def rows(tlog: Path) -> dict[str, float]:
    """The figures of one vehicle's tlog (NaN where the run never got there)."""
    c = mavutil.mavlink_connection(str(tlog))
    boot = math.nan
    sysid = None
    armed_at = takeoff_done = offboard_at = rtl_at = disarmed_at = math.nan
    prev_mode: tuple[int, int] | None = None
    prev_armed = False
    target: tuple[float, float] | None = None
    errors: list[float] = []
    pump_cmd: list[tuple[float, float]] = []  # (vehicle s, expected fraction)
    pump_pwm: list[tuple[float, float]] = []
    alt_at_offboard = math.nan
    offboard_cmd = rtl_cmd = math.nan
    alts: list[tuple[float, float]] = []
    while (m := c.recv_match()) is not None:
        kind = m.get_type()
        src = m.get_srcSystem()
        if kind == "HEARTBEAT" and m.autopilot == 12 and sysid in (None, src):
            sysid = src
            md, armed = mode(m.custom_mode), bool(m.base_mode & ARMED)
            if armed and not prev_armed and math.isnan(armed_at):
                armed_at = boot
            if prev_mode == (MAIN_AUTO, SUB_TAKEOFF) and md != prev_mode and math.isnan(takeoff_done):
                takeoff_done = boot
            if md[0] == MAIN_OFFBOARD and math.isnan(offboard_at) and armed:
                offboard_at = boot
                alt_at_offboard = alts[-1][1] if alts else math.nan
            if md == (MAIN_AUTO, SUB_RTL) and math.isnan(rtl_at):
                rtl_at = boot
            if prev_armed and not armed and not math.isnan(rtl_at) and math.isnan(disarmed_at):
                disarmed_at = boot
            prev_mode, prev_armed = md, armed
        if src != sysid:
            if kind == "SET_POSITION_TARGET_LOCAL_NED":
                target = (m.x, m.y)
            elif kind == "COMMAND_LONG" and m.command == 187:
                pump_cmd.append((boot, (m.param1 + 1) / 2))
            elif kind == "COMMAND_LONG" and m.command == 176 and int(m.param2) == MAIN_OFFBOARD:
                offboard_cmd = boot if math.isnan(offboard_cmd) else offboard_cmd
            elif kind == "COMMAND_LONG" and m.command == 176 and int(m.param3) == SUB_RTL:
                rtl_cmd = boot if math.isnan(rtl_cmd) else rtl_cmd
            continue
        if kind == "GLOBAL_POSITION_INT":
            boot = m.time_boot_ms / 1000
            alts.append((boot, m.relative_alt / 1000))
        elif (
            kind == "LOCAL_POSITION_NED"
            and target is not None
            and prev_mode
            and prev_mode[0] == MAIN_OFFBOARD
        ):
            if math.isnan(rtl_at):
                errors.append(math.hypot(m.x - target[0], m.y - target[1]))
        elif kind == "SERVO_OUTPUT_RAW" and m.port == 0:
            pump_pwm.append((boot, float(m.servo9_raw)))
    top = max((a for t, a in alts if not math.isnan(offboard_at) and t <= offboard_at), default=math.nan)
    reach = next((t for t, a in alts if t >= armed_at and a >= 0.9 * top), math.nan)
    return {
        "sysid": float(sysid or 0),
        "takeoff_s (arm -> 90 % of take-off altitude)": reach - armed_at,
        "takeoff_alt_m": top,
        "takeoff_mode_s (arm -> TAKEOFF ends)": takeoff_done - armed_at,
        "offboard_s (arm -> OFFBOARD)": offboard_at - armed_at,
        "offboard_entry_s (DO_SET_MODE OFFBOARD -> HEARTBEAT)": offboard_at - offboard_cmd,
        "alt_at_offboard_m": alt_at_offboard,
        "tracking_median_m": statistics.median(errors) if errors else math.nan,
        "tracking_p95_m": sorted(errors)[int(0.95 * len(errors))] if errors else math.nan,
        "pump_readback_ok": readback(pump_cmd, pump_pwm),
        "pump_pwm_off_us (DO_SET_ACTUATOR -1)": pwm_after(pump_cmd, pump_pwm, 0.0),
        "pump_pwm_full_us (DO_SET_ACTUATOR +1)": pwm_after(pump_cmd, pump_pwm, 1.0),
        "rtl_entry_s (DO_SET_MODE RTL -> HEARTBEAT)": rtl_at - rtl_cmd,
        "rtl_s (RTL -> disarmed, when the tlog runs on)": disarmed_at - rtl_at,
    }


def readback(cmds: list[tuple[float, float]], pwm: list[tuple[float, float]]) -> float:
    """Share of DO_SET_ACTUATOR commands whose fraction (1000..2000 us, PX4 SITL's range) was on
    output 9 within 1 vehicle second."""
    if not cmds:
        return math.nan
    ok = 0
    for t, frac in cmds:
        want = 1000 + 1000 * frac
        ok += any(t <= tp <= t + 1.0 and abs(p - want) <= 10 for tp, p in pwm)
    return ok / len(cmds)


def pwm_after(cmds: list[tuple[float, float]], pwm: list[tuple[float, float]], frac: float) -> float:
    """Output 9's PWM 1 vehicle second after the first DO_SET_ACTUATOR of fraction ``frac``."""
    t = next((t for t, f in cmds if abs(f - frac) < 1e-6), math.nan)
    return next((p for tp, p in pwm if tp >= t + 1.0), math.nan)


def emulator(out: Path, drones: int, speedup: float, sets: tuple[str, ...] = ()) -> None:
    """The demo mission's first N drones on the emulator's PX4 flavour, flown by fly --autopilot px4
    (``sets``: the mission's --set overrides after the drone count's)."""
    from cropduster.cli.demo import DEMO_MISSION, drone_overrides, free_udp_port
    from cropduster.config import load_mission

    out.mkdir(parents=True, exist_ok=True)
    mission = load_mission(DEMO_MISSION, overrides=(*drone_overrides(DEMO_MISSION, drones), *sets))
    mpath = out / "mission.toml"
    mpath.write_text(mission.to_toml())
    port = free_udp_port()
    emu = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cropduster_sim",
            "--mission",
            str(mpath),
            "--autopilot",
            "px4",
            "--speedup",
            f"{speedup:g}",
            "--base-port",
            "0",
            "--sensors-out",
            f"udp:127.0.0.1:{port}",
            "--log",
            str(out / "emulator"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert emu.stdout is not None
    conns = []
    while len(conns) < drones:
        line = emu.stdout.readline()
        if not line:
            raise SystemExit("the emulator exited")
        if line.startswith("vehicle") and "sysid" in line:
            conns.append(line.split()[-1])
    t0 = time.monotonic()
    try:
        cmd = [
            sys.executable,
            "-m",
            "cropduster",
            "fly",
            str(mpath),
            "--autopilot",
            "px4",
            "--no-guard",
            "--sensors",
            f"udp:127.0.0.1:{port}",
            "--speedup",
            f"{speedup:g}",
            "--out",
            str(out / "fly"),
        ]
        for c in conns:
            cmd += ["--vehicle", c]
        subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL)
    finally:
        emu.send_signal(2)
        emu.wait(60)
    amount = json.loads((out / "emulator" / "amount.json").read_text())
    series = amount.get("amount") or amount.get("total")
    print(
        f"emulator PX4 flavour, {drones} drones, speedup {speedup:g}: final/peak "
        f"{series[-1] / max(series):.3f} ({time.monotonic() - t0:.0f} s wall)"
    )


def main() -> None:
    """rows | emulator (the module doc)."""
    p = argparse.ArgumentParser(description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("rows")
    r.add_argument("runs", nargs="+", type=Path)
    e = sub.add_parser("emulator")
    e.add_argument("out", type=Path)
    e.add_argument("--drones", type=int, default=2)
    e.add_argument("--speedup", type=float, default=3.0)
    e.add_argument("--set", action="append", default=[], help="KEY=VALUE of the mission")
    pr = sub.add_parser("probe")
    pr.add_argument("conn")
    pr.add_argument("--out", type=Path)
    a = p.parse_args()
    if a.cmd == "probe":
        from px4_probe import Probe

        got = Probe(a.conn).run()
        for k, v in got.items():
            print(f"  {k:48s} {v}")
        if a.out is not None:
            a.out.write_text(json.dumps(got, indent=1))
        return
    if a.cmd == "emulator":
        emulator(a.out, a.drones, a.speedup, tuple(a.set))
        return
    for run in a.runs:
        for tlog in sorted(run.rglob("vehicle-*.tlog")):
            print(f"{tlog}:")
            for k, v in rows(tlog).items():
                print(f"  {k:48s} {v:.3f}")


if __name__ == "__main__":
    main()
