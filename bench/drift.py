"""Wind and spray drift on the demo field (4 drones, 600 s, in-process `simulate`).

Cases: no wind; a 3 m/s crosswind with the planner's compensation (aim upwind, drift-aware
no-spray margins) and the same wind without it; 8 m/s with max_wind_m_s = 5, and a CSV series
of 3 m/s rising to 8 m/s for the middle third of the run, whose pumps must stay off while the
wind is above the limit (the pump-on time is the in-process vehicles' released rate > 0). For
each it prints the pest reduction (1 - final amount / the uncontrolled final amount, the
truth's), the pesticide sprayed and, booked by
the truth's drift ledger (cropduster.weather.truth) replayed over the steps' sprays, the share
that landed off the field and in each no-spray zone, and the pump-on time above the wind limit.
The goals: compensation keeps >= 90 % of the no-wind reduction
and cuts the off-target deposit >= 5x against no compensation.

    python bench/drift.py [--t-end 600] [--from-deg 270] [--speed 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cropduster.config import Mission, load_mission
from cropduster.simulation.closed_loop import SampleEvent, SimOptions, StepEvent, evolve
from cropduster.simulation.world import drift_ledger
from cropduster.weather.truth import ON_TARGET

DEMO = Path(__file__).resolve().parents[1] / "missions" / "demo-field.toml"


@dataclass
class Case:
    """One run's figures: the truth's final amount, pesticide sprayed and its share per target
    (model amounts), seconds above the wind limit, drone-seconds of pump on in them, the wind's
    cuts (interventions), wall time."""

    final: float
    sprayed: float
    share: dict[str, float]
    over_s: float
    pump_over_s: float
    cuts: int
    wall_s: float

    @property
    def off_target(self) -> float:
        """Pesticide that landed anywhere but the field's sprayable part (model amount)."""
        return self.sprayed * (1.0 - self.share.get(ON_TARGET, 1.0))


def run(mission: Mission, control: bool = True) -> Case:
    """One in-process run, its sprays booked by a drift ledger replayed over the steps."""
    ledger = drift_ledger(mission)
    dt_s = float(mission.model.dt) * float(mission.field.time_scale_s)
    limit = mission.weather.max_wind_m_s
    final, over_s, pump_over_s, cuts = 0.0, 0.0, 0.0, 0
    t0 = time.perf_counter()
    for ev in evolve(mission, SimOptions(control=control, frames=0, snapshot_times=())):
        if isinstance(ev, SampleEvent):
            final = float(ev.amount)
        if isinstance(ev, StepEvent):
            start = ev.t - dt_s
            ledger.sprays(start, ev.spray_positions_m, ev.rates)
            speed = float(np.hypot(*mission.weather.vector(start)))
            if limit is not None and speed > limit:
                over_s += dt_s
                pump_over_s += dt_s * int(np.count_nonzero(ev.rates > 0))
            cuts += sum(iv.rule.startswith(("wind", "drift")) for iv in ev.interventions)
    sprayed = ledger.sprayed
    share = {k: (v / sprayed if sprayed > 0 else 0.0) for k, v in ledger.deposit.items()}
    return Case(final, sprayed, share, over_s, pump_over_s, cuts, time.perf_counter() - t0)


def main() -> None:
    """Run every case and print the table and the goals."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=600.0)
    ap.add_argument("--from-deg", type=float, default=270.0)
    ap.add_argument("--speed", type=float, default=3.0)
    a = ap.parse_args()
    base = [f"run.t_end_s={a.t_end}"]
    # a gust front: 3 m/s, rising to 8 m/s from a third of the run to two thirds, then 3 again
    series = Path(tempfile.mkdtemp()) / "wind.csv"
    t1, t2 = a.t_end / 3, 2 * a.t_end / 3
    rows = [(0, 3), (t1 - 10, 3), (t1, 8), (t2, 8), (t2 + 10, 3), (a.t_end, 3)]
    series.write_text("".join(f"{t:g},{v:g},{a.from_deg:g}\n" for t, v in rows))
    wind = [f"weather.wind_m_s={a.speed}", f"weather.wind_from_deg={a.from_deg}", "weather.turbulence=0.2"]
    cases = {
        "no wind": base,
        f"{a.speed:g} m/s compensated": base + wind,
        f"{a.speed:g} m/s not compensated": base + wind + ["weather.compensate=false"],
        "8 m/s, max_wind 5": base
        + [
            "weather.wind_m_s=8.0",
            f"weather.wind_from_deg={a.from_deg}",
            "vehicles.max_wind_m_s=5.0",
            "product.max_wind_m_s=5.0",
        ],
        "3-8-3 m/s series, max 5": base
        + [f"weather.csv='{series}'", "vehicles.max_wind_m_s=5.0", "product.max_wind_m_s=5.0"],
    }
    unc = run(load_mission(DEMO, base), control=False).final
    print(f"demo field, 4 drones, {a.t_end:g} s; wind from {a.from_deg:g} deg; uncontrolled final {unc:.4g}")
    head = f"{'case':28s} {'reduction':>9s} {'sprayed':>8s} {'on target':>9s} {'off field':>9s}"
    print(head + "  no-spray zones        pump-on s over limit  wind cuts  wall s")
    out: dict[str, Case] = {}
    for name, sets in cases.items():
        r = out[name] = run(load_mission(DEMO, sets))
        sh = r.share
        zones = " ".join(f"{k}={v:.2%}" for k, v in sh.items() if k.startswith("no_spray"))
        print(
            f"{name:28s} {1.0 - r.final / unc:9.1%} {r.sprayed:8.3f} {sh[ON_TARGET]:9.2%} "
            f"{sh['off_field']:9.2%}  {zones:22s}"
            f"{r.pump_over_s:8.1f} of {r.over_s:.0f}  {r.cuts:9d}  {r.wall_s:6.1f}"
        )
    names = list(cases)
    calm, comp, raw = out[names[0]], out[names[1]], out[names[2]]
    kept = (1.0 - comp.final / unc) / (1.0 - calm.final / unc)
    ratio = raw.off_target / comp.off_target if comp.off_target > 0 else float("inf")
    print(f"compensation keeps {kept:.1%} of the no-wind reduction (goal >= 90 %)")
    print(
        f"off-target deposit: {raw.off_target:.4f} without, {comp.off_target:.4f} with compensation: "
        f"{ratio:.1f}x less (goal >= 5x)"
    )
    for name in names[3:]:
        r = out[name]
        print(f"{name}: pumps on {r.pump_over_s:.1f} drone-s of {r.over_s:.0f} s above the limit (goal 0)")


if __name__ == "__main__":
    main()
