"""`cropduster world` against the emulator: the observer's truth equals the emulator's in-process
truth on the same flight, a cut observer link is a gap with no spray in it, and bad input is
one line with exit 2."""

from __future__ import annotations

import json
import math
import socket
import time

import numpy as np
import pytest

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.observer.host import uncontrolled_amounts
from cropduster.observer.service import WorldConfig
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import Gcs, M, spray_drone, take_off
from cropduster_sim.world import emulator_config_for, world_factory
from tests.world_helpers import CutRelay, WorldThread, spray_rows

SPEEDUP = 20.0
# the flights whose telemetry is compared sample by sample: slow enough that a loaded 2-core
# machine, which runs the emulator, the router and the world at once, keeps the vehicle's
# 10 Hz stream whole (at 20 x a 0.15 s stall of the emulator is a 3 s hole in its telemetry)
OBSERVED_SPEEDUP = 5.0
MISSION = "missions/demo-field.toml"
HOTSPOT = [[140.0, 32.0], [160.0, 48.0]]  # the two drones start beside the source


def _mission(count: int = 2, payload: float = 8.0):
    starts = json.dumps(HOTSPOT[:count])
    return load_mission(
        MISSION,
        overrides=(
            f"vehicles.count={count}",
            f"vehicles.initial_m={starts}",
            "model.nx=30",
            "model.ny=22",
            "sensors.period_s=2.0",
            # the demo is a job in litres: its payload is tank_l x product.kill_per_l (0.4 per litre)
            f"vehicles.tank_l={payload / 0.4}",
        ),
    )


def start_emulator(mission, log_dir, params=None, speedup: float = SPEEDUP) -> EmulatorThread:
    """The emulator hosting the mission's world in-process (its truth: the reference)."""
    cfg = emulator_config_for(
        mission,
        EmulatorConfig(
            base_port=0, speedup=speedup, boot_s=2.0, params=spray_drone() if params is None else params
        ),
    )
    th = EmulatorThread(cfg, world_factory(mission, log_dir=log_dir))
    th.start()
    return th


def sim_sleep(th: EmulatorThread, seconds: float) -> None:
    """Wait until the emulator's clock has advanced by ``seconds`` of simulated time."""
    end = th.emu.clock.now() + seconds
    while th.emu.clock.now() < end:
        time.sleep(0.01)


def world_cfg(mission, conns, out, speedup: float = SPEEDUP, **kw) -> WorldConfig:
    kw.setdefault("connect_timeout_s", 10.0)
    return WorldConfig(
        mission=mission, observe=tuple(conns), sensors_out=None, out=out, speedup=speedup, **kw
    )


def inprocess_amount(log_dir, t_s: float) -> float:
    """The emulator's in-process truth amount at simulated time t_s (its amount.json, which
    must reach t_s)."""
    a = json.loads((log_dir / "amount.json").read_text())
    assert a["t_s"][-1] >= t_s - 1e-6, (a["t_s"][-1], t_s)
    return float(np.interp(t_s, a["t_s"], a["amount"]))


def test_world_gives_the_emulators_truth_on_the_same_flight(tmp_path):
    """Two drones spraying at full and 30 % pump over the hotspot, one flight: the observer's
    final amount is within 2 % of the in-process world's at the same truth time, and the
    spraying moved the truth well beyond that tolerance (the comparison can fail). The full
    pump empties its tank (payload 0.8 at rate 4: 20 s) in both worlds at the same time."""
    mission = _mission(2, payload=0.8)
    th = start_emulator(mission, tmp_path / "emu")
    ports = [p for _, p in th.addresses]
    world = WorldThread(world_cfg(mission, [f"tcp:127.0.0.1:{p}" for p in ports], tmp_path / "world")).start()
    gcs = [Gcs(p) for p in ports]
    try:
        for g in gcs:
            assert g.wait_heartbeat() is not None
            take_off(g, 4.0)
        for g, pwm in zip(gcs, (2000, 1300), strict=True):
            assert g.command(M.MAV_CMD_DO_SET_SERVO, 9, pwm) == M.MAV_RESULT_ACCEPTED
        for leg in ((12.0, -8.0), (-6.0, 14.0), (0.0, 0.0)):
            for g in gcs:
                g.goto_local(leg[0], leg[1], -4.0)
            sim_sleep(th, 12.0)
        t_off = th.emu.clock.now()
        assert gcs[1].command(M.MAV_CMD_DO_SET_SERVO, 9, 1000) == M.MAV_RESULT_ACCEPTED
        sim_sleep(th, 8.0)
    finally:
        s = world.stop()
        for g in gcs:
            g.close()
        th.stop()
    t_end = float(s["t"][-1])
    ours = float(s["amount_truth"][-1])
    theirs = inprocess_amount(tmp_path / "emu", t_end)
    base = float(uncontrolled_amounts(mission, np.array([t_end]))[0])
    assert s["gaps"] == []
    print(f"observer {ours:.5g}, in-process {theirs:.5g}, uncontrolled {base:.5g} at {t_end:.1f} s")
    assert abs(ours - theirs) <= 0.02 * theirs, (ours, theirs)
    assert base - theirs > 0.1 * theirs  # the flight's spray mattered: 5x the tolerance
    removed = {int(k): v for k, v in s["removed_by_sysid"].items()}
    assert removed[1] > removed[2] > 0  # full pump removed more than 30 %

    def last_spray(rows: list[dict], sysid: int) -> float:
        return max(r["t_s"] for r in rows if r["sysid"] == sysid)

    ours_dry = last_spray(spray_rows(tmp_path / "world"), 1)
    theirs_dry = last_spray(spray_rows(tmp_path / "emu"), 1)
    # the same tank, empty at once: within 1 s (at 20x a stalled emulator's telemetry has holes
    # of a few vehicle seconds, and the observer sprays only what it heard: 0.6 s early measured)
    assert ours_dry == pytest.approx(theirs_dry, abs=1.0)
    assert ours_dry < t_end - 10.0  # it did run dry before the end of the flight
    assert last_spray(spray_rows(tmp_path / "world"), 2) >= t_off - 1.0  # 30 % lasted


