"""What a drone's telemetry costs the frame parser: the fast decode against pymavlink's, in one run.

The stream is one drone's mission-second as the planner hears it from ArduCopter (or the
emulator): 20 SERVO_OUTPUT_RAW (the record's pump readback), 5 GLOBAL_POSITION_INT, 5
EKF_STATUS_REPORT, 4 NAMED_VALUE_INT/FLOAT (the guard's), a HEARTBEAT, SYS_STATUS and WIND, as
MAVLink 2 frames; then the emulator's input, SET_POSITION_TARGET_GLOBAL_INT at 4 Hz with a
HEARTBEAT. Each is parsed by cropduster.link.codec.FrameParser with its fast path
(cropduster.link.fastdecode) and with every frame handed to pymavlink's ``MAVLink.decode``
(the baseline), interleaved over rounds; prints the median microseconds per frame of each, their
ratio, and what 16 drones at 20x cost the planner's core in parsing alone.

    python bench/decode.py [--rounds 15] [--seconds 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cropduster.link.codec import FrameParser, new_mavlink
from cropduster.link.codec import mavlink as M


class _Baseline(FrameParser):
    """The same parser with every CRC-checked frame decoded by pymavlink."""

    _fast = False


def telemetry(seconds: int) -> tuple[bytes, int]:
    """`seconds` of one drone's telemetry as MAVLink 2 bytes, and the frame count."""
    mav = new_mavlink(1, 1)
    frames: list[bytes] = []
    for s in range(seconds):
        for k in range(20):
            t_us = (s * 1000 + k * 50) * 1000
            pwm = 1100 + (s * 37 + k) % 800
            frames.append(
                M.MAVLink_servo_output_raw_message(t_us, 0, *([1500] * 8), pwm, *([0] * 7)).pack(mav)
            )
            if k % 4 == 0:
                ms = t_us // 1000
                frames.append(
                    M.MAVLink_global_position_int_message(
                        ms, 473977420 + s, 85455940 + k, 500000, 10000, 120, -30, 0, 9000
                    ).pack(mav)
                )
                frames.append(
                    M.MAVLink_ekf_status_report_message(0x3FF, 0.1, 0.1, 0.1, 0.1, 0.0, 0).pack(mav)
                )
            if k % 5 == 0:
                frames.append(M.MAVLink_named_value_int_message(s * 1000, b"CDG_OK", 3).pack(mav))
        frames.append(M.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3).pack(mav))
        frames.append(M.MAVLink_sys_status_message(0, 0, 0, 500, 16000, 1000, 80, 0, 0, 0, 0, 0, 0).pack(mav))
        frames.append(M.MAVLink_wind_message(90.0, 2.0, 0.0).pack(mav))
    return b"".join(frames), len(frames)


def setpoints(seconds: int) -> tuple[bytes, int]:
    """`seconds` of the planner's output to one drone (the emulator's input)."""
    mav = new_mavlink(255, 190)
    frames: list[bytes] = []
    for s in range(seconds):
        for k in range(4):
            frames.append(
                M.MAVLink_set_position_target_global_int_message(
                    s * 1000 + k * 250,
                    1,
                    1,
                    6,
                    3520,
                    473977420 + k,
                    85455940 + s,
                    10.0,
                    1.0,
                    0.5,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                ).pack(mav)
            )
        frames.append(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav))
    return b"".join(frames), len(frames)


def per_frame_us(cls: type[FrameParser], data: bytes, n: int) -> float:
    parser = cls(new_mavlink(255, 0))
    t0 = time.perf_counter()
    got = parser.feed(data)
    dt = time.perf_counter() - t0
    assert len(got) == n, (len(got), n)
    return dt / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--seconds", type=int, default=200, help="mission seconds of traffic per round")
    a = ap.parse_args()
    print(f"{'stream':28s} {'frames':>7s} {'fast us':>8s} {'pymavlink us':>13s} {'ratio':>6s}")
    for name, (data, n) in (
        ("a drone's telemetry", telemetry(a.seconds)),
        ("the planner's setpoints", setpoints(a.seconds)),
    ):
        fast, base = [], []
        for r in range(a.rounds):
            pair = ((FrameParser, fast), (_Baseline, base))
            for cls, out in pair if r % 2 == 0 else pair[::-1]:
                out.append(per_frame_us(cls, data, n))
        f, b = float(np.median(fast)), float(np.median(base))
        print(f"{name:28s} {n:7d} {f:8.2f} {b:13.2f} {b / f:6.2f}")
        if name.startswith("a drone"):
            rate = 16 * 20 * n / a.seconds  # frames per wall second
            print(f"  16 drones at 20x: {rate:.0f} frames/s, parsing {rate * f / 1e6:.3f} of a core", end="")
            print(f" (pymavlink: {rate * b / 1e6:.3f})")


if __name__ == "__main__":
    main()
