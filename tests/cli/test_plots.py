"""Snapshot figures say what they show (truth, estimate) and outline the field and no-spray zones
on every panel; the demo puts the emulator's truth above the planner's estimate."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
from shapely.geometry import Polygon

from cropduster import plots
from cropduster.cli import demo_report as demo
from cropduster.config import load_mission

ROOT = Path(__file__).resolve().parents[2]
FIELD = Polygon([(0, 0), (40, 0), (20, 30)])
ZONE = Polygon([(15, 5), (25, 5), (25, 12), (15, 12)])
EXTENT = (0.0, 40.0, 0.0, 30.0)


def _frame(t: float, seed: int) -> tuple:
    rng = np.random.default_rng(seed)
    return (t, rng.random((7, 9)), np.array([[10.0, 5.0]]), np.array([[12.0, 6.0]]))


def _outlined(ax) -> bool:
    field = np.c_[FIELD.exterior.xy]
    zone = np.asarray(ZONE.exterior.coords)
    has_field = any(
        np.allclose(ln.get_xydata(), field) for ln in ax.lines if len(ln.get_xydata()) == len(field)
    )
    has_zone = any(np.allclose(p.get_xy(), zone) and p.get_hatch() for p in ax.patches)
    return has_field and has_zone


def test_truth_above_estimate_every_panel_outlined() -> None:
    frames = [_frame(float(t), k) for k, t in enumerate((1, 2, 3, 4, 5, 6))]
    est = [_frame(0.0, 10 + k)[1] for k in range(6)]
    fig = plots.snapshot_figure(
        frames,
        EXTENT,
        label=plots.TRUTH,
        estimates=est,
        estimate_t=[1.5, 2.5, 3.5, 4.5, 5.5, 6.5],
        field=FIELD,
        no_spray=[ZONE],
    )
    axes = [a for a in fig.axes if a.get_title()]  # the panels (colour bars have none)
    titles = [a.get_title() for a in axes]
    assert titles[:6] == [f"truth, t = {t:.2f} s" for t in (1, 2, 3, 4, 5, 6)]
    assert titles[6:] == [f"estimate, t = {t + 0.5:.2f} s" for t in (1, 2, 3, 4, 5, 6)]
    assert all(_outlined(a) for a in axes)
    title = fig._suptitle.get_text()
    assert "the truth (top), the planner's estimate" in title and "no-spray zones" in title


def test_estimate_only_is_titled_estimate() -> None:
    fig = plots.snapshot_figure([_frame(1.0, 0), _frame(2.0, 1)], EXTENT, field=FIELD, no_spray=[ZONE])
    used = [a for a in fig.axes if a.get_title()]
    assert [a.get_title() for a in used] == ["estimate, t = 1.00 s", "estimate, t = 2.00 s"]
    assert all(_outlined(a) for a in used)
    assert fig._suptitle.get_text().startswith("pest density: the planner's estimate\n")


def test_demo_snapshots_show_truth_and_estimate_at_the_same_times(tmp_path: Path, monkeypatch) -> None:
    """The world snapshots every 10 s of its own clock, offset from the mission clock: the truth
    is interpolated to each estimate frame's time, so both rows carry one time."""
    mission = load_mission(ROOT / "missions" / "demo-field.toml")
    shape = (int(mission.model.ny) + 1, int(mission.model.nx) + 1)
    est = [(10.0 * k, np.full(shape, float(k)), np.zeros((4, 2)), np.ones((4, 2))) for k in range(1, 12)]
    world_t = np.arange(0.0, 200.0, 10.0) + 3.0  # the world's clock: mission + offset 15 s
    np.savez(tmp_path / "truth.npz", t_s=world_t, values=np.stack([np.full(shape, t) for t in world_t]))
    svc = SimpleNamespace(mission=mission, gridded_frames=lambda: est)
    seen = {}
    monkeypatch.setattr(
        plots,
        "plot_snapshots",
        lambda frames, extent, path, **kw: seen.update(frames=frames, extent=extent, **kw),
    )
    demo.truth_snapshots(svc, tmp_path / "truth.npz", 15.0, tmp_path / "snapshots.png")
    picked = [10.0, 30.0, 50.0, 70.0, 90.0, 110.0]  # 6 of the 11 estimate frames, evenly
    assert seen["estimate_t"] == picked and seen["label"] == plots.TRUTH
    assert [fr[0] for fr in seen["frames"]] == picked  # the truth at the estimate's times
    np.testing.assert_allclose(
        [fr[1][0, 0] for fr in seen["frames"]], np.asarray(picked) + 15.0
    )  # linear in time: its world time
    assert [fr[1][0, 0] for fr in seen["frames"]] != [t + 13.0 for t in picked]  # not nearest
    assert "interpolated" in seen["note"]
    assert seen["field"] is mission.field.polygon and seen["no_spray"] == mission.field.no_spray


