"""`cropduster sweep`: the grid of mission variants, run in parallel.

Every case is the mission file plus `--set` overrides plus one value of every `--param`; it runs
in its own subfolder (`DIR/NNN_key=value_.../`, summary.json and figures). Local processes by
default (concurrent.futures); on a Dask distributed cluster when `--scheduler ADDRESS` is given.
Then `DIR/cases.csv` (peak, final, ... per case) and `DIR/overlay.png` (all curves).

On a Dask cluster every worker must have cropduster installed and see the mission file and DIR
at the same paths (a shared filesystem): cases write their folders where they run.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import re
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cropduster import plots
from cropduster.cli_args import add_mission_arguments
from cropduster.config import load_mission
from cropduster.errors import ConfigError
from cropduster.runner import run_simulation
from cropduster.simulate import SimOptions, validate

__all__ = ["Case", "parse_param", "expand", "run_case", "run_sweep", "configure", "run"]

CSV_FIELDS = ("case", "folder", "peak", "peak_t", "final", "final_over_peak", "amount_final",
              "sprayed_total", "killed_total", "sensors_read_total", "wall_time_s")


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


def run_case(mission_path: str, case: Case, out: str, control: bool = True,
             baseline: bool = False) -> dict[str, Any]:
    """Run one case (in a worker process or on a Dask worker); return its CSV row."""
    mission = load_mission(mission_path, overrides=case.overrides)
    folder = Path(out) / case.folder
    s = run_simulation(mission, folder, control=control, baseline=baseline, progress=False)
    row = {k: s.get(k) for k in CSV_FIELDS if k in s}
    row.update(case=case.name, folder=case.folder)
    row["t"] = s["t"]
    row["total"] = s["total"]
    return row


def run_sweep(mission_path: str | Path, params: Sequence[str], out: str | Path, *,
              base: Sequence[str] = (), workers: int | None = None,
              scheduler: str | None = None, control: bool = True,
              progress: bool = False) -> list[dict[str, Any]]:
    """Validate every case first (fail fast), run them all, write cases.csv and overlay.png."""
    mission_path = str(Path(mission_path).resolve())
    out = Path(out)
    cases = expand(params, base)
    for c in cases:  # a bad value fails here, before any case runs, with its key path
        validate(load_mission(mission_path, overrides=c.overrides), SimOptions(control=control))
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[int, dict[str, Any]] = {}
    bar = None
    if progress and sys.stderr.isatty():
        from tqdm import tqdm  # only on a terminal

        bar = tqdm(total=len(cases), desc="sweep", unit="case")
    try:
        if scheduler:
            from distributed import Client  # heavy: only when a cluster is asked for
            from distributed import as_completed as dask_completed

            try:
                client = Client(scheduler, timeout=10)
            except (OSError, TimeoutError) as exc:
                raise ConnectionError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
            with client:
                futs = {client.submit(run_case, mission_path, c, str(out), control, False,
                                      pure=False): c for c in cases}
                for f in dask_completed(futs):
                    rows[futs[f].index] = f.result()
                    if bar is not None:
                        bar.update(1)
        else:
            n = workers if workers else min(len(cases), os.cpu_count() or 1)
            if n <= 1:
                for c in cases:
                    rows[c.index] = run_case(mission_path, c, str(out), control, False)
                    if bar is not None:
                        bar.update(1)
            else:
                with ProcessPoolExecutor(max_workers=n) as ex:
                    futs = {ex.submit(run_case, mission_path, c, str(out), control, False): c
                            for c in cases}
                    for f in as_completed(futs):
                        rows[futs[f].index] = f.result()
                        if bar is not None:
                            bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    ordered = [rows[c.index] for c in cases]
    with open(out / "cases.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in ordered:
            w.writerow(r)
    plots.plot_overlay([(r["case"], r["t"], r["total"]) for r in ordered], out / "overlay.png",
                       title=Path(mission_path).stem)
    (out / "sweep.json").write_text(json.dumps(
        [{k: r.get(k) for k in CSV_FIELDS} for r in ordered], indent=1) + "\n", encoding="utf-8")
    return ordered


def configure(p: argparse.ArgumentParser) -> None:
    add_mission_arguments(p)
    p.add_argument("--param", action="append", default=[], required=True,
                   metavar="KEY.PATH=V1,V2,...", help="a swept value list (repeatable: grid)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address (e.g. tcp://127.0.0.1:8786)")
    p.add_argument("--no-control", action="store_true", help="run every case uncontrolled")


def run(args: argparse.Namespace) -> int:
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", args.workers, "must be >= 1")
    rows = run_sweep(args.mission, args.param, args.out, base=args.overrides,
                     workers=args.workers, scheduler=args.scheduler,
                     control=not args.no_control, progress=True)
    for r in rows:
        print(f"{r['case']}: peak {r['peak']:.4g} final {r['final']:.4g} "
              f"final/peak {r['final_over_peak']:.3f}")
    print(f"{len(rows)} cases -> {args.out}/cases.csv, {args.out}/overlay.png")
    return 0
