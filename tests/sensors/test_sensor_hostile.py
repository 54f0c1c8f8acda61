"""The hostile-sensor suite (Hypothesis, bounded and derandomised): forged ids, forged positions,
future and past clocks, huge and NaN values, duplicated ids and floods against the demo field's
4 drones; the pest stays within 15 % of the unattacked run's, no exception escapes, and the tick's
p99 (ingest and the controller's step, in CPU seconds, times the demo's speedup of 10) stays
under vehicles.link_timeout_s. The ingest's own cost under a flood is measured in bench/flood.py.

The flights run in process: the world (cropduster.simulation.world) and the team
(cropduster.simulation.vehicles) of `simulate`, and the service's own readings path — every
reading encoded as its datagram and put into the service's ingest queue (its source share, its
verifier), validated and fed by the service's ReadingFeed (cropduster.service.feed), then the
Controller's step. Only the sockets are left out (tests/sensors/test_sensor_trust.py has those); the
flight is the demo mission's first 60 s with control from 20 s. Each example flies several
attacks at once (a subset Hypothesis draws, with their sizes)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cropduster.config import load_mission
from cropduster.control import Controller
from cropduster.sensors import Reading, encode
from cropduster.sensors.auth import SensorKeys, Signer, sign
from cropduster.service.feed import ReadingFeed
from cropduster.service.rundir import RunDirectory
from cropduster.simulation.vehicles import InProcessTeam
from cropduster.simulation.world import TruthWorld

ROOT = Path(__file__).resolve().parents[2]
KEY = bytes(range(32))
SPEEDUP = 10.0
T_END = 60.0  # mission seconds flown, control from START
START = 20.0


def _mission(tmp: Path, keys: bool):
    over = [f"run.t_end_s={T_END}", f"control.start_s={START}"]
    if keys:
        (tmp / "keys.csv").write_text(f"*,{KEY.hex()}\n")
        over.append(f"sensors.keys='{tmp / 'keys.csv'}'")
    return load_mission(ROOT / "missions" / "demo-field.toml", over)


def _attack_datagrams(kind: str, p: dict, m, t_s: float, rng: np.random.Generator) -> list[bytes]:
    """One sensor period's worth of an attack (unsigned, or signed with a wrong key)."""
    xy = np.asarray(m.sensors.positions_m)
    n = len(xy)
    zone = m.field.no_spray[0].representative_point() if m.field.no_spray else None
    inside = (float(zone.x), float(zone.y)) if zone is not None else (100.0, 75.0)
    k = rng.integers(0, n, size=max(1, int(p["share"] * n)))
    out: list[bytes] = []
    if kind == "forged-ids":  # invented ids in a blob, or spread over the field
        for i in range(p["count"]):
            out.append(encode(Reading(50_000 + i, t_s, *inside, p["value"])))
    elif kind == "forged-positions":  # registered ids reporting from elsewhere
        for i in k.tolist():
            out.append(encode(Reading(i, t_s, float(xy[i, 0]) + p["shift"], float(xy[i, 1]), p["value"])))
    elif kind in ("future", "past"):  # a minority of registered ids with a wrong clock
        dt = p["dt"] if kind == "future" else -p["dt"]
        for i in k.tolist():
            out.append(encode(Reading(i, t_s + dt, float(xy[i, 0]), float(xy[i, 1]), p["value"])))
    elif kind == "huge-nan":  # registered ids at their positions: huge values, NaN as text
        for i in k.tolist():
            r = encode(Reading(i, t_s + 0.01, float(xy[i, 0]), float(xy[i, 1]), 1.0))
            out.append(r.replace(b'"value":1.0', b'"value":NaN') if i % 2 else r.replace(b"1.0}", b"1e300}"))
    elif kind == "duplicates":  # registered ids again, a moment later, with other values
        for i in k.tolist():
            out.append(encode(Reading(i, t_s + 0.01, float(xy[i, 0]), float(xy[i, 1]), p["value"])))
    elif kind == "flood":  # many datagrams of one invented id
        out = [encode(Reading(99_999, t_s, *inside, p["value"]))] * (50 * p["count"])
    if p["forge_mac"]:  # an attacker who knows the format but not the key: signs with another
        forged = []
        for d, i in zip(out, range(len(out)), strict=False):
            r = Reading(i % n, t_s, float(xy[i % n, 0]), float(xy[i % n, 1]), p["value"])
            forged.append(sign(r, (1 << 62) + i, bytes(32)) if i % 2 else d)
        out = forged
    return out


