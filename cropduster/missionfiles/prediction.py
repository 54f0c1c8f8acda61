"""The plan's prediction: the planned flights replayed as AUTO flies them (positions linear in
time between the modelled vertex times, the written levels) on the mission's truth field model,
each sortie from its own start on the mission clock (`Sortie.start_s`,
cropduster.missionfiles.plan_types), beside the same world without them."""

from __future__ import annotations

import numpy as np

from cropduster.missionfiles.plan_types import Plan, Sortie
from cropduster.simulation.world import TruthWorld

__all__ = ["predict"]


def _position_at(s: Sortie, t: float) -> np.ndarray:
    """Where a sortie's planned flight is at time t (linear between its points)."""
    return np.array([np.interp(t, s.t_s, s.xy_m[:, 0]), np.interp(t, s.t_s, s.xy_m[:, 1])])


def predict(plan: Plan) -> dict[str, float]:
    """Replay the planned flights on the truth field model (and without them): fills and
    returns plan.prediction (amounts in model units at run.t_end_s, reduction = 1 - ratio)."""
    m = plan.mission
    truth, free = TruthWorld(m), TruthWorld(m)
    dt_s = truth.dt_s
    steps = int(round(float(m.run.t_end_s) / dt_s))
    cap = float(m.vehicles.spray_max_rate)
    n = len(plan.flights)
    removed = np.zeros(n)
    for k in range(steps):
        t0 = k * dt_s
        pos, rates = np.zeros((n, 2)), np.zeros(n)
        for i, fl in enumerate(plan.flights):
            for s in fl.sorties:
                t_in = t0 - s.start_s  # on the sortie's own clock
                if s.t_s[0] <= t_in < s.t_s[-1]:
                    j = int(np.searchsorted(s.t_s, t_in, side="right") - 1)
                    if s.level[j] > 0:
                        pos[i] = _position_at(s, t_in)
                        rates[i] = s.level[j] / plan.levels * cap
                    break
        removed += truth.step(pos, rates)
        free.step()
    a, a0 = truth.amount(), free.amount()
    plan.prediction = {
        "amount_final": float(a),
        "uncontrolled_amount_final": float(a0),
        "reduction": float(1.0 - a / a0) if a0 > 0 else 0.0,
        "killed": float(removed.sum()),
    }
    for fl, r in zip(plan.flights, removed, strict=True):
        plan.prediction[f"killed_{fl.index}"] = float(r)
    return plan.prediction
