"""The emulated autopilot's parameter table: ArduCopter names, defaults and MAVLink types."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from cropduster.link.codec import mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT8 = mavlink.MAV_PARAM_TYPE_INT8
INT16 = mavlink.MAV_PARAM_TYPE_INT16
INT32 = mavlink.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamSpec:
    """Default value, MAVLink type and the allowed closed range of one parameter."""

    default: float
    type: int = REAL32
    lo: float = -math.inf
    hi: float = math.inf


SITL_PARAMS = Path(__file__).parent / "data" / "arducopter-4.7-sitl.params"
SPRAY_DRONE_PARM = Path(__file__).parent / "params" / "spray-drone.parm"  # the missions' config


@lru_cache(maxsize=1)
def sitl_specs() -> dict[str, ParamSpec]:
    """ArduCopter 4.7 SITL's full parameter list (1354 names, copter.parm defaults), in its index
    order: what a client's PARAM_REQUEST_LIST handling meets on the real autopilot."""
    out: dict[str, ParamSpec] = {}
    for line in SITL_PARAMS.read_text().splitlines():
        if line and not line.startswith("#"):
            name, ptype, value = line.split()
            out[name] = ParamSpec(float(value), int(ptype))
    return out


def ardupilot_specs(system_id: int) -> dict[str, ParamSpec]:
    """ArduCopter parameters (units as in ArduPilot: cm, cm/s, s, mAh, %): SITL's list and
    defaults, with the ranges of the ones the emulator models, plus the sprayer group (listed
    even while SPRAY_ENABLE = 0, which hides it on ArduPilot) and the emulator-only SIM_*."""
    specs = dict(sitl_specs())
    modelled: dict[str, ParamSpec] = {
        # 4.7 renamed SYSID_THISMAV / SYSID_MYGCS; the old names are unknown to it
        "MAV_SYSID": ParamSpec(system_id, INT16, 1, 255),
        "MAV_GCS_SYSID": ParamSpec(255, INT16, 1, 255),
        "ARMING_CHECK": ParamSpec(1, INT32, 0, 1 << 20),
        "FS_GCS_ENABLE": ParamSpec(0, INT8, 0, 7),
        "FS_GCS_TIMEOUT": ParamSpec(5, REAL32, 2, 120),
        "FS_OPTIONS": ParamSpec(16, INT32),
        "GUID_TIMEOUT": ParamSpec(3, REAL32, 0.1, 5),
        "WPNAV_SPEED": ParamSpec(1000, REAL32, 20, 2000),
        "WPNAV_SPEED_UP": ParamSpec(250, REAL32, 10, 1000),
        "WPNAV_SPEED_DN": ParamSpec(150, REAL32, 10, 500),
        "WPNAV_ACCEL": ParamSpec(250, REAL32, 50, 500),
        "WPNAV_RADIUS": ParamSpec(200, REAL32, 5, 1000),
        "WPNAV_JERK": ParamSpec(1, REAL32, 1, 20),  # m/s^3: AUTO's S-curve legs (sim/wp_legs.py)
        "LAND_SPEED": ParamSpec(50, INT16, 30, 200),
        "LAND_ALT_LOW": ParamSpec(1000, INT16, 100, 10000),
        "RTL_ALT": ParamSpec(1500, INT32, 200, 300000),
        "RTL_SPEED": ParamSpec(0, INT16, 0, 2000),
        "RTL_LOIT_TIME": ParamSpec(5000, INT32, 0, 60000),
        "DISARM_DELAY": ParamSpec(10, INT8, 0, 127),
        "BATT_CAPACITY": ParamSpec(3300, INT32, 0, 1e6),
        "BATT_LOW_MAH": ParamSpec(0, REAL32, 0, 1e6),
        "BATT_FS_LOW_ACT": ParamSpec(0, INT8, 0, 7),
        "FENCE_ENABLE": ParamSpec(0, INT8, 0, 1),
        "FENCE_ACTION": ParamSpec(1, INT8, 0, 6),
        "FENCE_ALT_MAX": ParamSpec(100, REAL32, 10, 1000),
        "FENCE_TYPE": ParamSpec(7, INT8, 0, 15),
        "FENCE_RADIUS": ParamSpec(150, REAL32, 30, 10000),
        "FENCE_MARGIN": ParamSpec(2, REAL32, 1, 10),
        "SPRAY_ENABLE": ParamSpec(0, INT8, 0, 1),
        "SPRAY_PUMP_RATE": ParamSpec(10, REAL32, 0, 100),
        "SPRAY_PUMP_MIN": ParamSpec(0, INT8, 0, 100),
        "SPRAY_SPEED_MIN": ParamSpec(100, INT16, 0, 1000),
        "SPRAY_SPINNER": ParamSpec(1300, INT16, 1000, 2000),
        # emulator-only: tank size (litres), full-pump flow (litres/s), wind (m/s north, east)
        "SIM_TANK_L": ParamSpec(10.0, REAL32, 0, 1000),
        "SIM_PUMP_LPS": ParamSpec(0.1, REAL32, 0, 100),
        "SIM_WIND_N": ParamSpec(0.0, REAL32, -50, 50),
        "SIM_WIND_E": ParamSpec(0.0, REAL32, -50, 50),
        "SIM_WIND_SPD": ParamSpec(0.0, REAL32, 0, 50),  # SITL's: speed, and where it blows from
        "SIM_WIND_DIR": ParamSpec(180.0, REAL32, 0, 360),
        "SIM_AIRSPEED_MAX": ParamSpec(12.0, REAL32, 1, 50),  # what full tilt gives, m/s
    }
    functions = {1: 33, 2: 34, 3: 35, 4: 36}  # motors 1-4; SITL's 9-16 have no function
    for ch in range(1, 17):
        base = specs.get(f"SERVO{ch}_MIN", ParamSpec(1000, INT16)).default
        top = specs.get(f"SERVO{ch}_MAX", ParamSpec(2000, INT16)).default
        modelled[f"SERVO{ch}_FUNCTION"] = ParamSpec(functions.get(ch, 0), INT16, -1, 200)
        modelled[f"SERVO{ch}_MIN"] = ParamSpec(base, INT16, 500, 2200)
        modelled[f"SERVO{ch}_MAX"] = ParamSpec(top, INT16, 800, 2200)
    specs.update(modelled)  # SITL's names keep their place; new ones follow
    return specs


