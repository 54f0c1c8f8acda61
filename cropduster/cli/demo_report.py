"""The demo's report: the world's truth on the planner's time axis (and the uncontrolled
world's), snapshots.png with the truth above the estimate, readings by verdict, and the closing
screen (`summary_screen`)."""

from __future__ import annotations

import csv
import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from cropduster.config import Mission
from cropduster.observer.host import uncontrolled_amounts

__all__ = ["reading_verdicts", "summary_screen", "truth_at", "truth_snapshots", "truth_summary"]


def truth_summary(
    mission: Mission, t: list[float], amount_estimate: list[float], offset_s: float, amount_json: Path
) -> dict[str, Any]:
    """The world's truth on the planner's time axis, and the uncontrolled world's."""
    truth = json.loads(amount_json.read_text())
    tt = np.asarray(t, dtype=float) + offset_s
    amount = np.interp(tt, truth["t_s"], truth["amount"])
    base = uncontrolled_amounts(mission, tt)

    def fop(a: np.ndarray) -> float:
        return float(a[-1] / np.max(a)) if len(a) and np.max(a) > 0 else 0.0

    return {
        "t": list(map(float, t)),
        "amount_truth": amount.tolist(),
        "amount_estimate": list(map(float, amount_estimate)),
        "final_over_peak": fop(amount),
        "uncontrolled_final_over_peak": fop(base),
        "amount_uncontrolled": base.tolist(),
        "truth_offset_s": offset_s,
        "removed_by_sysid": truth.get("removed", {}),
    }


def truth_at(t_truth: np.ndarray, values: np.ndarray, t_s: float) -> np.ndarray:
    """The truth field at mission time `t_s`, linear in time between the two snapshots around it
    (the first or last snapshot outside their span)."""
    k = int(np.searchsorted(t_truth, t_s))
    if k <= 0:
        return np.asarray(values[0], dtype=float)
    if k >= len(t_truth):
        return np.asarray(values[-1], dtype=float)
    t0, t1 = float(t_truth[k - 1]), float(t_truth[k])
    w = (t_s - t0) / (t1 - t0) if t1 > t0 else 1.0
    return np.asarray((1.0 - w) * values[k - 1] + w * values[k], dtype=float)


def truth_snapshots(svc: Any, truth_npz: Path, offset_s: float, path: Path) -> Path | None:
    """snapshots.png with the world's truth above the planner's estimate at the same six
    times (the estimate's frames, evenly picked; the emulator's truth.npz holds a snapshot every
    10 s of its own clock, so the truth is interpolated to each time: truth_at), in place of the
    service's estimate-only figure; drones and goals as at that time."""
    from cropduster import plots

    frames = svc.gridded_frames()  # the service's estimate frames (on the mission grid)
    if not frames or not truth_npz.is_file():
        return None
    with np.load(truth_npz) as z:
        t_truth, values = z["t_s"] - offset_s, z["values"]
    pick = [frames[int(round(k))] for k in np.linspace(0, len(frames) - 1, 6)]
    if values.shape[1:] != np.shape(pick[0][1]):
        return None  # not the mission's grid: keep the service's figure
    m = svc.mission
    xmin, ymin, xmax, ymax = m.field.polygon.bounds
    truth = [(float(fr[0]), truth_at(t_truth, values, float(fr[0])), fr[2], fr[3]) for fr in pick]
    return plots.plot_snapshots(
        truth,
        (xmin, xmax, ymin, ymax),
        path,
        label=plots.TRUTH,
        sensors=np.asarray(m.sensors.positions_m).reshape(-1, 2),
        estimates=[fr[1] for fr in pick],
        estimate_t=[fr[0] for fr in pick],
        field=m.field.polygon,
        no_spray=m.field.no_spray,
        note="the truth interpolated in time between the world's 10 s snapshots",
    )


def reading_verdicts(readings_csv: Path) -> Counter[str]:
    """How many rows of a run's readings.csv were accepted and rejected by each reason
    (`accepted`, `outside`, `negative`, ..., every `malformed: ...` as `malformed`)."""
    verdicts: Counter[str] = Counter()
    if not readings_csv.is_file():
        return verdicts
    with open(readings_csv, newline="") as fh:
        for row in csv.DictReader(fh):
            why = row.get("reason") or ""
            verdicts["accepted" if row.get("status") == "accepted" else why.split(":")[0]] += 1
    return verdicts


def _fop(a: list[float]) -> tuple[float, float, float]:
    """(peak, final, final / peak) of an amount series (zeros when empty)."""
    peak = max(a, default=0.0)
    final = a[-1] if a else 0.0
    return peak, final, (final / peak if peak > 0 else 0.0)


