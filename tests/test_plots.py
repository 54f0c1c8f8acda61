"""Snapshot figures say what they show (truth, estimate) and outline the field and no-spray zones
on every panel; the demo puts the emulator's truth above the planner's estimate."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
from shapely.geometry import Polygon

from cropduster import plots
from cropduster.cli import demo
from cropduster.config import load_mission

ROOT = Path(__file__).resolve().parents[1]
FIELD = Polygon([(0, 0), (40, 0), (20, 30)])
ZONE = Polygon([(15, 5), (25, 5), (25, 12), (15, 12)])
EXTENT = (0.0, 40.0, 0.0, 30.0)


def _frame(t: float, seed: int) -> tuple:
    rng = np.random.default_rng(seed)
    return (t, rng.random((7, 9)), np.array([[10.0, 5.0]]), np.array([[12.0, 6.0]]))


def _outlined(ax) -> bool:
    field = np.c_[FIELD.exterior.xy]
    zone = np.asarray(ZONE.exterior.coords)
    has_field = any(np.allclose(ln.get_xydata(), field) for ln in ax.lines
                    if len(ln.get_xydata()) == len(field))
    has_zone = any(np.allclose(p.get_xy(), zone) and p.get_hatch() for p in ax.patches)
    return has_field and has_zone


def test_truth_above_estimate_every_panel_outlined() -> None:
    frames = [_frame(float(t), k) for k, t in enumerate((1, 2, 3, 4, 5, 6))]
    est = [_frame(0.0, 10 + k)[1] for k in range(6)]
    fig = plots.snapshot_figure(frames, EXTENT, label=plots.TRUTH, estimates=est,
                                estimate_t=[1.5, 2.5, 3.5, 4.5, 5.5, 6.5], field=FIELD,
                                no_spray=[ZONE])
    axes = [a for a in fig.axes if a.get_title()]  # the panels (colour bars have none)
    titles = [a.get_title() for a in axes]
    assert titles[:6] == [f"truth, t = {t:.2f} s" for t in (1, 2, 3, 4, 5, 6)]
    assert titles[6:] == [f"estimate, t = {t + 0.5:.2f} s" for t in (1, 2, 3, 4, 5, 6)]
    assert all(_outlined(a) for a in axes)
    title = fig._suptitle.get_text()
    assert "the truth (top), the planner's estimate" in title and "no-spray zones" in title


def test_estimate_only_is_titled_estimate() -> None:
    fig = plots.snapshot_figure([_frame(1.0, 0), _frame(2.0, 1)], EXTENT, field=FIELD,
                                no_spray=[ZONE])
    used = [a for a in fig.axes if a.get_title()]
    assert [a.get_title() for a in used] == ["estimate, t = 1.00 s", "estimate, t = 2.00 s"]
    assert all(_outlined(a) for a in used)
    assert fig._suptitle.get_text().startswith("pest density: the planner's estimate\n")


def test_demo_snapshots_take_the_nearest_truth(tmp_path: Path, monkeypatch) -> None:
    mission = load_mission(ROOT / "missions" / "demo-field.toml")
    shape = (int(mission.model.ny) + 1, int(mission.model.nx) + 1)
    est = [(10.0 * k, np.full(shape, float(k)), np.zeros((4, 2)), np.ones((4, 2)))
           for k in range(1, 12)]
    world_t = np.arange(0.0, 200.0, 10.0) + 3.0  # the world's clock: mission + offset 15 s
    np.savez(tmp_path / "truth.npz", t_s=world_t,
             values=np.stack([np.full(shape, t) for t in world_t]))
    svc = SimpleNamespace(mission=mission, _gridded_frames=lambda: est)
    seen = {}
    monkeypatch.setattr(plots, "plot_snapshots", lambda frames, extent, path, **kw:
                        seen.update(frames=frames, extent=extent, **kw))
    demo.truth_snapshots(svc, tmp_path / "truth.npz", 15.0, tmp_path / "snapshots.png")
    picked = [10.0, 30.0, 50.0, 70.0, 90.0, 110.0]  # 6 of the 11 estimate frames, evenly
    assert seen["estimate_t"] == picked and seen["label"] == plots.TRUTH
    truth_t = [fr[0] for fr in seen["frames"]]  # nearest world snapshot, in mission time
    np.testing.assert_allclose(truth_t, [8.0, 28.0, 48.0, 68.0, 88.0, 108.0])
    np.testing.assert_allclose([fr[1][0, 0] for fr in seen["frames"]],
                               np.asarray(truth_t) + 15.0)  # the value is its world time
    assert seen["field"] is mission.field.polygon and seen["no_spray"] == mission.field.no_spray
