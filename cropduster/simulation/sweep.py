"""`cropduster sweep`: the grid of mission variants, run in parallel.

Every case is the mission file plus `--set` overrides plus one value of every `--param`. All are
loaded and validated first (a bad value stops the sweep before any case runs), then each case
travels as a MissionBundle (TOML text and side files, no paths) to where it runs: local
processes by default (concurrent.futures), a Dask distributed cluster when `--scheduler ADDRESS`
is given. A case runs in a scratch folder and sends back its CSV row and the files it wrote,
which land in `DIR/NNN_key=value_.../` here; then `DIR/cases.csv` (peak, final, ... per case)
and `DIR/overlay.png` (all curves). Workers need cropduster installed, no shared filesystem.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import re
import sys
import tempfile
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cropduster import plots
from cropduster.config import load_mission
from cropduster.errors import ConfigError
from cropduster.simulation.bundle import MissionBundle
from cropduster.simulation.closed_loop import SimOptions, validate
from cropduster.simulation.runner import run_simulation

__all__ = [
    "Case",
    "CaseResult",
    "parse_param",
    "expand",
    "prepare",
    "run_case",
    "run_cases",
    "write_outputs",
    "run_sweep",
]

CSV_FIELDS = (
    "case",
    "folder",
    "peak",
    "peak_t",
    "final",
    "final_over_peak",
    "amount_final",
    "sprayed_total",
    "killed_total",
    "sensors_read_total",
    "wall_time_s",
)


@dataclass(frozen=True)
class Case:
    """One point of the grid: its name, folder and the overrides that define it."""

    index: int
    name: str
    folder: str
    overrides: tuple[str, ...]


def parse_param(text: str) -> tuple[str, list[str]]:
    """'model.alpha=0.7,0.8' -> ('model.alpha', ['0.7', '0.8'])."""
    if "=" not in text:
        raise ConfigError("--param", text, "must be key.path=v1,v2,...")
    key, _, values = text.partition("=")
    key = key.strip()
    vals = [v.strip() for v in values.split(",") if v.strip()]
    if not key or not vals:
        raise ConfigError("--param", text, "needs a key path and at least one value")
    return key, vals


def _slug(s: str) -> str:
    """A folder-safe form of a case name (80 characters at most)."""
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", s)[:80]


def expand(params: Sequence[str], base: Sequence[str] = ()) -> list[Case]:
    """The full grid (cartesian product) of `--param` values, each with the base overrides."""
    parsed = [parse_param(p) for p in params]
    if not parsed:
        raise ConfigError("--param", None, "give at least one --param key.path=v1,v2,...")
    keys = [k for k, _ in parsed]
    if len(set(keys)) != len(keys):
        raise ConfigError("--param", keys, "a key path appears twice")
    cases = []
    for i, combo in enumerate(itertools.product(*[v for _, v in parsed])):
        sets = tuple(f"{k}={v}" for k, v in zip(keys, combo, strict=True))
        name = ",".join(sets)
        cases.append(Case(i, name, f"{i:03d}_{_slug('_'.join(sets))}", tuple(base) + sets))
    return cases


@dataclass(frozen=True)
class CaseResult:
    """What a case sends back from where it ran: its CSV row (with the t/total curve) and the
    files it wrote, by name."""

    row: dict[str, Any]
    files: tuple[tuple[str, bytes], ...]


def prepare(
    mission_path: str | Path, params: Sequence[str], base: Sequence[str] = (), control: bool = True
) -> list[tuple[Case, MissionBundle]]:
    """The grid, every case loaded and validated (a bad value fails here with its key path,
    before any case runs), each bundled to travel without the mission's files."""
    prepared = []
    for c in expand(params, base):
        mission = load_mission(mission_path, overrides=c.overrides)
        validate(mission, SimOptions(control=control))
        prepared.append((c, MissionBundle.of(mission)))
    return prepared


def run_case(bundle: MissionBundle, case: Case, control: bool = True) -> CaseResult:
    """Run one case (in a worker process or on a Dask worker) in a scratch folder."""
    with bundle.opened() as mission, tempfile.TemporaryDirectory(prefix="cropduster-case-") as d:
        s = run_simulation(mission, Path(d), control=control, baseline=False, progress=False)
        files = tuple((p.name, p.read_bytes()) for p in sorted(Path(d).iterdir()) if p.is_file())
    row = {k: s.get(k) for k in CSV_FIELDS if k in s}
    row.update(case=case.name, folder=case.folder, t=s["t"], total=s["total"])
    return CaseResult(row, files)


def run_cases(
    prepared: Sequence[tuple[Case, MissionBundle]],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    control: bool = True,
    progress: bool = False,
) -> list[CaseResult]:
    """Run every prepared case (local processes, or the Dask cluster at `scheduler`); results
    in case order."""
    results: dict[int, CaseResult] = {}
    bar = None
    if progress and sys.stderr.isatty():
        from tqdm import tqdm  # only on a terminal

        bar = tqdm(total=len(prepared), desc="sweep", unit="case")

    def done(case: Case, result: CaseResult) -> None:
        """Keep a finished case's result and advance the bar."""
        results[case.index] = result
        if bar is not None:
            bar.update(1)

    try:
        if scheduler:
            try:  # heavy, and an extra: only when a cluster is asked for
                from distributed import Client
                from distributed import as_completed as dask_completed
            except ImportError:  # an option this installation cannot serve: bad input, exit 2
                raise ConfigError(
                    "--scheduler", scheduler, "Dask is not installed: pip install -e '.[cluster]'"
                ) from None

            try:
                client = Client(scheduler, timeout=10)
            except (OSError, TimeoutError) as exc:
                raise ConnectionError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
            with client:
                remote = {client.submit(run_case, b, c, control, pure=False): c for c, b in prepared}
                for f in dask_completed(remote):
                    done(remote[f], f.result())
        else:
            n = workers if workers else min(len(prepared), os.cpu_count() or 1)
            if n <= 1:
                for c, b in prepared:
                    done(c, run_case(b, c, control))
            else:
                with ProcessPoolExecutor(max_workers=n) as ex:
                    futs = {ex.submit(run_case, b, c, control): c for c, b in prepared}
                    for f in as_completed(futs):
                        done(futs[f], f.result())
    finally:
        if bar is not None:
            bar.close()
    return [results[c.index] for c, _ in prepared]


def write_outputs(results: Sequence[CaseResult], out: Path, title: str) -> list[dict[str, Any]]:
    """Each case's files into its folder, then cases.csv, sweep.json and overlay.png; the rows."""
    rows = [r.row for r in results]
    for r in results:
        folder = out / r.row["folder"]
        folder.mkdir(parents=True, exist_ok=True)
        for name, data in r.files:
            (folder / name).write_bytes(data)
    with open(out / "cases.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for row in rows:
            w.writerow(row)
    plots.plot_overlay([(r["case"], r["t"], r["total"]) for r in rows], out / "overlay.png", title=title)
    (out / "sweep.json").write_text(
        json.dumps([{k: r.get(k) for k in CSV_FIELDS} for r in rows], indent=1) + "\n", encoding="utf-8"
    )
    return rows


def run_sweep(
    mission_path: str | Path,
    params: Sequence[str],
    out: str | Path,
    *,
    base: Sequence[str] = (),
    workers: int | None = None,
    scheduler: str | None = None,
    control: bool = True,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """Prepare (validate every case first: fail fast), run them all, write the outputs; the rows."""
    prepared = prepare(mission_path, params, base, control)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = run_cases(prepared, workers=workers, scheduler=scheduler, control=control, progress=progress)
    return write_outputs(results, out, title=Path(mission_path).stem)