def test_truth_at_interpolates_and_holds_at_the_ends() -> None:
    t = np.array([0.0, 10.0, 20.0])
    values = np.stack([np.full((2, 2), v) for v in (0.0, 1.0, 3.0)])
    assert [float(demo.truth_at(t, values, s)[0, 0]) for s in (-5.0, 0.0, 2.5, 10.0, 15.0, 25.0)] == [
        0.0,
        0.0,
        0.25,
        1.0,
        2.0,
        3.0,
    ]


def test_snapshot_axes_are_labelled_in_metres() -> None:
    frames = [_frame(float(t), k) for k, t in enumerate((1, 2, 3))]
    fig = plots.snapshot_figure(
        frames,
        EXTENT,
        label=plots.TRUTH,
        estimates=[f[1] for f in frames],
        field=FIELD,
        no_spray=[ZONE],
        note="a note",
    )
    panels = [a for a in fig.axes if a.get_title()]
    assert all(a.get_xlabel() == plots.X_LABEL for a in panels)
    assert [a.get_ylabel() for a in panels] == [plots.Y_LABEL, "", ""] * 2  # left column only
    bars = [a for a in fig.axes if a.get_label() == "<colorbar>"]
    # in drawing order (truth, estimate of each time): the right column's pair is labelled
    assert [a.get_ylabel() for a in bars] == ["", "", "", "", plots.DENSITY_LABEL, plots.DENSITY_LABEL]
    assert fig._suptitle.get_text().endswith("\na note")


def test_gif_scale_falls_with_the_pest_and_never_rises() -> None:
    peaks = [1.0, 4.0, 10.0, 6.0, 2.0, 2.5, 0.5]
    frames = [(float(k), np.full((3, 3), p)) for k, p in enumerate(peaks)]
    np.testing.assert_allclose(plots.gif_scales(frames), [10, 10, 10, 6, 2.5, 2.5, 0.5])


def test_gif_keeps_the_remaining_pest_visible(tmp_path: Path) -> None:
    """Twenty frames decaying a hundredfold: the last frame still shows its pest in the colour
    scale's darkest tones (one fixed scale would draw it all but white)."""
    from PIL import Image

    yy, xx = np.mgrid[0:31, 0:41]
    blob = np.exp(-((xx - 20.0) ** 2 + (yy - 15.0) ** 2) / 50.0)
    away = np.array([[-1e3, -1e3]])  # drones and goals outside the picture
    frames = [(10.0 * k, blob * 0.01 ** (k / 19), away, away) for k in range(20)]
    path = plots.animate_field(frames, EXTENT, tmp_path / "field.gif", label=plots.TRUTH)
    with Image.open(path) as im:
        assert im.n_frames == 20
        im.seek(19)
        rgb = np.asarray(im.convert("RGB")).astype(int)
    h, w, _ = rgb.shape
    panel = rgb[int(0.2 * h) : int(0.8 * h), int(0.2 * w) : int(0.7 * w)]  # inside the map axes
    dark = (panel[..., 0] < 170) & (panel[..., 1] < 100) & (panel[..., 2] < 60)
    assert dark.sum() > 50
