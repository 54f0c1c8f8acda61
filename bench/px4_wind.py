"""What PX4 SITL streams of its wind estimate: WIND_COV counts on the GCS link (UDP 14550) and the
API link (14540), 20 s on the ground, then (optionally) EKF2 drag fusion set and WIND_COV asked
for at 1 Hz, then armed, NAV_TAKEOFF and `--flight-s` in the air. Prints a table of message
counts per phase and the first and last WIND_COV (docs/autopilot-notes.md "PX4 wind estimate").

Run PX4 SITL first (PX4_SITL: its folder, with run-sihsim.sh), inside the same private network
namespace:

    unshare -n bash -c 'ip link set lo up; "$PX4_SITL"/run-sihsim.sh "$(mktemp -d)" > px4.log 2>&1 &
        python bench/px4_wind.py --drag'
"""

from __future__ import annotations

import argparse
import collections
import time

from pymavlink import mavutil


def main() -> None:
    """Listen, command, count and print."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drag", action="store_true", help="EKF2_DRAG_CTRL 1, EKF2_BCOEF_X/Y 25 before arming")
    ap.add_argument("--request", action="store_true", help="SET_MESSAGE_INTERVAL WIND_COV 1 Hz on both links")
    ap.add_argument("--flight-s", type=float, default=60.0)
    a = ap.parse_args()
    links = {
        "gcs": mavutil.mavlink_connection("udpin:127.0.0.1:14550", source_system=255),
        "api": mavutil.mavlink_connection("udpin:127.0.0.1:14540", source_system=254),
    }
    counts: collections.Counter[tuple[str, str]] = collections.Counter()
    winds: list[tuple[str, str, float, float, float]] = []
    acks: dict[int, int] = {}  # command -> its latest result
    top = [0.0]  # the highest relative altitude seen (m)

    def pump(secs: float, phase: str) -> None:
        """Read both links for `secs`, beating as a GCS every 0.5 s."""
        end, beat = time.time() + secs, 0.0
        while time.time() < end:
            if time.time() - beat > 0.5:
                for c in links.values():
                    c.mav.heartbeat_send(6, 8, 0, 0, 0)
                beat = time.time()
            for name, c in links.items():
                while (m := c.recv_match(blocking=False)) is not None:
                    if m.get_type() == "COMMAND_ACK" and name == "gcs":
                        acks[m.command] = m.result
                    if m.get_type() == "GLOBAL_POSITION_INT":
                        top[0] = max(top[0], m.relative_alt / 1000.0)
                    if m.get_type() == "WIND_COV":
                        counts[(phase, name)] += 1
                        winds.append((phase, name, m.wind_x, m.wind_y, m.var_horiz))
            time.sleep(0.005)

    for c in links.values():
        c.wait_heartbeat(timeout=60)
    gcs = links["gcs"]
    pump(20.0, "ground")
    if a.request:
        for c in links.values():
            c.mav.command_long_send(c.target_system, 1, 511, 0, 231, 1e6, 0, 0, 0, 0, 0)
    if a.drag:
        for name, value, ptype in (
            ("EKF2_DRAG_CTRL", 1, 6),
            ("EKF2_BCOEF_X", 25, 9),
            ("EKF2_BCOEF_Y", 25, 9),
        ):
            gcs.mav.param_set_send(gcs.target_system, 1, name.encode(), value, ptype)
    pump(3.0, "ground, set")
    for _ in range(60):  # arm, again each second until accepted (the heading estimate settles)
        gcs.mav.command_long_send(gcs.target_system, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        pump(1.0, "armed")
        if acks.get(400) == 0:
            break
    nan = float("nan")
    gcs.mav.command_long_send(gcs.target_system, 1, 22, 0, 0, 0, 0, nan, nan, nan, 10)  # take off
    pump(a.flight_s, "flying")
    print(f"drag fusion {a.drag}, asked at 1 Hz {a.request}; arm result {acks.get(400)}, take-off result")
    print(f"{acks.get(22)}, highest {top[0]:.1f} m above home")
    print(f"{'phase':12s} {'GCS link':>9s} {'API link':>9s}")
    for phase in ("ground", "ground, set", "armed", "flying"):
        print(f"{phase:12s} {counts[(phase, 'gcs')]:9d} {counts[(phase, 'api')]:9d}")
    if winds:
        print("first WIND_COV", winds[0], "last", winds[-1])


if __name__ == "__main__":
    main()
