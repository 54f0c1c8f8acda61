"""Run one mission to its outputs: summary.json, total.png (with the uncontrolled baseline),
snapshots.png and field.gif. Used by `cropduster simulate` and by every `cropduster sweep` case;
it sits below the CLI so that neither command imports the other."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cropduster import plots
from cropduster.config import Mission
from cropduster.simulation.closed_loop import SimOptions, simulate, validate

__all__ = ["progress_bar", "run_simulation"]


def progress_bar(total: float, label: str) -> tuple[Callable[[float], None] | None, Callable]:
    """A tqdm bar on a terminal only (stderr is a TTY); otherwise nothing."""
    if not sys.stderr.isatty():
        return None, lambda: None
    from tqdm import tqdm  # only on a terminal

    bar = tqdm(
        total=round(total, 6),
        desc=label,
        unit="s",
        leave=False,
        bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}]",
    )
    last = [0.0]

    def update(t: float) -> None:
        """Advance the bar to time t (in steps of 1/200 of the run)."""
        if t - last[0] >= total / 200 or t >= total:
            bar.update(t - last[0])
            last[0] = t

    return update, bar.close


def run_simulation(
    mission: Mission,
    out: Path,
    *,
    control: bool = True,
    baseline: bool = True,
    seed: int | None = None,
    progress: bool = True,
    label: str = "",
) -> dict[str, Any]:
    """Validate, run one mission, write summary.json and the figures the mission asks for;
    return the summary. Nothing is written when the mission's control set-up is invalid."""
    opts = SimOptions(control=control, seed=seed)
    validate(mission, opts)
    out.mkdir(parents=True, exist_ok=True)
    outputs = set(mission.run.outputs) | {"summary.json"}
    t_end = float(mission.run.t_end_s)
    upd, close = progress_bar(t_end, label or mission.name) if progress else (None, lambda: None)
    try:
        res = simulate(mission, opts, progress=upd)
    finally:
        close()
    summary = res.summary()
    base = None
    if control and baseline and "total.png" in outputs:
        upd, close = progress_bar(t_end, "uncontrolled") if progress else (None, lambda: None)
        try:
            base = simulate(
                mission, SimOptions(control=False, seed=seed, frames=0, snapshot_times=()), progress=upd
            )
        finally:
            close()
        summary["uncontrolled"] = {
            "t": base.t.tolist(),
            "total": base.total.tolist(),
            "peak": base.peak,
            "final": base.final,
            "amount_final": float(base.amount[-1]),
        }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    curves = [(res.law if control else "no control", res.t, res.total)]
    if base is not None:
        curves.append(("no control", base.t, base.total))
    amounts = []
    if len(res.amount_estimate) == len(res.t) and len(res.t):  # the estimate beside the truth
        amounts = [("truth", res.t, res.amount), ("estimate", res.t, res.amount_estimate)]
    if "total.png" in outputs:
        plots.plot_total(
            curves,
            out / "total.png",
            title=mission.name,
            start_t=float(mission.control.start_s) if control else None,
            amounts=amounts,
        )
    if "snapshots.png" in outputs and res.snapshots:
        plots.plot_snapshots(
            res.snapshots,
            res.extent_m,
            out / "snapshots.png",
            label=plots.TRUTH,
            sensors=res.sensor_positions_m,
            estimates=[mean for _, mean in res.estimates],
            field=mission.field.polygon,
            no_spray=mission.field.no_spray,
        )
    if "field.gif" in outputs and res.frames:
        plots.animate_field(
            res.frames,
            res.extent_m,
            out / "field.gif",
            field=mission.field.polygon,
            no_spray=mission.field.no_spray,
        )
    return summary
