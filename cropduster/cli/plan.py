"""`cropduster plan`, `cropduster upload` and `cropduster start-mission` (registered in
cropduster.cli.main). Bad input raises a CropdusterError (one line, exit 2)."""

from __future__ import annotations

import argparse
from pathlib import Path

from cropduster.cli.args import add_mission_arguments

EXIT_OK = 0


def configure_plan(p: argparse.ArgumentParser) -> None:
    """The options of `cropduster plan`."""
    add_mission_arguments(p)
    p.add_argument(
        "--format",
        default="plan,wpl,geojson,kml",
        metavar="LIST",
        help="comma-separated: plan, wpl, geojson, kml (default all)",
    )
    p.add_argument(
        "--pattern",
        default="cvt",
        choices=("cvt", "lawnmower"),
        help="cvt: the infestation-driven plan; lawnmower: the uniform baseline",
    )
    p.add_argument(
        "--total",
        type=float,
        default=None,
        metavar="AMOUNT",
        help="lawnmower: team pesticide in model units (default: the team's payload)",
    )
    p.add_argument(
        "--from-readings",
        type=Path,
        default=None,
        metavar="READINGS.csv",
        help="forecast from a survey of readings (the estimator) instead of the mission's sources",
    )


def run_plan(args: argparse.Namespace) -> int:
    """Plan the missions and write their files and plan-summary.json; exit 0."""
    from cropduster.config import load_mission
    from cropduster.missionfiles.output import parse_formats, write_plan_files
    from cropduster.missionfiles.planning import plan_mission

    formats = parse_formats(args.format)
    mission = load_mission(args.mission, overrides=args.overrides)
    forecast = None
    if args.from_readings is not None:
        from cropduster.missionfiles.forecast import read_readings, surveyed_mission

        mission, forecast = surveyed_mission(mission, read_readings(args.from_readings))
        forecast["file"] = str(args.from_readings)
    plan = plan_mission(mission, args.pattern, total=args.total)
    s = write_plan_files(plan, args.out, formats, forecast=forecast)
    pr = s["predicted"]
    print(
        f"{mission.name} ({args.pattern}): {len(s['drones'])} drones, "
        f"{sum(d['sorties'] for d in s['drones'])} sorties, pesticide {s['pesticide_total']:.4g}, "
        f"predicted reduction {pr['reduction']:.1%} (final {pr['amount_final']:.4g} vs "
        f"{pr['uncontrolled_amount_final']:.4g} uncontrolled) -> {args.out}"
    )
    landings = [(d["drone"], d["refill_queue_s"]) for d in s["drones"] if d["refill_queue_s"]]
    if landings:  # sorties ending at the refill station, with the queue the prediction holds
        per = ", ".join(f"drone {k}: {len(q)}, queued {sum(q):.1f} s" for k, q in landings)
        print(f"{mission.name}: sorties ending at the refill station: {per}")
    return EXIT_OK


def _vehicle_arguments(p: argparse.ArgumentParser) -> None:
    """--vehicle and --timeout, shared by upload and start-mission."""
    p.add_argument(
        "--vehicle",
        required=True,
        metavar="CONN",
        help="MAVLink connection: tcp:HOST:PORT, udpin:HOST:PORT, a serial device",
    )
    p.add_argument(
        "--timeout", type=float, default=5.0, metavar="S", help="seconds to wait for each answer (default 5)"
    )


def configure_upload(p: argparse.ArgumentParser) -> None:
    """The options of `cropduster upload`."""
    p.add_argument("file", metavar="FILE", type=Path, help=".plan or .waypoints mission file")
    _vehicle_arguments(p)


def run_upload(args: argparse.Namespace) -> int:
    """Upload a mission file and verify it by downloading it back; exit 0."""
    from cropduster.missionfiles.reader import read_mission_file
    from cropduster.missionfiles.upload import MissionLink, upload_mission

    m = read_mission_file(args.file)
    m.check_inside_fence()  # before touching the vehicle
    link = MissionLink(args.vehicle, timeout_s=args.timeout)
    try:
        rep = upload_mission(link, m)
    finally:
        link.close()
    c = rep.counts
    print(
        f"{args.file}: uploaded and verified {c['mission']} mission items, {c['fence']} fence "
        f"vertices, {c['rally']} rally points on system {link.system}"
    )
    return EXIT_OK


def configure_start(p: argparse.ArgumentParser) -> None:
    """The options of `cropduster start-mission`."""
    _vehicle_arguments(p)
    p.add_argument(
        "--ready-timeout",
        type=float,
        default=90.0,
        metavar="S",
        help="seconds to wait for the position estimate and arming (default 90)",
    )
    p.add_argument(
        "--no-fence",
        action="store_true",
        help="start even though the vehicle holds no fence (a .waypoints upload); "
        "without it start-mission refuses, as nothing would catch a breach",
    )


def run_start(args: argparse.Namespace) -> int:
    """Enable the uploaded fence, arm the vehicle and start its mission in AUTO; exit 0."""
    from cropduster.missionfiles.upload import MissionLink, start_mission

    link = MissionLink(args.vehicle, timeout_s=args.timeout)
    try:
        start_mission(link, ready_timeout_s=args.ready_timeout, require_fence=not args.no_fence)
    finally:
        link.close()
    print(f"{args.vehicle}: armed, AUTO, mission started on system {link.system}")
    return EXIT_OK