def test_a_cut_observer_link_is_a_gap_with_no_spray_and_the_world_catches_up(tmp_path):
    """The observer's link cut for 10 s while the drone sprays: summary.json names the gap
    (about 10 s, bounded by the last position the relay let through before the cut and the
    first after it), sprays.csv has no spray inside it, spraying resumes after it and the world
    reaches the vehicle's time again; the in-process truth, which saw the spray, ends lower.
    Every other gap is a hole of the same size in the telemetry the relay let through."""
    mission = _mission(1)
    th = start_emulator(mission, tmp_path / "emu", speedup=OBSERVED_SPEEDUP)
    port = th.addresses[0][1]
    relay = CutRelay(port)
    cfg = world_cfg(mission, [f"tcp:127.0.0.1:{relay.port}"], tmp_path / "world", OBSERVED_SPEEDUP)
    world = WorldThread(cfg).start()
    g = Gcs(port)
    caught_up = False
    try:
        assert g.wait_heartbeat() is not None
        take_off(g, 4.0)
        assert g.command(M.MAV_CMD_DO_SET_SERVO, 9, 2000) == M.MAV_RESULT_ACCEPTED
        g.goto_local(10.0, 10.0, -4.0)
        sim_sleep(th, 8.0)
        relay.cut.set()
        t_cut = th.emu.clock.now()
        sim_sleep(th, 10.0)
        relay.cut.clear()
        t_back = th.emu.clock.now()
        sim_sleep(th, 10.0)
        t_stop = th.emu.clock.now()
        caught_up = world.catch_up(t_stop)
    finally:
        s = world.stop()
        relay.close()
        g.close()
        th.stop()
    assert caught_up, f"the world stayed at {s.get('t_end_s')} s, the vehicle was at {t_stop:.1f} s"
    dt = mission.model.dt * mission.field.time_scale_s
    assert s["t_end_s"] >= t_stop - dt
    first = world.svc.vehicles[0].track.t[0]  # the world keeps telemetry from here on
    sent = [t for t in relay.positions if t >= first]
    holes: list[tuple[float, float]] = []  # silences > gap_s; a lone sample between two joins them
    for a, b in zip(sent, sent[1:], strict=False):
        if b - a <= cfg.gap_s or a >= s["t_end_s"]:
            continue
        if holes and holes[-1][1] == a:
            holes[-1] = (holes[-1][0], b)
        else:
            holes.append((a, b))
    print(f"cut {t_cut:.1f}..{t_back:.1f} s, holes let through {holes}, gaps recorded {s['gaps']}")
    assert [x["sysid"] for x in s["gaps"]] == [1] * len(holes)
    for gap, (a, b) in zip(s["gaps"], holes, strict=True):  # the gaps are the telemetry's holes
        assert gap["from_s"] == pytest.approx(a, abs=1e-6)
        if gap["to_s"] is None:  # the world ended inside it
            assert b + dt > s["t_end_s"]
        else:
            assert b - 1e-6 <= gap["to_s"] <= b + dt + 1e-6
    mid = (t_cut + t_back) / 2.0
    (gap,) = [x for x in s["gaps"] if x["from_s"] < mid < (x["to_s"] or math.inf)]  # the cut's
    # the relay's own lag moves the hole's ends before the cut's (by 2.2 s at load 10), never after
    assert gap["from_s"] <= t_cut and gap["to_s"] <= t_back + 1.5
    assert 9.0 <= gap["length_s"] <= 12.0
    rows = spray_rows(tmp_path / "world")
    for other in s["gaps"]:
        to_s = s["t_end_s"] + 1.0 if other["to_s"] is None else other["to_s"]
        inside = [r for r in rows if other["from_s"] + dt + 1e-6 < r["t_s"] < to_s - 1e-6]
        assert inside == []  # no spray invented for a gap
    assert any(r["t_s"] < gap["from_s"] for r in rows) and any(r["t_s"] > gap["to_s"] for r in rows)
    assert s["amount_truth"][-1] > inprocess_amount(tmp_path / "emu", s["t"][-1])


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _world_cli(conn: str, tmp_path, *extra: str) -> list[str]:
    return [
        "world",
        MISSION,
        "--set",
        "vehicles.count=1",
        "--set",
        "vehicles.initial_m=[[20.0, 10.0]]",
        "--observe",
        conn,
        "--sensors-out",
        "udp:127.0.0.1:9",
        "--out",
        str(tmp_path / "w"),
        "--connect-timeout",
        "3",
        *extra,
    ]


