"""The flight's figures from its record: total.png (the amount series), snapshots.png and
field.gif (the estimate frames on the mission's grid), as the mission's run.outputs ask."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cropduster.config import Mission
from cropduster.service.recorder import Recorder

__all__ = ["gridded_frames", "write_figures"]


def gridded_frames(mission: Mission, recorder: Recorder) -> list[tuple[Any, ...]]:
    """The planner's density at the recorded frames, on the mission's grid (nearest point:
    what the controller read), with the drones and their goals."""
    from scipy.interpolate import griddata

    from cropduster.scenario import build_grid

    g = build_grid(mission)
    xmin, ymin, xmax, ymax = mission.field.polygon.bounds
    shape = np.shape(g.x)
    gx, gy = np.meshgrid(np.linspace(xmin, xmax, shape[1]), np.linspace(ymin, ymax, shape[0]))
    out = []
    for t, pts, vals, pos, goals in recorder.frames:
        if len(vals) == 0:
            continue
        grid = griddata(pts, vals, (gx, gy), method="nearest")
        out.append((t, np.maximum(grid, 0.0), pos, goals))
    return out


def write_figures(
    mission: Mission,
    recorder: Recorder,
    out: Path,
    extra_amounts: Sequence[tuple[str, Sequence[Any], Sequence[Any]]] = (),
) -> None:
    """The figures of run.outputs into `out` (`extra_amounts`: more amount curves on total.png)."""
    from cropduster import plots

    m, series = mission, recorder.series
    outs = set(m.run.outputs)
    if "total.png" in outs and series["t"]:
        plots.plot_total(
            [("sum of latest readings", series["t"], series["total"])],
            out / "total.png",
            title=f"{m.name} (flown)",
            start_t=float(m.control.start_s),
            amounts=[("estimate", series["t"], series["amount_estimate"]), *extra_amounts],
        )
    frames = gridded_frames(mission, recorder)
    xmin, ymin, xmax, ymax = m.field.polygon.bounds
    extent = (xmin, xmax, ymin, ymax)
    if "snapshots.png" in outs and frames:
        pick = [frames[int(round(k))] for k in np.linspace(0, len(frames) - 1, 6)]
        plots.plot_snapshots(
            pick,
            extent,
            out / "snapshots.png",
            sensors=np.asarray(m.sensors.positions_m).reshape(-1, 2),
            field=m.field.polygon,
            no_spray=tuple(m.field.no_spray),
        )
    if "field.gif" in outs and frames:
        plots.animate_field(
            frames, extent, out / "field.gif", field=m.field.polygon, no_spray=tuple(m.field.no_spray)
        )
