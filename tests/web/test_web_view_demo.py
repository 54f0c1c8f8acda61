"""`cropduster view` end to end: a short `cropduster demo` run directory played from start to end
by the `view` command in headless Chromium, its last picture checked against the run's final
snapshots.png state: the page's drones, and the markers' pixels in the screenshot taken at the
end, where the figure's last panel draws the drones (within 1 m).

The figure's state is what the demo handed ``plots.plot_snapshots`` (a spy in the demo's own
process, SNAPSHOT_SPY), not anything view reads: the planner's positions at its last frame, from
its links, against view's from the tlogs. Skipped without Chromium by test_web_browser's import
(the same one line). ~40-60 s wall (the demo flies 60 mission seconds at speedup 10).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.web.test_web_browser import BROWSER, CHROMIUM_FLAGS, sync_playwright  # skips without one

ROOT = Path(__file__).resolve().parents[2]
T_END_S = 60.0  # the team has flown 20 s under control (control.start_s is 40 s)
MARKER = {(True, True): (0, 102, 204), (True, False): (34, 34, 34), (False, False): (153, 153, 153)}
SNAPSHOT_SPY = r"""
import json, sys
import numpy as np
from cropduster import plots
from cropduster.cli.main import main

calls = []
drawn = plots.plot_snapshots

def spy(frames, *args, **kwargs):
    calls.append([[float(f[0]), np.asarray(f[2], dtype=float).tolist()] for f in frames])
    return drawn(frames, *args, **kwargs)

plots.plot_snapshots = spy
code = main(sys.argv[2:])
with open(sys.argv[1], "w") as fh:
    json.dump(calls[-1] if calls else None, fh)  # the last figure written: the demo's snapshots.png
sys.exit(code)
"""


def short_demo(tmp_path: Path) -> tuple[Path, list]:
    """A 60 s demo run directory and the frames (t, drone positions) its snapshots.png drew."""
    from cropduster.config import load_mission

    mission = tmp_path / "demo-60.toml"
    src = ROOT / "missions" / "demo-field.toml"
    mission.write_text(load_mission(src, overrides=[f"run.t_end_s={T_END_S:g}"]).to_toml())
    run, spied = tmp_path / "demo-run", tmp_path / "snapshots.json"
    cmd = [sys.executable, "-c", SNAPSHOT_SPY, str(spied), "demo", "--mission", str(mission)]
    done = subprocess.run([*cmd, "--out", str(run)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    frames = json.loads(spied.read_text())
    assert frames and (run / "snapshots.png").stat().st_size > 10_000
    return run, frames


def start_view(run: Path, speed: float) -> tuple[subprocess.Popen, str]:
    """`cropduster view RUN --web 127.0.0.1:0` and the URL it prints."""
    cmd = [sys.executable, "-m", "cropduster", "view", str(run), "--web", "127.0.0.1:0"]
    proc = subprocess.Popen(
        [*cmd, "--speed", f"{speed:g}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if "cropduster view: http" not in line:
        proc.kill()
        raise AssertionError(f"view printed {line!r}: {proc.communicate(timeout=10)[1][-2000:]}")
    return proc, line.split("cropduster view: ", 1)[1].strip()


def marker_centred(shot: np.ndarray, px: float, py: float, rgb: tuple[int, int, int]) -> bool:
    """Every pixel within 3 px of (px, py) is the marker's colour: the marker's 6 px disc is
    centred within 2.5 px of the point (its edge pixels are antialiased, so 5.5 px are exact)."""
    cx, cy = int(round(px)), int(round(py))
    for dy in range(-3, 4):
        for dx in range(-3, 4):
            if dx * dx + dy * dy <= 9:
                got = shot[cy + dy, cx + dx, :3].astype(int)
                if np.abs(got - np.array(rgb)).max() > 8:
                    return False
    return True


def test_view_plays_a_demo_run_to_its_end_where_snapshots_png_leaves_the_drones(tmp_path):
    from matplotlib.image import imread

    run, frames = short_demo(tmp_path)
    t_last, final = frames[-1]
    assert abs(t_last - T_END_S) < 0.5 and len(final) == 4
    proc, url = start_view(run, speed=20.0)
    try:
        with sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(
                str(tmp_path / "profile"),
                executable_path=BROWSER,
                headless=True,
                args=CHROMIUM_FLAGS,
                viewport={"width": 1400, "height": 760},
            )
            page = ctx.new_page()
            page.goto(url)
            page.wait_for_function(
                "() => window.cropdusterMap && cropdusterMap.drones.length === 4", timeout=20_000
            )
            t0 = time.monotonic()
            page.wait_for_function("() => cropdusterMap.ended === true", timeout=60_000)
            wall = time.monotonic() - t0
            end = page.evaluate("() => ({t: cropdusterMap.t, drones: cropdusterMap.drones})")
            box = page.locator("#map").bounding_box()
            assert box is not None
            size = page.evaluate(
                "() => { const c = document.getElementById('map'); return [c.width, c.height]; }"
            )
            bounds = page.evaluate("() => cropdusterMap.field.bounds")
            shot_path = tmp_path / "view-end.png"
            page.screenshot(path=str(shot_path))
            ctx.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err[-2000:]
    assert end["t"] == pytest.approx(t_last, abs=0.01) and wall > T_END_S / 20.0 * 0.8  # played, not jumped
    shot = (imread(shot_path) * 255).round().astype(np.uint8)
    xmin, ymin, xmax, ymax = bounds
    m, w, h = 12, size[0], size[1]  # map.js transform(): a 12 px margin, one scale for x and y
    s = min((w - 2 * m) / (xmax - xmin), (h - 2 * m) / (ymax - ymin))
    css = (box["width"] - 2) / w  # the canvas's 1 px border
    for d in end["drones"]:
        want = final[d["index"]]
        assert np.hypot(d["x"] - want[0], d["y"] - want[1]) < 1.0, (d, want)
        px = box["x"] + 1 + (m + (want[0] - xmin) * s) * css
        py = box["y"] + 1 + (h - m - (want[1] - ymin) * s) * css
        assert marker_centred(shot, px, py, MARKER[(d["armed"], d["pump"] and d["armed"])]), (d, want)