def _one_line_exit_2(capsys, argv: list[str]) -> str:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    return err


def test_an_unreachable_observe_is_one_line_and_exit_2(tmp_path, capsys):
    conn = f"tcp:127.0.0.1:{_free_tcp_port()}"
    err = _one_line_exit_2(capsys, _world_cli(conn, tmp_path))
    assert f"--observe {conn}" in err


def test_a_vehicle_with_no_pump_output_is_one_line_and_exit_2(tmp_path, capsys):
    th = start_emulator(_mission(1), None, params=())  # stock parameters: SERVO9_FUNCTION 0
    try:
        err = _one_line_exit_2(
            capsys, _world_cli(f"tcp:127.0.0.1:{th.addresses[0][1]}", tmp_path, "--speedup", str(SPEEDUP))
        )
    finally:
        th.stop()
    assert "no pump output configured: SERVO9_FUNCTION = 0" in err


def test_a_speedup_the_vehicles_do_not_run_at_is_one_line_and_exit_2(tmp_path, capsys):
    th = start_emulator(_mission(1), None)
    try:
        err = _one_line_exit_2(
            capsys, _world_cli(f"tcp:127.0.0.1:{th.addresses[0][1]}", tmp_path, "--speedup", "1")
        )
    finally:
        th.stop()
    assert "--speedup = 1:" in err and "vehicle sysid 1" in err
    assert json.loads((tmp_path / "w" / "summary.json").read_text())["vehicles"][0]["sysid"] == 1


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["--sensors-out", "tcp:127.0.0.1:9"], "--sensors-out"),
        (["--gap-s", "0"], "--gap-s"),
    ],
)
def test_bad_options_are_one_line_and_exit_2(tmp_path, capsys, argv, fragment):
    args = _world_cli("tcp:127.0.0.1:9", tmp_path)
    i = args.index("--sensors-out")
    if argv[0] == "--sensors-out":
        args[i + 1] = argv[1]
    else:
        args += argv
    assert fragment in _one_line_exit_2(capsys, args)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_world_observes_through_a_routers_second_output(tmp_path):
    """The field-trial wiring (docs/reference.md, Field trial mode): MAVProxy on the vehicle's link with two
    UDP outputs, the world listening on the second (udpin): it reads the pump and positions
    through the router and gives the in-process truth within 2 %."""
    import subprocess
    import sys

    mission = _mission(1)
    th = start_emulator(mission, tmp_path / "emu", speedup=OBSERVED_SPEEDUP)
    port = th.addresses[0][1]
    first, second = _free_udp_port(), _free_udp_port()
    router = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=tcp:127.0.0.1:{port}",
            f"--out=udpout:127.0.0.1:{first}",
            f"--out=udpout:127.0.0.1:{second}",
            f"--state-basedir={tmp_path}",
            "--daemon",
            "--nowait",
            "--default-modules=link",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    g = Gcs(port)
    try:
        cfg = world_cfg(
            mission,
            [f"udpin:127.0.0.1:{second}"],
            tmp_path / "world",
            OBSERVED_SPEEDUP,
            connect_timeout_s=60.0,
        )  # MAVProxy starting on a loaded machine takes seconds before it forwards a HEARTBEAT
        world = WorldThread(cfg).start(timeout=90.0)
        assert g.wait_heartbeat() is not None
        take_off(g, 4.0)
        assert g.command(M.MAV_CMD_DO_SET_SERVO, 9, 1800) == M.MAV_RESULT_ACCEPTED
        g.goto_local(8.0, -6.0, -4.0)
        sim_sleep(th, 20.0)
        t_stop = th.emu.clock.now()
        caught_up = world.catch_up(t_stop)
        s = world.stop()
    finally:
        g.close()
        router.terminate()
        router.wait(timeout=10)
        th.stop()
    assert caught_up, f"the world stayed at {s.get('t_end_s')} s, the vehicle was at {t_stop:.1f} s"
    assert s["vehicles"][0]["sysid"] == 1 and s["vehicles"][0]["pump"]["function"] == 22
    rows = spray_rows(tmp_path / "world")
    assert rows and max(r["rate_model"] for r in rows) == pytest.approx(0.8 * 4.0)
    ours, t_end = float(s["amount_truth"][-1]), float(s["t"][-1])
    theirs = inprocess_amount(tmp_path / "emu", t_end)
    assert abs(ours - theirs) <= 0.02 * theirs, (ours, theirs, s["gaps"])
