"""Figures and animations (matplotlib, Agg canvas only: no display, no pyplot global state).

total.png — the paper's y-axis (sum of sensor readings) for controlled vs uncontrolled runs;
snapshots.png — the density at 6 times with drones (blue) and CVT goals (red) like the paper, titled
by what it is (the truth, the planner's estimate, or both in two row pairs at the same times), the
field outline and its no-spray zones on every panel, axes in metres east and north; field.gif — an
animation of the same with a colour bar, the time in its title and a colour scale that falls with
the pest (gif_scales); overlay.png — one curve per sweep case.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.patches import Polygon as PolygonPatch
from shapely.geometry import Polygon

__all__ = [
    "Curve",
    "TRUTH",
    "ESTIMATE",
    "X_LABEL",
    "Y_LABEL",
    "DENSITY_LABEL",
    "node_extent",
    "plot_total",
    "plot_snapshots",
    "snapshot_figure",
    "gif_scales",
    "animate_field",
    "plot_overlay",
]

Curve = tuple[str, Sequence[float] | np.ndarray, Sequence[float] | np.ndarray]  # (label, t, total)
TRUTH, ESTIMATE = "the truth", "the planner's estimate"
X_LABEL, Y_LABEL = "x (m, east)", "y (m, north)"  # the field's local frame (cropduster.geo)
DENSITY_LABEL = "pest density (model units)"


def _figure(w: float, h: float) -> Figure:
    """A figure on its own Agg canvas (no pyplot)."""
    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def plot_total(
    curves: Sequence[Curve],
    path: str | Path,
    *,
    title: str = "",
    start_t: float | None = None,
    amounts: Sequence[Curve] = (),
) -> Path:
    """Sum of sensor readings vs time, one line per curve (e.g. controlled, uncontrolled); with
    `amounts` (e.g. the truth's pest amount and the planner's estimate of it) a second panel."""
    fig = _figure(6.0, 6.5 if amounts else 4.0)
    axes = fig.subplots(2, 1, sharex=True) if amounts else [fig.add_subplot()]
    panels = [(axes[0], curves, "sum of sensor readings")]
    if amounts:
        panels.append((axes[1], amounts, "pest amount (model units)"))
    for ax, lines, ylabel in panels:
        for label, t, y in lines:
            ax.plot(t, y, label=label, lw=1.6)
        if start_t is not None:
            ax.axvline(start_t, color="0.6", ls=":", lw=1, label="control starts")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend()
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(title)
    fig.tight_layout()
    p = Path(path)
    fig.savefig(p)
    return p


def node_extent(
    extent: tuple[float, float, float, float], shape: tuple[int, int]
) -> tuple[float, float, float, float]:
    """imshow extent that centres pixel (j, i) of a (ny+1, nx+1) node array on node
    (x_i, y_j) of the grid spanning `extent` (xmin, xmax, ymin, ymax): half a cell wider."""
    xmin, xmax, ymin, ymax = extent
    ny, nx = shape[0] - 1, shape[1] - 1
    hx = (xmax - xmin) / max(nx, 1) / 2
    hy = (ymax - ymin) / max(ny, 1) / 2
    return (xmin - hx, xmax + hx, ymin - hy, ymax + hy)


def _outline(ax: Axes, field: Polygon | None, no_spray: Sequence[Polygon]) -> None:
    """The field's boundary (black) and its no-spray zones (hatched), in metres."""
    for zone in no_spray:
        ax.add_patch(
            PolygonPatch(
                np.asarray(zone.exterior.coords), closed=True, fill=False, hatch="///", ec="0.25", lw=1.0
            )
        )
    if field is not None:
        for ring in (field.exterior, *field.interiors):
            x, y = ring.xy
            ax.plot(x, y, "-", color="black", lw=1.2)


def _draw(
    ax: Axes,
    frame: tuple,
    extent: tuple[float, float, float, float],
    vmax: float,
    sensors: np.ndarray | None = None,
    field: Polygon | None = None,
    no_spray: Sequence[Polygon] = (),
) -> AxesImage:
    """One panel: the density (t, values, positions_m, goals_m) on [0, vmax], drones, goals,
    the field and its no-spray zones, axes labelled in metres."""
    t, values, pos, goals = frame
    im = ax.imshow(
        values,
        origin="lower",
        extent=node_extent(extent, values.shape),
        cmap="YlOrBr",
        vmin=0.0,
        vmax=vmax,
        interpolation="bilinear",
    )
    if sensors is not None and len(sensors):
        ax.plot(sensors[:, 0], sensors[:, 1], ",", color="0.6", alpha=0.5)
    _outline(ax, field, no_spray)
    ax.plot(goals[:, 0], goals[:, 1], "o", mfc="none", mec="red", ms=9, mew=1.5)
    ax.plot(pos[:, 0], pos[:, 1], "o", color="blue", ms=6)
    ax.set_title(f"t = {t:.2f} s")
    ax.set_xlabel(X_LABEL)
    ax.set_ylabel(Y_LABEL)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    return im


def plot_snapshots(
    frames: Sequence[tuple],
    extent_m: tuple[float, float, float, float],
    path: str | Path,
    *,
    label: str = ESTIMATE,
    sensors: np.ndarray | None = None,
    dpi: int | None = None,
    estimates: Sequence[np.ndarray] = (),
    estimate_t: Sequence[float] = (),
    field: Polygon | None = None,
    no_spray: Sequence[Polygon] = (),
    note: str = "",
) -> Path:
    """Up to 6 density snapshots (t, values, positions_m, goals_m) on a 2x3 grid, `label` naming
    what the values are (TRUTH, or ESTIMATE: what the planner service records); each panel has
    its own colour scale (the density falls by orders of magnitude under control). With
    `estimates` (the planner's estimated density at the same times, beside frames of the
    truth; at times `estimate_t` if not the truth's) two more rows show them, on the colour
    scale of the truth above. `field` and `no_spray` (shapely polygons, metres) are outlined on
    every panel; `note`, if given, is a last line of the title (e.g. how the truth was timed)."""
    fig = snapshot_figure(
        frames,
        extent_m,
        label=label,
        sensors=sensors,
        estimates=estimates,
        estimate_t=estimate_t,
        field=field,
        no_spray=no_spray,
        note=note,
    )
    p = Path(path)
    fig.savefig(p, dpi=dpi)
    return p