def summary_screen(
    s: dict[str, Any],
    verdicts: Counter[str],
    *,
    drones: int,
    wall_s: float,
    errors: int,
    link_timeout_s: float,
    start_s: float,
    out: Path,
    world_dir: str = "emulator",
) -> str:
    """The demo's closing screen from its summary.json `s` and readings.csv verdicts: the pest
    amount flown vs without control, the estimate's error, the readings, the command lag
    against its healthy bound (a WARNING line when its p99 exceeds vehicles.link_timeout_s),
    and each drone's refills and its time queued for the station."""
    w = 44  # label column

    def row(label: str, value: str, note: str = "") -> str:
        return f"    {label:<{w}}{value:>10}{'   ' + note if note else ''}"

    lines = [
        f"cropduster demo: {s['mission']}, {drones} drones, {s['t_end_s']:.0f} s flown in "
        f"{wall_s:.0f} s wall (stopped by {s['stopped_by']})",
        *([f"  autopilot: {s['autopilot']}"] if s.get("autopilot") else []),
        "",
        f"  {'pest amount (model units)':<{w + 2}}{'peak':>10}{'final':>10}{'final/peak':>12}",
    ]
    for label, key in (
        ("flown (the world's truth)", "amount_truth"),
        ("the same world without control", "amount_uncontrolled"),
        ("flown (the planner's estimate)", "amount_estimate"),
    ):
        peak, final, ratio = _fop(s[key])
        lines.append(f"    {label:<{w}}{peak:>10.3g}{final:>10.3g}{ratio:>12.3f}")
    t = np.asarray(s["t"], dtype=float)
    est, truth = np.asarray(s["amount_estimate"], float), np.asarray(s["amount_truth"], float)
    keep = (t >= start_s) & (truth > 0)
    if keep.any():
        rel = 100 * np.abs(est[keep] - truth[keep]) / truth[keep]
        k = int(np.argmax(rel))
        lines += [
            f"  estimate error |estimate - truth| / truth from t = {start_s:g} s (control on)",
            row("median error", f"{np.median(rel):.1f} %"),
            row("worst error", f"{rel[k]:.1f} %", f"at t = {t[keep][k]:.0f} s"),
        ]
    verdicts = Counter(verdicts)
    accepted = verdicts.pop("accepted", 0)
    rejected = sorted(verdicts.items(), key=lambda kv: (-kv[1], kv[0]))
    unread = int(s["readings_received"]) - accepted - sum(verdicts.values())
    lines += [
        "",
        f"  {'readings received':<{w + 2}}{s['readings_received']:>10}",
        row("accepted", str(accepted)),
    ]
    lines += [row(f"rejected: {why}", str(n)) for why, n in rejected] or [row("rejected", "0")]
    if unread:
        lines.append(row("arrived after the last tick (not read)", str(unread)))
    lines.append(
        f"  {'sensor samples that never arrived':<{w + 2}}{s['readings_missed']:>10}"
        "   gaps in a sensor's sequence"
    )
    lag = s["lag_s"]
    lines += [
        "",
        f"  command lag behind the mission clock ({s['ticks']} ticks)",
        row("median lag", f"{lag['median']:.2f} s"),
        row("p99 lag", f"{lag['p99']:.2f} s"),
        row("max lag", f"{lag['max']:.2f} s"),
        row("healthy: below vehicles.link_timeout_s", f"{link_timeout_s:.2f} s"),
    ]
    if lag["p99"] > link_timeout_s:
        lines += [
            f"  WARNING: command lag p99 {lag['p99']:.2f} s exceeds vehicles.link_timeout_s "
            f"= {link_timeout_s:g} s:",
            "           the run completed, but the planner fell behind and its commands reached",
            "           the drones late (an overloaded machine? a lower --speedup helps)",
        ]
    refills = s.get("refills") or []
    if refills:
        queue = s.get("refill_queue_s") or [0.0] * len(refills)
        lines += [
            "",
            f"  refills at the station ({sum(refills)} in all)",
            *(
                row(f"drone {k + 1}: refills, queue", f"{n}, {q:.0f} s")
                for k, (n, q) in enumerate(zip(refills, queue, strict=False))
            ),
        ]
    lines += [
        "",
        f"  link/vehicle errors: {errors}",
        f"  run directory: {out} (summary.json, decisions.jsonl, readings.csv, vehicle-*.tlog, "
        f"figures, {world_dir}/)",
    ]
    return "\n".join(lines)
