"""A mission's pump-guard configuration: the CDG_* parameter values `prepare` writes and the
hash the guard announces for them (computed here exactly as pump_guard.lua computes it).

Frame: the guard origin is the field's origin (or the vehicle's home when the mission has
none), stored exactly as degrees x 1e7 split into two float32-exact halves (HI x 10000 + LO).
Each vertex is metres north/east of that origin as ArduPilot's Location:get_distance_NE gives
them (`apgeo`), from the vertex's WGS84 position (`GeoOrigin.to_geodetic`, exact), so the
vehicle's position and the vertices share one mapping on board. The field comes first; each
no-spray zone (and any hole in the field) is an exclusion zone.

Hash: every value is first rounded to centi-units (a multiple of 0.01, which float32 stores
within 2^-24 relative, so floor(v x 100 + 0.5) recovers the integer on board in 32-bit floats
too); then FNV-1a over 32-bit words, one word per value, in `SCALARS` order and then the used
vertices (north, east).
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass

from shapely.geometry import Polygon

from cropduster.geo import GeoOrigin
from cropduster.onboard.apgeo import distance_ne, to_e7

VERSION = 1  # pump_guard.lua's VERSION
# the reference ground speed (m/s) of a sortie dosed per metre, 0 = off: a CDG_ parameter the
# hash leaves out (`upload` sets it per sortie; `prepare` never writes it)
DOSE_SPEED_PARAM = "CDG_DOSE_SPD"
OVERRIDE_S = 0.3  # pump_guard.lua's OVERRIDE_MS: how long a forced-off outlasts the run that set it
SCALARS = (
    "TIMEOUT",
    "SERVO",
    "PWM_OFF",
    "MIN_ALT",
    "MAX_SPD",
    "LEAD",
    "OLAT_HI",
    "OLAT_LO",
    "OLON_HI",
    "OLON_LO",
    "NFLD",
    "NZ1",
    "NZ2",
    "NZ3",
    "NZ4",
)
MAX_ZONES = 4
SLOTS_PER_TABLE = 31
VERTEX_TABLES = ("CDG_V", "CDG_W")
MAX_VERTICES = SLOTS_PER_TABLE * len(VERTEX_TABLES)
MAX_CENTI = 2**21  # |value| x 100 below this stays exact through float32 on board
FNV_OFFSET, FNV_PRIME = 0x811C9DC5, 0x01000193
ANNOUNCE_RE = re.compile(r"CDG pump guard v(\d+) cfg ([0-9A-F]{8})")

# the conditions' bits in NAMED_VALUE_FLOAT CDG_OK
CONDITION_BITS = {
    "heartbeat": 1,
    "disarmed": 2,
    "mode": 4,
    "outside": 8,
    "exclusion": 16,
    "low": 32,
    "fast": 64,
    "no position": 128,
    "config": 256,
}


class GuardConfigError(ValueError):
    """A mission the guard cannot hold (too many vertices or zones, no origin)."""


@dataclass(frozen=True)
class GuardConfig:
    """The CDG_* parameters (name -> value, in writing order) and their configuration hash."""

    params: dict[str, float]
    hash: int

    @property
    def announcement(self) -> str:
        """The STATUSTEXT the guard sends when it runs this configuration."""
        return f"CDG pump guard v{VERSION} cfg {self.hash:08X}"


def centi(value: float) -> float:
    """``value`` rounded to a multiple of 0.01 (what the guard's parameters hold)."""
    k = math.floor(value * 100.0 + 0.5)
    if abs(k) >= MAX_CENTI:
        raise GuardConfigError(f"{value!r} is too large for the guard's parameters")
    return k / 100.0


def float32(value: float) -> float:
    """``value`` as a float32 parameter stores it."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def config_hash(values: list[float]) -> int:
    """FNV-1a over 32-bit words: floor(float32(v) x 100 + 0.5) of each value, in order."""
    h = FNV_OFFSET
    for v in values:
        k = math.floor(float32(v) * 100.0 + 0.5) & 0xFFFFFFFF
        h = ((h ^ k) * FNV_PRIME) & 0xFFFFFFFF
    return h


def hash_from_halves(hi: float, lo: float) -> int:
    """The hash from NAMED_VALUE_FLOAT CDG_HHI / CDG_HLO."""
    return (int(hi) & 0xFFFF) << 16 | (int(lo) & 0xFFFF)


def parse_announcement(text: str) -> tuple[int, int] | None:
    """(version, hash) of a guard's STATUSTEXT announcement, None for any other text."""
    m = ANNOUNCE_RE.search(text)
    return (int(m.group(1)), int(m.group(2), 16)) if m else None


def vertex_names(i: int) -> tuple[str, str]:
    """The (north, east) parameter names of vertex ``i`` (0-based) of the flat vertex list."""
    table, slot = divmod(i, SLOTS_PER_TABLE)
    prefix = VERTEX_TABLES[table]
    return f"{prefix}{slot + 1:02d}N", f"{prefix}{slot + 1:02d}E"


def _ring(poly_xy: list[tuple[float, float]], origin: GeoOrigin) -> list[tuple[float, float]]:
    """Local (east, north) metres -> (north, east) from the origin in ArduPilot's frame."""
    lat0, lon0 = to_e7(origin.lat_deg), to_e7(origin.lon_deg)
    out = []
    for x, y in poly_xy:
        lat, lon, _ = origin.to_geodetic(x, y, 0.0)
        north, east = distance_ne(lat0, lon0, to_e7(lat), to_e7(lon))
        out.append((centi(north), centi(east)))
    return out


def _coords(ring) -> list[tuple[float, float]]:
    """A ring's vertices without the closing repeat of the first."""
    pts = [(float(x), float(y)) for x, y in ring.coords]
    return pts[:-1] if len(pts) > 1 and pts[0] == pts[-1] else pts


def _split_e7(deg: float) -> tuple[int, int]:
    """Degrees -> (HI, LO), degrees x 1e7 = HI x 10000 + LO with 0 <= LO < 10000."""
    e7 = to_e7(deg)
    hi = e7 // 10000
    return hi, e7 - hi * 10000


def guard_config(
    field: Polygon,
    exclusions: tuple[Polygon, ...],
    origin: GeoOrigin,
    *,
    servo: int,
    pwm_off: int,
    min_alt_m: float,
    max_speed_m_s: float,
    timeout_s: float = 1.5,
    lead_s: float = 0.3,
) -> GuardConfig:
    """The parameters and hash for a field (local metres, x east / y north, about ``origin``),
    its exclusion zones, the pump output and off PWM, and the guard's limits."""
    zones = [Polygon(h) for h in field.interiors] + [Polygon(z.exterior) for z in exclusions]
    if len(zones) > MAX_ZONES:
        raise GuardConfigError(f"{len(zones)} exclusion zones: the guard holds {MAX_ZONES}")
    rings = [_ring(_coords(field.exterior), origin)] + [_ring(_coords(z.exterior), origin) for z in zones]
    total = sum(len(r) for r in rings)
    if total > MAX_VERTICES:
        raise GuardConfigError(
            f"{total} vertices (field and exclusion zones): the guard holds "
            f"{MAX_VERTICES}; simplify the polygons"
        )
    lat_hi, lat_lo = _split_e7(origin.lat_deg)
    lon_hi, lon_lo = _split_e7(origin.lon_deg)
    counts = [len(r) for r in rings] + [0] * (MAX_ZONES + 1 - len(rings))
    scalars = {
        "TIMEOUT": centi(timeout_s),
        "SERVO": float(servo),
        "PWM_OFF": float(pwm_off),
        "MIN_ALT": centi(min_alt_m),
        "MAX_SPD": centi(max_speed_m_s),
        "LEAD": centi(lead_s),
        "OLAT_HI": float(lat_hi),
        "OLAT_LO": float(lat_lo),
        "OLON_HI": float(lon_hi),
        "OLON_LO": float(lon_lo),
        "NFLD": float(counts[0]),
        **{f"NZ{z}": float(counts[z]) for z in range(1, MAX_ZONES + 1)},
    }
    params = {f"CDG_{name}": scalars[name] for name in SCALARS}
    values = [scalars[name] for name in SCALARS]
    flat = [v for ring in rings for v in ring]
    for i, (north, east) in enumerate(flat):
        n_name, e_name = vertex_names(i)
        params[n_name], params[e_name] = north, east
        values += [north, east]
    return GuardConfig(params, config_hash(values))


def mission_guard_config(
    mission,
    *,
    origin: GeoOrigin | None = None,
    pwm_off: int | None = None,
    timeout_s: float = 1.5,
    lead_s: float = 0.3,
) -> GuardConfig:
    """`guard_config` for a Mission (cropduster.config.load_mission): its field and no-spray
    zones, pump output vehicles.pump_servo, off PWM ``pwm_off`` (the output's SERVOn_MIN as
    read from the vehicle; plan.pwm_off without it), the lowest spraying altitude half of
    vehicles.altitude_m and the top speed vehicles.max_speed_m_s + 2 m/s (overshoot); the origin
    is field.origin, or ``origin`` (the vehicle's home) for a mission in local metres."""
    f, v = mission.field, mission.vehicles
    where = f.origin if f.origin is not None else origin
    if where is None:
        raise GuardConfigError("the mission has no field.origin: give the vehicle's home as origin")
    return guard_config(
        f.polygon,
        tuple(f.no_spray),
        where,
        servo=v.pump_servo,
        pwm_off=mission.plan.pwm_off if pwm_off is None else pwm_off,
        min_alt_m=0.5 * v.altitude_m,
        max_speed_m_s=v.max_speed_m_s + 2.0,
        timeout_s=timeout_s,
        lead_s=lead_s,
    )