def read_parm(path: Path | str) -> list[tuple[str, float]]:
    """An ArduPilot ``.parm`` file (as SITL's ``--defaults``, MAVProxy's ``param save``): one
    ``NAME VALUE`` per line (space, tab or comma between), ``#`` comments. ValueError naming
    the file, line and text on anything else."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"--params = {str(path)!r}: cannot read ({exc})") from None
    out: list[tuple[str, float]] = []
    for i, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        try:
            value = float(parts[1]) if len(parts) == 2 else math.nan
        except ValueError:
            value = math.nan
        if len(parts) != 2 or not math.isfinite(value) or not 0 < len(parts[0]) <= 16:
            raise ValueError(
                f"--params = {str(path)!r}: line {i} {raw.strip()!r}: expected "
                "NAME VALUE (a name of at most 16 characters, a finite number)"
            )
        out.append((parts[0], value))
    return out


def px4_specs(system_id: int) -> dict[str, ParamSpec]:
    """The few PX4 parameters MAVSDK and the planner touch."""
    return {
        "MAV_SYS_ID": ParamSpec(system_id, INT32, 1, 255),
        "MIS_TAKEOFF_ALT": ParamSpec(2.5, REAL32, 0, 100),
        "MPC_XY_VEL_MAX": ParamSpec(12.0, REAL32, 0, 20),
        "MPC_XY_CRUISE": ParamSpec(5.0, REAL32, 0, 20),
        "MPC_Z_VEL_MAX_UP": ParamSpec(3.0, REAL32, 0.5, 8),
        "MPC_Z_VEL_MAX_DN": ParamSpec(1.5, REAL32, 0.5, 4),
        "MPC_ACC_HOR": ParamSpec(3.0, REAL32, 2, 15),
        "MPC_ACC_HOR_MAX": ParamSpec(5.0, REAL32, 2, 15),  # OFFBOARD's position loop
        "MPC_LAND_SPEED": ParamSpec(0.7, REAL32, 0.6, 3),
        "COM_OF_LOSS_T": ParamSpec(1.0, REAL32, 0, 60),
        "COM_OBL_RC_ACT": ParamSpec(0, INT32, 0, 7),
        "COM_DISARM_PRFLT": ParamSpec(10.0, REAL32, -1, 20),
        "COM_DISARM_LAND": ParamSpec(2.0, REAL32, -1, 20),  # landing detected -> disarmed
        "MPC_LAND_ALT2": ParamSpec(5.0, REAL32, 0, 122),  # below it LAND descends at MPC_LAND_SPEED
        "COM_DL_LOSS_T": ParamSpec(10, INT32, 5, 300),
        "NAV_DLL_ACT": ParamSpec(0, INT32, 0, 6),
        "RTL_RETURN_ALT": ParamSpec(30.0, REAL32, 0, 150),
        "EKF2_DRAG_CTRL": ParamSpec(0, INT32, 0, 1),  # drag fusion: the wind estimate (sim/wind.py)
        "SIM_TANK_L": ParamSpec(10.0, REAL32, 0, 1000),
        "SIM_PUMP_LPS": ParamSpec(0.1, REAL32, 0, 100),
    }


def _positive_or(default: float):
    return lambda v: v if v > 0 else default


def _within(lo: float, hi: float):
    return lambda v: lo if v < lo else hi if v > hi else v


def _abs_at_least(lo: float):
    return lambda v: max(abs(v), lo)


# How a stored value is constrained where the vehicle uses it, as ArduPilot's libraries do
# (PARAM_SET stores what was sent): AC_WPNav raises WPNAV_SPEED to WPNAV_WP_SPEED_MIN (20 cm/s)
# and replaces a non-positive WPNAV_ACCEL by its default (get_wp_acceleration), takes
# fabsf(WPNAV_SPEED_DN); Copter uses abs(LAND_SPEED) and RTL_ALT >= RTL_ALT_MIN (30 cm). The
# emulator-only SIM_* values are kept to what the point mass and the tank can represent.
AT_USE = {
    "WPNAV_SPEED": _within(20.0, 1e5),
    "WPNAV_ACCEL": _positive_or(250.0),
    "WPNAV_SPEED_UP": _abs_at_least(10.0),
    "WPNAV_SPEED_DN": _abs_at_least(10.0),
    "WPNAV_RADIUS": _within(5.0, 1e5),
    "LAND_SPEED": _abs_at_least(10.0),
    "RTL_ALT": _within(30.0, 300000.0),
    "RTL_SPEED": _within(0.0, 1e5),
    "GUID_TIMEOUT": _within(0.1, 5.0),
    "FENCE_MARGIN": _within(0.0, 1e4),
    "SIM_AIRSPEED_MAX": _within(1.0, 100.0),
    "SIM_TANK_L": _within(0.0, 1e4),
    "SIM_PUMP_LPS": _within(0.0, 100.0),
    "SIM_WIND_N": _within(-50.0, 50.0),
    "SIM_WIND_E": _within(-50.0, 50.0),
}


def at_use(values: dict[str, float], name: str) -> float:
    """The value of ``name`` as the vehicle uses it: the stored value, constrained (AT_USE)."""
    v = values[name]
    rule = AT_USE.get(name)
    return v if rule is None else rule(v)


_TYPE_RANGE = {INT8: (-128, 127), INT16: (-32768, 32767), INT32: (-(2**31), 2**31 - 1)}


class ParamTable:
    """Ordered parameters with typed values; set() clamps to the range and rounds integers."""

    def __init__(self, specs: dict[str, ParamSpec]) -> None:
        self.specs = dict(specs)
        self.names = list(specs)
        self.values = {k: float(s.default) for k, s in specs.items()}
        # the AT_USE-constrained values, kept current by set(): the physics step reads these
        self.used = {k: AT_USE[k](v) for k, v in self.values.items() if k in AT_USE}

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __contains__(self, name: str) -> bool:
        return name in self.values

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def add(self, name: str, default: float) -> bool:
        """A script's parameter (param:add_param): created at ``default`` (a float) unless it
        exists, when its stored value stays (as ArduPilot's, kept across reboots)."""
        if name not in self.specs:
            self.specs[name] = ParamSpec(float(default))
            self.names.append(name)
            self.values[name] = float(default)
        return True

    def set(self, name: str, value: float, clamp: bool = True) -> float | None:
        """Store a new value; returns the stored value, or None if the name or value is rejected.
        ``clamp=False`` (ArduPilot's PARAM_SET, which stores what was sent) limits the value only
        to what its integer type can hold."""
        spec = self.specs.get(name)
        if spec is None or not math.isfinite(value):
            return None
        if clamp:
            v = min(max(float(value), spec.lo), spec.hi)
        else:
            lo, hi = _TYPE_RANGE.get(spec.type, (-math.inf, math.inf))
            v = min(max(float(value), lo), hi)
        if spec.type != REAL32:
            v = float(round(v))
        self.values[name] = v
        if name in AT_USE:
            self.used[name] = AT_USE[name](v)
        return v

    def param_value(self, name: str) -> mavlink.MAVLink_param_value_message:
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"),
            self.values[name],
            self.specs[name].type,
            len(self.names),
            self.names.index(name),
        )
