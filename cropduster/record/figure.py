"""``as-applied.png``: the applied rate per cell over the field outline and its no-spray zones,
with each drone's spray-on track (matplotlib, Agg canvas only, as cropduster.plots). The colour
scale ends at the 99th percentile of the sprayed cells (the bar's arrow: a few slow or turning
spots above it), so the spread over the field stays readable; the title gives the true maximum."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cropduster.record.as_applied import AsApplied
from cropduster.record.job import Job

__all__ = ["plot_as_applied"]


def plot_as_applied(path: str | Path, applied: AsApplied, job: Job) -> Path:
    """The map in the field frame (metres east/north of the origin), rate on a colour bar."""
    fig = Figure(figsize=(7.0, 6.0), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    g = applied.grid
    ny, nx = g.shape
    rate = np.ma.masked_less_equal(g.l_ha, 0.0)
    extent = (g.x0_m, g.x0_m + nx * g.cell_m, g.y0_m, g.y0_m + ny * g.cell_m)
    sprayed = g.l_ha[g.l_ha > 0]
    top = float(np.percentile(sprayed, 99)) if sprayed.size else 1.0
    im = ax.imshow(
        rate, origin="lower", extent=extent, cmap="viridis", interpolation="nearest", vmin=0.0, vmax=top
    )
    unit = "L/ha" if applied.unit == "L" else "model amount / ha"
    fig.colorbar(im, ax=ax, label=f"applied ({unit})", extend="max" if applied.max_l_ha > top else "neither")
    fx, fy = job.field_polygon.exterior.xy
    ax.plot(fx, fy, color="k", lw=1.2, label="field")
    for k, zone in enumerate(job.no_spray):
        zx, zy = zone.exterior.xy
        ax.fill(
            zx,
            zy,
            facecolor="none",
            edgecolor="r",
            hatch="//",
            lw=1.0,
            label="no-spray zone" if k == 0 else None,
        )
    for d in applied.drones:
        for k, run in enumerate(d.spray_tracks):
            ax.plot(run[:, 0], run[:, 1], lw=0.6, alpha=0.8, label=f"drone {d.sysid}" if k == 0 else None)
    ax.set_xlabel("east of the origin (m)")
    ax.set_ylabel("north of the origin (m)")
    ax.set_aspect("equal")
    ax.set_title(
        f"{job.field_name}, as applied: {applied.total_l:.3g} {applied.unit}\n"
        f"mean {applied.mean_l_ha:.3g}, max {applied.max_l_ha:.3g} {unit}",
        fontsize=10,
    )
    fig.legend(loc="lower center", ncol=6, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    p = Path(path)
    fig.savefig(p)
    return p