def snapshot_figure(
    frames: Sequence[tuple],
    extent_m: tuple[float, float, float, float],
    *,
    label: str = ESTIMATE,
    sensors: np.ndarray | None = None,
    estimates: Sequence[np.ndarray] = (),
    estimate_t: Sequence[float] = (),
    field: Polygon | None = None,
    no_spray: Sequence[Polygon] = (),
    note: str = "",
) -> Figure:
    """The figure plot_snapshots saves."""
    frames = list(frames)[:6]
    estimates = list(estimates)[: len(frames)]
    rows = 4 if estimates else 2
    fig = _figure(12.0, 3.5 * rows)
    axes = fig.subplots(rows, 3).ravel()
    short = "estimate" if label == ESTIMATE else "truth" if label == TRUTH else label
    for k, fr in enumerate(frames):
        vmax = max(float(np.max(fr[1])), 1e-12)
        im = _draw(axes[k], fr, extent_m, vmax, sensors, field, no_spray)
        axes[k].set_title(f"{short}, t = {fr[0]:.2f} s")
        _panel_labels(fig, axes[k], im, k)
        if k < len(estimates):
            ax = axes[6 + k]
            im = _draw(ax, (fr[0], estimates[k], fr[2], fr[3]), extent_m, vmax, sensors, field, no_spray)
            ax.set_title(f"estimate, t = {estimate_t[k] if estimate_t else fr[0]:.2f} s")
            _panel_labels(fig, ax, im, k)
    used = set(range(len(frames))) | {6 + k for k in range(len(estimates))}
    for k, ax in enumerate(axes):
        if k not in used:
            ax.set_axis_off()
    what = (
        f"pest density: {label} (top), {ESTIMATE} on its colour scale (below)"
        if estimates
        else f"pest density: {label}"
    )
    outline = "; field outlined, no-spray zones hatched" if field is not None or no_spray else ""
    fig.suptitle(
        f"{what}\ndrones (blue dots), CVT goals (red circles){outline}" + (f"\n{note}" if note else "")
    )
    return fig


def gif_scales(frames: Sequence[tuple]) -> np.ndarray:
    """The top of each animation frame's colour scale: the highest density from that frame to
    the end of the run. It never rises (no flicker), reaches each frame's own peak after the
    last rise, and falls with the pest, so what remains stays visible to the last frame."""
    peaks = np.array([float(np.max(f[1])) if np.size(f[1]) else 0.0 for f in frames])
    return np.maximum(np.maximum.accumulate(peaks[::-1])[::-1], 1e-12)


def _panel_labels(fig: Figure, ax: Axes, im: AxesImage, column: int) -> None:
    """A panel's colour bar, and the labels that do not crowd its neighbours: y on the left
    column only, the colour bar's on the right column only."""
    fig.colorbar(im, ax=ax, shrink=0.8, label=DENSITY_LABEL if column % 3 == 2 else None)
    if column % 3:
        ax.set_ylabel("")


def animate_field(
    frames: Sequence[tuple],
    extent_m: tuple[float, float, float, float],
    path: str | Path,
    *,
    fps: int = 10,
    field: Polygon | None = None,
    no_spray: Sequence[Polygon] = (),
    label: str = "",
) -> Path:
    """An animated GIF of the field with drones and goals (PillowWriter), `field` and
    `no_spray` outlined, a colour bar on the falling scale of gif_scales, and a title with
    `label` (what the density is: TRUTH, ESTIMATE) and the frame's time."""
    frames = list(frames)
    if not frames:
        raise ValueError("frames: nothing to animate")
    fig = _figure(5.6, 4.8)
    ax = fig.add_axes((0.14, 0.11, 0.62, 0.78))
    cax = fig.add_axes((0.82, 0.11, 0.035, 0.78))
    scales = gif_scales(frames)
    what = f"pest density: {label}" if label else "pest density"

    def update(i: int) -> list:
        ax.clear()
        cax.clear()
        im = _draw(ax, frames[i], extent_m, float(scales[i]), field=field, no_spray=no_spray)
        ax.set_title(
            f"{what}, t = {frames[i][0]:.0f} s\ncolour scale: the peak from this time on", fontsize=9
        )
        fig.colorbar(im, cax=cax, label=DENSITY_LABEL)
        return []

    anim = FuncAnimation(fig, update, frames=len(frames), blit=False)
    p = Path(path)
    anim.save(str(p), writer=PillowWriter(fps=fps), dpi=60)
    return p


def plot_overlay(curves: Sequence[Curve], path: str | Path, *, title: str = "") -> Path:
    """Sweep overlay: sum of sensor readings vs time for every case."""
    fig = _figure(7.0, 4.5)
    ax = fig.add_subplot()
    cmap = matplotlib.colormaps["viridis"]
    n = max(len(curves), 1)
    for k, (label, t, y) in enumerate(curves):
        color = cmap(0.9 * k / max(n - 1, 1))
        ax.plot(t, y, label=label, color=color, lw=1.4)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("sum of sensor readings")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = Path(path)
    fig.savefig(p)
    return p
