"""WGS84 <-> ENU per-point cost: cropduster.geo and, when installed, pyproj (PROJ) and pymap3d.

The conversions run once per point on hot paths: every setpoint the links encode (ENU -> lat/lon,
per vehicle per tick), every GLOBAL_POSITION_INT they decode (lat/lon -> ENU), and every position
the emulator reports; the PX4 link also makes a new origin per position fix. Prints
microseconds per call (best of 5 repeats).

    python bench/geo.py
"""

from __future__ import annotations

import timeit

from cropduster.geo import GeoOrigin, degE7

N = 20000


def per_call_us(fn) -> float:
    return min(timeit.repeat(fn, number=N, repeat=5)) / N * 1e6


def main() -> None:
    o = GeoOrigin(41.98702, -93.63125, 300.0)
    lat, lon, alt = o.to_geodetic(30.0, 40.0, 10.0)

    def encode() -> tuple[int, int]:  # what ArduPilotLink does per setpoint
        la, lo, _ = o.to_geodetic(30.0, 40.0, 0.0)
        return degE7(la), degE7(lo)

    k = [0]

    def new_origin() -> None:  # the PX4 link re-anchors its local frame on every position fix
        k[0] += 1
        GeoOrigin(41.98702 + k[0] * 1e-9, -93.63125, 300.0).to_geodetic(30.0, 40.0, 0.0)

    rows = [
        ("cropduster.geo to_enu", per_call_us(lambda: o.to_enu(lat, lon, alt))),
        ("cropduster.geo to_geodetic", per_call_us(lambda: o.to_geodetic(30.0, 40.0, 10.0))),
        ("setpoint encode (to_geodetic + degE7)", per_call_us(encode)),
        ("first conversion at a new origin", per_call_us(new_origin)),
    ]
    try:
        from pyproj import Transformer
    except ImportError:
        Transformer = None
    if Transformer is not None:
        topo = Transformer.from_pipeline(
            "+proj=pipeline +step +proj=cart +ellps=WGS84 +step +proj=topocentric +ellps=WGS84 "
            f"+lat_0={o.lat_deg!r} +lon_0={o.lon_deg!r} +h_0={o.alt_m!r}"
        )
        rows += [
            ("pyproj topocentric forward", per_call_us(lambda: topo.transform(lon, lat, alt))),
            (
                "pyproj topocentric inverse",
                per_call_us(lambda: topo.transform(30.0, 40.0, 10.0, direction="INVERSE")),
            ),
        ]
    try:
        import pymap3d as pm
    except ImportError:
        pm = None
    if pm is not None:
        args0 = (o.lat_deg, o.lon_deg, o.alt_m)
        rows += [
            ("pymap3d geodetic2enu", per_call_us(lambda: pm.geodetic2enu(lat, lon, alt, *args0))),
            ("pymap3d enu2geodetic", per_call_us(lambda: pm.enu2geodetic(30.0, 40.0, 10.0, *args0))),
        ]
    for name, us in rows:
        print(f"{name:40s} {us:8.2f} us/call")


if __name__ == "__main__":
    main()
