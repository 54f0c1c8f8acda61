"""The recorded run the live map's tests play (tests/data/web-run): the first 70 s of a
`cropduster demo` run directory, trimmed by ``trim_run`` below, and checks that it is whole.

Regenerate: ``cropduster demo --out /tmp/webdemo`` then
``python -c "from tests.web.test_web_fixture import trim_run; trim_run('/tmp/webdemo')"``.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "tests" / "data" / "web-run"
MISSION = ROOT / "missions" / "demo-field.toml"
EKF_STATUS_REPORT = 193


def frame_id(frame: bytes) -> int:
    """The message id of one raw MAVLink 1 or 2 frame."""
    return frame[5] if frame[0] == 0xFE else frame[7] | frame[8] << 8 | frame[9] << 16


T_END_S = 70.0  # the four pumps have all come on by 58 s


def trim_run(src: str | Path, dst: Path = FIXTURE, t_end_s: float = T_END_S) -> Path:
    """A run directory's first ``t_end_s`` mission seconds: decisions, readings (rounded to
    10 cm and 1e-3), the tlogs' records up to then but EKF_STATUS_REPORT (the map
    does not use it), summary.json's events and series up to then, every other one of the
    emulator's truth frames up to then (float32)."""
    import struct

    from cropduster.config import load_mission
    from cropduster.web.playback import RunPlayback
    from cropduster.web.tracks import tlog_frames

    src, dst = Path(src), Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    pb = RunPlayback(src, load_mission(MISSION))
    with (src / "decisions.jsonl").open() as fi, (dst / "decisions.jsonl").open("w") as fo:
        fo.writelines(line for line in fi if json.loads(line)["t"] <= t_end_s + 1e-9)
    with (src / "readings.csv").open(newline="") as fi, (dst / "readings.csv").open("w", newline="") as fo:
        rows, out = csv.reader(fi), csv.writer(fo)
        out.writerow(next(rows))
        for r in rows:
            if float(r[0]) <= t_end_s:
                out.writerow(
                    [
                        r[0],
                        r[1],
                        f"{float(r[2]):.2f}",
                        f"{float(r[3]):.1f}",
                        f"{float(r[4]):.1f}",
                        f"{float(r[5]):.3f}",
                        r[6],
                        r[7],
                    ]
                )
    wall_end = pb.wall_t0 + (t_end_s + 1.0) / pb.speedup
    for p in sorted(src.glob("vehicle-*.tlog")):
        recs = [
            (t, f)
            for t, f in tlog_frames(p.read_bytes())
            if t <= wall_end and frame_id(f) != EKF_STATUS_REPORT
        ]
        (dst / p.name).write_bytes(b"".join(struct.pack(">Q", round(t * 1e6)) + f for t, f in recs))
    s = json.loads((src / "summary.json").read_text())
    keep = [i for i, t in enumerate(s.get("t", [])) if t <= t_end_s]
    for k in ("t", "total", "amount_estimate", "amount_truth", "amount_uncontrolled"):
        if k in s:
            s[k] = [s[k][i] for i in keep]
    for v in s.get("vehicles", []):
        v["events"] = [e for e in v["events"] if e[0] <= t_end_s]
    s["t_end_s"] = t_end_s
    (dst / "summary.json").write_text(json.dumps(s, indent=1) + "\n")
    if (src / "emulator" / "truth.npz").exists():
        (dst / "emulator").mkdir(exist_ok=True)
        with np.load(src / "emulator" / "truth.npz") as z:
            keep_t = z["t_s"] - float(s["truth_offset_s"]) <= t_end_s
            keep_t[1::2] = False  # every other frame: ~20 s apart
            np.savez_compressed(
                dst / "emulator" / "truth.npz",
                t_s=z["t_s"][keep_t],
                values=z["values"][keep_t].astype(np.float32),
            )
    return dst


def test_the_fixture_is_a_whole_small_run_directory():
    files = sorted(p.relative_to(FIXTURE).as_posix() for p in FIXTURE.rglob("*") if p.is_file())
    assert files == [
        "decisions.jsonl",
        "emulator/truth.npz",
        "readings.csv",
        "summary.json",
        "vehicle-1.tlog",
        "vehicle-2.tlog",
        "vehicle-3.tlog",
        "vehicle-4.tlog",
    ]
    assert sum((FIXTURE / f).stat().st_size for f in files) < 1_000_000
    ticks = [json.loads(line)["t"] for line in (FIXTURE / "decisions.jsonl").open()]
    assert ticks[0] == 0.0 and ticks[-1] == T_END_S and len(ticks) == 351
    with (FIXTURE / "readings.csv").open(newline="") as fh:
        status = [r["status"] for r in csv.DictReader(fh)]
    assert "rejected" in status and status.count("accepted") > 10_000