def fly(
    tmp: Path, keys: bool, attack: tuple[tuple[str, ...], dict] | None, seed: int = 0
) -> tuple[float, np.ndarray, np.ndarray]:
    """One in-process flight (module doc): the final true pest amount, each tick's CPU s and
    the CPU s of its ingest alone (ReadingFeed.take)."""
    m = _mission(tmp, keys)
    ctrl = Controller(m)
    world = TruthWorld(m)
    team = InProcessTeam(m)
    run = RunDirectory(tmp / f"run-{seed}-{'-'.join(attack[0]) if attack else 'none'}")
    now = [0.0]
    feed = ReadingFeed(m, run, ctrl.period_s, 100_000, clock=lambda: now[0])
    signer = Signer(SensorKeys(shared=KEY)) if keys else None
    rng = np.random.default_rng(seed)
    ts, dt = float(m.field.time_scale_s), float(m.model.dt)
    dt_s, period = dt * ts, float(m.sensors.period_s)
    next_sample, ticks, takes = 0.0, [], []
    t_s = 0.0
    try:
        while t_s < T_END - dt_s / 2:
            now[0] = t_s
            if t_s >= next_sample - 1e-9:
                batch = world.sample(team.positions_m)
                for r in batch:
                    feed.queue.put_data(signer.sign(r) if signer else encode(r), "gateway")
                for kind in attack[0] if attack is not None else ():
                    for d in _attack_datagrams(kind, attack[1], m, t_s, rng):  # type: ignore[index]
                        feed.queue.put_data(d, ("10.0.0.66", 4242))
                next_sample += period
            t0 = time.thread_time()  # CPU s: what the tick costs, whatever else the machine runs
            readings = feed.take(t_s)
            takes.append(time.thread_time() - t0)
            cmd = ctrl.step(t_s, team.observe(t_s, readings))
            ticks.append(time.thread_time() - t0)
            world.step(team.positions_m.copy(), cmd.rates)
            team.apply(t_s, cmd, dt_s, dt)
            t_s = float(world.model.t) * ts
    finally:
        run.close()
    return world.amount(), np.array(ticks), np.array(takes)


_BASE: dict[bool, float] = {}


def _unattacked(tmp: Path, keys: bool) -> float:
    """The final pest of the same flight without an attack (flown once per session)."""
    if keys not in _BASE:
        _BASE[keys] = fly(tmp, keys, None)[0]
    return _BASE[keys]


PARAMS = st.fixed_dictionaries(
    {
        "count": st.integers(1, 400),
        "share": st.floats(0.05, 0.45),
        "shift": st.sampled_from([-40.0, 12.0, 90.0]),
        "dt": st.sampled_from([60.0, 1e6]),
        "value": st.sampled_from([0.0, 2000.0, 1e8, 1e300]),
        "forge_mac": st.booleans(),
    }
)
# without keys: the attacks the registry, the clock rule and the limits refuse; with keys also
# those that impersonate a registered sensor at its own position (docs/sensors.md)
WORST = {"count": 400, "share": 0.45, "shift": 12.0, "dt": 1e6, "value": 1e300, "forge_mac": True}
UNKEYED = ["forged-ids", "forged-positions", "future", "past", "flood"]
KEYED = [*UNKEYED, "huge-nan", "duplicates"]


def _check(tmp: Path, keys: bool, kinds: tuple[str, ...], params: dict) -> None:
    """Fly the attacks and hold the flight to the unattacked one (module doc)."""
    base = _unattacked(tmp, keys)
    if not keys:
        params = {**params, "forge_mac": False}  # no key to forge: plain datagrams
    amount, ticks, _ = fly(tmp, keys, (kinds, params))
    assert math.isfinite(amount)
    assert abs(amount - base) <= 0.15 * base, (kinds, params, amount, base)
    link_timeout = 1.0  # the demo's vehicles.link_timeout_s; mission lag = wall x SPEEDUP
    assert float(np.percentile(ticks, 99)) * SPEEDUP < link_timeout, (kinds, np.percentile(ticks, 99))


def _kinds(choices: list[str]) -> st.SearchStrategy[tuple[str, ...]]:
    """A non-empty subset of the attacks, flown together."""
    return st.lists(st.sampled_from(choices), min_size=1, max_size=len(choices), unique=True).map(tuple)


SETTINGS = settings(
    max_examples=3,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@SETTINGS
@given(kinds=_kinds(UNKEYED), params=PARAMS)
@example(kinds=tuple(UNKEYED), params={**WORST, "forge_mac": False})
def test_attacks_without_keys_leave_the_flight_as_it_was(tmp_path_factory, kinds, params):
    _check(tmp_path_factory.mktemp("plain"), False, kinds, params)


@SETTINGS
@given(kinds=_kinds(KEYED), params=PARAMS)
@example(kinds=tuple(KEYED), params=WORST)
def test_attacks_with_keys_leave_the_flight_as_it_was(tmp_path_factory, kinds, params):
    _check(tmp_path_factory.mktemp("keyed"), True, kinds, params)


@pytest.fixture(autouse=True)
def _quiet_refusals(caplog):
    caplog.set_level("ERROR", logger="cropduster.sensors")
