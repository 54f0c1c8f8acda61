"""The `cropduster` command line: one subcommand per entry of COMMANDS.

Each command is a (help, configure, run) triple, imported lazily by module path so that a
command's heavy dependencies (pymavlink, dask) load only when it runs. Later commands (fly,
demo, replay, plan, upload) slot in by adding one entry. Bad input (ConfigError/ValueError,
a missing file) ends in a one-line `cropduster: error: ...` on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cropduster.errors import ConfigError

__all__ = ["Command", "COMMANDS", "build_parser", "main", "run_simulation"]

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


@dataclass(frozen=True)
class Command:
    """A subcommand: `configure(parser)` adds its arguments, `run(args) -> exit code`.

    Both are 'module:function' strings, imported only when the command is used."""

    help: str
    configure: str
    run: str

    def load(self, which: str) -> Callable:
        mod, _, fn = getattr(self, which).partition(":")
        return getattr(importlib.import_module(mod), fn)


COMMANDS: dict[str, Command] = {
    "simulate": Command(
        "run a mission in the in-process closed loop (truth field, sensors, drones)",
        "cropduster.cli:configure_simulate",
        "cropduster.cli:run_simulate",
    ),
    "sweep": Command(
        "run a grid of mission variants in parallel (local processes or a Dask cluster)",
        "cropduster.sweep:configure",
        "cropduster.sweep:run",
    ),
}


def add_mission_arguments(p: argparse.ArgumentParser) -> None:
    """MISSION, --out and --set: shared by every command that runs a mission."""
    p.add_argument("mission", metavar="MISSION", help="mission file (TOML)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY.PATH=VALUE", help="override a mission value (repeatable)")


def configure_simulate(p: argparse.ArgumentParser) -> None:
    add_mission_arguments(p)
    p.add_argument("--no-control", action="store_true",
                   help="drones stay parked and never spray (the uncontrolled baseline)")
    p.add_argument("--no-baseline", action="store_true",
                   help="skip the extra uncontrolled run drawn in total.png")
    p.add_argument("--seed", type=int, default=None, help="sensor-noise seed (default run.seed)")


def _progress(total: float, label: str) -> tuple[Callable[[float], None] | None, Callable]:
    """A tqdm bar on a terminal only (stderr is a TTY); otherwise nothing."""
    if not sys.stderr.isatty():
        return None, lambda: None
    from tqdm import tqdm

    bar = tqdm(total=round(total, 6), desc=label, unit="s", leave=False,
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}]")
    last = [0.0]

    def update(t: float) -> None:
        if t - last[0] >= total / 200 or t >= total:
            bar.update(t - last[0])
            last[0] = t

    return update, bar.close


def run_simulation(mission, out: Path, *, control: bool = True, baseline: bool = True,
                   seed: int | None = None, progress: bool = True, label: str = "") -> dict:
    """Run one mission, write summary.json and the figures the mission asks for; return summary."""
    from cropduster import plots
    from cropduster.simulate import SimOptions, simulate

    out.mkdir(parents=True, exist_ok=True)
    outputs = set(mission.run.outputs) | {"summary.json"}
    t_end = float(mission.run.t_end)
    upd, close = _progress(t_end, label or mission.name) if progress else (None, lambda: None)
    try:
        res = simulate(mission, SimOptions(control=control, seed=seed), progress=upd)
    finally:
        close()
    summary = res.summary()
    base = None
    if control and baseline and "total.png" in outputs:
        upd, close = (_progress(t_end, "uncontrolled") if progress else (None, lambda: None))
        try:
            base = simulate(mission, SimOptions(control=False, seed=seed, frames=0,
                                                snapshot_times=()), progress=upd)
        finally:
            close()
        summary["uncontrolled"] = {
            "t": base.t.tolist(), "total": base.total.tolist(), "peak": base.peak,
            "final": base.final, "amount_final": float(base.amount[-1]),
        }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    curves = [(res.law if control else "no control", res.t, res.total)]
    if base is not None:
        curves.append(("no control", base.t, base.total))
    if "total.png" in outputs:
        plots.plot_total(curves, out / "total.png", title=mission.name,
                         start_t=float(mission.control.start_t) if control else None)
    if "snapshots.png" in outputs and res.snapshots:
        plots.plot_snapshots(res.snapshots, res.extent_m, out / "snapshots.png",
                             sensors=res.sensor_positions_m)
    if "field.gif" in outputs and res.frames:
        plots.animate_field(res.frames, res.extent_m, out / "field.gif")
    return summary


def run_simulate(args: argparse.Namespace) -> int:
    from cropduster.config import load_mission

    mission = load_mission(args.mission, overrides=args.overrides)
    s = run_simulation(mission, args.out, control=not args.no_control,
                       baseline=not args.no_baseline, seed=args.seed)
    print(f"{mission.name}: peak {s['peak']:.4g} at t={s['peak_t']:.2f} s, final {s['final']:.4g}"
          f" (final/peak {s['final_over_peak']:.3f}), sprayed {s['sprayed_total']:.3g}"
          f" -> {args.out}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cropduster",
        description="Crop-dusting drone teams against fractionally diffusing pests.")
    from cropduster import __version__

    parser.add_argument("--version", action="version", version=f"cropduster {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        cmd.load("configure")(p)
        p.set_defaults(_command=name)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (console script `cropduster`); returns the process exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(list(argv) if argv is not None else None)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    try:
        return int(COMMANDS[args._command].load("run")(args))
    except (ConfigError, ValueError) as exc:
        print(f"cropduster: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except FileNotFoundError as exc:
        print(f"cropduster: error: {exc.filename}: no such file", file=sys.stderr)
        return EXIT_USAGE
    except ConnectionError as exc:
        print(f"cropduster: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_FAIL
    except KeyboardInterrupt:
        print("cropduster: interrupted", file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
