"""Refills as a crew runs them (cropduster.refills), in the in-process `simulate` loop.

Truths used: the tank arithmetic of the in-process team (what each step's rate took from it), the
drones' own positions against the station's (two drones never at the station at once), the
truth world's final pest amount (the same team with the bundled tank, flown without a refill, as
the reference), and the one-line, exit-2 contract for bad input.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.control import Controller
from cropduster.controller_io import EventKind, Observations
from cropduster.refills import Phase, RefillCrew
from cropduster.simulation.closed_loop import SimOptions, StepEvent, evolve, simulate

DEMO = Path(__file__).resolve().parents[1] / "missions" / "demo-field.toml"
# a quarter of the 20 L tank, a crew's threshold, a 20 s service at the tender
QUARTER = ("vehicles.tank_l=5.0", "vehicles.refill_below=0.15", "refill.refill_s=20")
STATION = (60.0, 12.0)  # one tender on the south edge, between the homes


def _steps(sets: tuple[str, ...]) -> tuple[object, list[StepEvent]]:
    m = load_mission(DEMO, sets)
    return m, [ev for ev in evolve(m, SimOptions(frames=0)) if isinstance(ev, StepEvent)]


def test_a_quarter_tank_refills_twice_never_sprays_below_the_threshold_and_keeps_the_reduction() -> None:
    m, steps = _steps(QUARTER)
    full, below = float(m.vehicles.payload), float(m.vehicles.refill_below)
    dt_model = float(m.model.dt)
    n = int(m.vehicles.count)
    left = np.full(n, full)
    refills = np.zeros(n, dtype=int)
    away = np.zeros(n, dtype=bool)
    for ev in steps:
        for a in ev.actions:
            if a.kind is EventKind.EXCLUDE and a.reason.startswith("refill"):
                away[a.vehicle] = True
            elif a.kind is EventKind.INCLUDE:
                away[a.vehicle] = False
        # the tank by its own arithmetic: every step's rate paid from it, a fill back to full
        spent = ev.rates * dt_model
        assert np.all(spent[away] == 0.0), "the pump ran on the way to the station"
        after = left - spent
        on = ev.rates > 0
        assert np.all(after[on] >= below * full * (1 - 1e-9)), "sprayed below refill_below"
        refilled = ev.payload_left > after + 1e-9
        refills += refilled
        left = np.where(refilled, full, after)
        np.testing.assert_allclose(ev.payload_left, left, rtol=1e-9, atol=1e-12)
    assert np.all(refills >= 2), refills
    res = simulate(m, SimOptions(frames=0, snapshot_times=()))
    assert res.refills.tolist() == refills.tolist()
    bundled = simulate(load_mission(DEMO), SimOptions(frames=0, snapshot_times=()))  # the demo as it is
    # the bundled 20 L tank at the default refill_below 0.15 refills once per drone (measured
    # [1, 1, 1, 1] on seed 1), the quarter tank more often
    assert np.all(bundled.refills < refills), (bundled.refills, refills)
    # the reference: the bundled tank without a refill (refill_below = 0, no [refill]:
    # none is due before 600 s). Against the bundled tank refilling at 0.15 (1 - final/peak
    # 0.861) the quarter tank's 0.730 is 84.8 % (docs/results.md#refills)
    whole = simulate(
        load_mission(DEMO, ("vehicles.refill_below=0",)), SimOptions(frames=0, snapshot_times=())
    )
    assert whole.refills.tolist() == [0] * n
    reduction, reference = 1 - res.final / res.peak, 1 - whole.final / whole.peak
    assert reduction >= 0.85 * reference, (reduction, reference, 1 - bundled.final / bundled.peak)


@pytest.mark.parametrize("wait", ["hover", "land"])
def test_four_drones_one_station_are_served_one_at_a_time_and_queue(wait: str) -> None:
    sets = (
        *QUARTER,
        f"refill.station_m=[{STATION[0]}, {STATION[1]}]",
        "refill.stations=1",
        f"refill.wait='{wait}'",
    )
    m, steps = _steps(sets)
    station = np.array(STATION)
    at_station = np.array(
        [(np.hypot(*(ev.positions_m - station).T) <= 3.0) & ~ev.in_coverage for ev in steps]
    )
    assert at_station.any(axis=0).all(), "every drone reached the station"
    assert at_station.sum(axis=1).max() == 1, "two drones at the station at once"
    last = steps[-1]
    assert np.all(last.refills >= 1)
    assert float(np.sum(last.refill_queue_s)) > 0.0  # with one tender, someone waited
    # a landing is at the station itself, or (wait = "land") at a hold point off it, where the
    # drone is not refilled: it takes off again for its turn
    lands = [(ev, a) for ev in steps for a in ev.actions if a.kind is EventKind.LAND]
    far = 2 * float(m.vehicles.footprint_radius_m)
    for ev, a in lands:
        d = float(np.hypot(*(ev.spray_positions_m[a.vehicle] - station)))
        assert d <= 3.0 if a.reason == "at the refill station" else d >= far, (a, d)
    held = [a for _, a in lands if a.reason != "at the refill station"]
    assert bool(held) == (wait == "land")


def test_simulate_prints_the_queue_time(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sets = (*QUARTER, f"refill.station_m=[{STATION[0]}, {STATION[1]}]", "run.outputs=['summary.json']")
    args = ["simulate", str(DEMO), "--out", str(tmp_path), "--no-baseline"]
    assert main([*args, *[x for s in sets for x in ("--set", s)]]) == 0
    out = capsys.readouterr().out
    assert "refills: drone 0:" in out and "s per refill" in out


@pytest.mark.parametrize(
    ("setting", "says"),
    [
        ("refill.station_m=[900.0, 10.0]", "refill.station_m = [900.0, 10.0]: outside the field polygon"),
        (
            "refill.station_m=[100.0, 4.0]",
            "refill.station_m = [100.0, 4.0]: within vehicles.fence_margin_m = 3 m",
        ),
        ("refill.station_m=[40.0, 120.0]", "refill.station_m = [40.0, 120.0]: in a no-spray zone"),
        ("vehicles.refill_below=1.5", "vehicles.refill_below = 1.5: must be in [0, 1)"),
        ("vehicles.refill_below=-0.1", "vehicles.refill_below = -0.1: must be in [0, 1)"),
        ("refill.stations=0", "refill.stations = 0: must be in [1, 256]"),
        ("refill.wait='sit'", "refill.wait = 'sit'"),
    ],
)
def test_bad_refill_input_is_one_line_and_exit_2(
    setting: str, says: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["simulate", str(DEMO), "--out", str(tmp_path), "--set", setting]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err, err


def _obs(m, left_frac: list[float]) -> Observations:
    n = int(m.vehicles.count)
    pos = np.asarray(m.vehicles.initial_m, dtype=float) + [0.0, 60.0]
    full = float(m.vehicles.payload)
    return Observations(pos, np.zeros((n, 2)), np.array(left_frac) * full, np.zeros(n))


def test_staggering_goes_early_only_to_a_free_tender_to_avoid_a_queue_and_serves_the_most_urgent() -> None:
    m = load_mission(DEMO, (*QUARTER, f"refill.station_m=[{STATION[0]}, {STATION[1]}]"))
    crew = RefillCrew(m, lambda xy: xy, period_s=0.2)
    refill_s, link, rates = float(m.vehicles.refill_s), np.ones(4, dtype=bool), np.zeros(4)
    np.testing.assert_allclose(crew.threshold, [0.30] * 4)  # EARLY x refill_below
    # drone 3 below EARLY x the floor, the tender free, but nobody else due: no early trip
    # (at 1 model unit per 100 s it reaches its 0.3 floor from 0.5 in 20 s)
    crew.step(0.0, _obs(m, [0.9, 0.9, 0.9, 0.25]), link, np.array([0.0, 0.0, 0.0, 1.0]))
    assert crew.phase == [Phase.FLYING] * 4
    # drone 2 spraying 7.5: due at its floor from 1.8 in 20 s too, so they would meet at the
    # tender: drone 3 goes early, the tender free
    crew.step(0.5, _obs(m, [0.9, 0.9, 0.9, 0.25]), link, np.array([0.0, 0.0, 7.5, 1.0]))
    assert crew.phase == [Phase.FLYING, Phase.FLYING, Phase.FLYING, Phase.TO_STATION]
    crew.step(1.0, _obs(m, [0.9, 0.9, 0.22, 0.25]), link, rates)  # drone 2 early, the tender busy
    assert crew.phase[2] is Phase.FLYING  # it sprays on
    crew.step(2.0, _obs(m, [0.9, 0.14, 0.22, 0.25]), link, rates)  # drone 1 at the floor: goes
    assert crew.phase[1] is Phase.QUEUED  # the one slot is drone 3's: it queues
    crew.step(3.0, _obs(m, [0.9, 0.14, 0.12, 0.25]), link, rates)  # drone 2 at the floor too
    assert crew.phase[2] is Phase.QUEUED and crew.slots == {3}
    crew.slots.discard(3)  # drone 3 served: the slot is free
    crew.phase[3] = Phase.FLYING
    crew.step(refill_s + 3.0, _obs(m, [0.29, 0.14, 0.12, 0.9]), link, rates)
    # the most urgent of the queue first (drone 2: least left); drone 0, early, never jumps it
    assert crew.phase[2] is Phase.TO_STATION and crew.phase[1] is Phase.QUEUED
    assert crew.phase[0] is Phase.FLYING
    assert crew.queue_s[2] == pytest.approx(refill_s)
    # the queued drone holds away from the station, out of the spray pattern, inside the field
    assert np.hypot(*(crew.hold[1] - crew.station[1])) >= 2 * float(m.vehicles.footprint_radius_m)
    assert bool(np.all(m.field.contains_m(crew.hold)))


def test_the_observers_crew_refills_at_the_tender_not_at_home() -> None:
    from cropduster.observer.track import PumpRange, Track

    def standing(at: tuple[float, float], station: tuple[float, float] | None) -> Track:
        tr = Track(1, PumpRange(9, 1000.0, 2000.0, 22), 3.0, 0.8, refill_s=20.0, station=station)
        tr.add_position(0.0, 0.0, 0.0)  # its first position, disarmed: home
        for k in range(1, 400):  # then 40 s disarmed at `at`
            tr.add_position(0.1 * k, *at)
        tr.left = 0.1
        return tr

    at_tender = standing(STATION, STATION)
    assert not at_tender.crew(5.0) and at_tender.crew(25.0) and at_tender.left == 0.8
    at_home = standing((0.0, 0.0), STATION)  # home is no tender here: never refilled
    assert not any(at_home.crew(float(t)) for t in range(1, 40)) and at_home.left == 0.1
    no_tender = standing((1.0, 1.0), None)  # without one the crew works at home (within 3 m)
    assert not no_tender.crew(5.0) and no_tender.crew(25.0)


def test_a_drone_measured_just_past_the_field_edge_is_routed_from_inside_it() -> None:
    m = load_mission(DEMO, (*QUARTER, f"refill.station_m=[{STATION[0]}, {STATION[1]}]"))
    crew = Controller(m).crew  # with the Controller's own clamp: the geofence's nearest point
    obs = _obs(m, [0.9, 0.9, 0.9, 0.1])
    pos = obs.positions_m.copy()
    pos[3] = (60.0, 149.5)  # the north edge is at y = 148.3 here: 1.2 m outside, a GPS jump
    assert not m.field.contains_m(pos[3:4])[0]
    crew.step(
        0.0,
        Observations(pos, obs.velocities_m_s, obs.payload_left, obs.last_telemetry_s),
        np.ones(4, bool),
        np.zeros(4),
    )
    assert crew.phase[3] is Phase.TO_STATION
    setpoint, _ = crew.routed(0.0)[3]
    assert m.field.contains_m(setpoint.reshape(1, 2))[0]  # its first setpoint is inside the field
