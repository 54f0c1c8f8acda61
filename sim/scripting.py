"""ArduPilot Lua scripting for the emulator: the very same ``.lua`` files real ArduCopter runs,
in Lua 5.3 through ``lupa``, against a vehicle seen through the small `ScriptVehicle` protocol.

As ArduPilot's AP_Scripting: scripts load at boot only (`ScriptHost.boot`, when SCR_ENABLE = 1,
every ``*.lua`` of the scripts folder in name order); each script's chunk and callbacks return
``fn, delay_ms`` to be called again (nothing: the script ends); a runtime error posts "Lua: ..."
(MAV_SEVERITY_CRITICAL) and stops that script; each run has SCR_VM_I_COUNT Lua instructions
(default 10000), past which it fails with "exceeded time limit". Unlike ArduPilot, numbers are
64-bit (ArduPilot builds Lua with 32-bit floats and integers), and a binding the emulator lacks
raises `MissingBindingError` out of `ScriptHost.update`/`boot` (strict, the default) besides
failing in the script, so the emulator never runs a script on a binding that does nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from lupa import lua53

from cropduster.onboard.apgeo import distance_ne, to_e7
from cropduster_sim.lua_bindings import AP_GLOBALS, HOST_SOURCE, PRELUDE, STD_NAMES

SEVERITY_CRITICAL = 2
DEFAULT_VM_I_COUNT = 10000  # ArduPilot's SCR_VM_I_COUNT default
MAX_PARAM_NAME = 16  # AP_MAX_NAME_SIZE


class ScriptVehicle(Protocol):
    """What a scripted vehicle offers its scripts (the emulator's vehicle implements it)."""

    def millis(self) -> int:
        """System time in ms since boot (simulated)."""

    def gcs_last_seen_ms(self) -> int:
        """System time (ms) of the last HEARTBEAT from the GCS system id (MAV_GCS_SYSID); 0 if never."""

    def is_armed(self) -> bool:
        """Armed?"""

    def mode_number(self) -> int:
        """The flight mode's custom_mode number (ArduCopter: GUIDED 4, AUTO 3, RTL 6, LAND 9)."""

    def location(self) -> tuple[float, float, float] | None:
        """(lat_deg, lon_deg, alt_m above home) of the position estimate; None without one."""

    def velocity_ned(self) -> tuple[float, float, float] | None:
        """Velocity north, east, down in m/s; None without an estimate."""

    def override_output(self, output: int, pwm_us: int, timeout_ms: int) -> None:
        """Hold servo output ``output`` (SERVOn, 1-based) at ``pwm_us`` for ``timeout_ms``
        (ArduPilot's set_output_pwm_chan_timeout; `ServoOverrides` keeps the rules)."""

    def send_text(self, severity: int, text: str) -> None:
        """STATUSTEXT from the vehicle."""

    def send_named_float(self, name: str, value: float) -> None:
        """NAMED_VALUE_FLOAT from the vehicle (name up to 10 characters)."""

    def param_get(self, name: str) -> float | None:
        """A parameter's value, None if there is no such parameter."""

    def param_set(self, name: str, value: float) -> bool:
        """Set an existing parameter; False if there is none."""

    def param_add(self, name: str, default: float) -> bool:
        """Create a script's parameter at ``default`` unless it exists (its stored value stays)."""

    def mission_count(self) -> int:
        """mission:num_commands(): the stored items, home (item 0) included."""

    def mission_nav_index(self) -> int:
        """mission:get_current_nav_index(): the NAV item AUTO runs, 0 when there is none."""

    def mission_item(self, index: int) -> tuple[float, ...] | None:
        """mission:get_item(): (seq, frame, command, current, param1..4, x, y, z), None out of range."""


class MissingBindingError(RuntimeError):
    """A script used an ArduPilot binding the emulator does not provide."""


@dataclass
class Script:
    """One loaded script: its callback, when it runs next, and its heaviest run so far."""

    name: str
    fn: Any
    next_ms: int
    max_instructions: int = 0
    runs: int = 0


class ServoOverrides:
    """set_output_pwm_chan_timeout's rules for a vehicle's outputs: while an override holds,
    the output shows its PWM and other writers (DO_SET_SERVO, the sprayer) are ignored; when it
    lapses those writers resume, and an output without a function keeps the override's PWM until
    something writes it."""

    def __init__(self) -> None:
        self.until_ms: dict[int, int] = {}
        self.pwm: dict[int, int] = {}

    def set(self, output: int, pwm_us: int, timeout_ms: int, now_ms: int) -> None:
        """Override ``output`` at ``pwm_us`` until ``now_ms + timeout_ms``."""
        self.until_ms[output] = now_ms + timeout_ms
        self.pwm[output] = pwm_us

    def active(self, output: int, now_ms: int) -> int | None:
        """The overriding PWM of ``output`` now, or None."""
        until = self.until_ms.get(output)
        return self.pwm[output] if until is not None and now_ms <= until else None


class ScriptHost:
    """Loads and runs a vehicle's Lua scripts (one Lua state per boot, one environment each)."""

    def __init__(self, vehicle: ScriptVehicle, *, strict: bool = True) -> None:
        self.vehicle = vehicle
        self.strict = strict
        self.scripts: list[Script] = []
        self.missing: list[str] = []
        self.tables: dict[int, tuple[str, int]] = {}
        self.lua = lua53.LuaRuntime(
            unpack_returned_tuples=True,
            register_eval=False,
            register_builtins=False,
            attribute_filter=_no_attributes,
        )
        g = self.lua.globals()
        self._sethook = g.debug.sethook
        host = self.lua.table_from(self._host_functions())
        host.std_names = self.lua.table_from(list(STD_NAMES))
        host.ap_globals = self.lua.table_from(sorted(AP_GLOBALS))
        host.source = HOST_SOURCE
        prelude = g.load(PRELUDE, HOST_SOURCE, "t")
        self._load, self._arm, self._used = prelude(host)
        g.python = None

    def _host_functions(self) -> dict[str, Callable[..., Any]]:
        """The Python side of the bindings (lua_bindings.PRELUDE calls them as ``H.name``)."""
        v = self.vehicle
        return {
            "missing": self.missing.append,
            "millis": lambda: int(v.millis()) & 0xFFFFFFFF,
            "last_seen": lambda: int(v.gcs_last_seen_ms()) & 0xFFFFFFFF,
            "armed": lambda: bool(v.is_armed()),
            "mode": lambda: int(v.mode_number()),
            "location": self._location,
            "velocity": lambda: _tuple(v.velocity_ned()),
            "down_home": self._down_home,
            "distance_ne": distance_ne,
            "override": v.override_output,
            "send_text": v.send_text,
            "send_named_float": lambda name, value: v.send_named_float(name[:10], float(value)),
            "param_get": v.param_get,
            "param_set": lambda name, value: bool(v.param_set(name, float(value))),
            "add_table": self._add_table,
            "add_param": self._add_param,
            "mission_count": lambda: int(v.mission_count()),
            "mission_nav_index": lambda: int(v.mission_nav_index()),
            "mission_item": lambda i: _tuple_of(v.mission_item(int(i))),
        }

    def _location(self) -> tuple[int, int, int] | None:
        """The position as a Location's integers: lat, lng (degrees x 1e7), alt (cm above home)."""
        fix = self.vehicle.location()
        if fix is None:
            return None
        lat, lon, alt = fix
        return to_e7(lat), to_e7(lon), int(round(alt * 100.0))

    def _down_home(self) -> float:
        """get_relative_position_D_home: metres below home (0 without a position)."""
        fix = self.vehicle.location()
        return -float(fix[2]) if fix is not None else 0.0

    def _add_table(self, key: int, prefix: str, n: int) -> bool:
        """param:add_table: a key keeps its prefix; a prefix belongs to one key."""
        known = self.tables.get(key)
        if known is not None and known[0] != prefix:
            return False  # ArduPilot keeps a CRC of each key's prefix
        if any(p == prefix and k != key for k, (p, _) in self.tables.items()):
            return False
        self.tables[key] = (prefix, n)
        return True

    def _add_param(self, key: int, idx: int, name: str, default: float) -> bool:
        """param:add_param: in a known table, within its size and the 16-character name limit."""
        table = self.tables.get(key)
        if table is None or idx > table[1] or len(table[0]) + len(name) > MAX_PARAM_NAME:
            return False
        return bool(self.vehicle.param_add(table[0] + name, float(default)))

    # -- loading and running

    def boot(self, scripts_dir: str | Path | None) -> list[str]:
        """Load every ``*.lua`` in ``scripts_dir`` (name order) when SCR_ENABLE is 1; the
        names of the scripts that loaded."""
        if scripts_dir is None or (self.vehicle.param_get("SCR_ENABLE") or 0.0) != 1.0:
            return []
        folder = Path(scripts_dir)
        if not folder.is_dir():
            return []
        for path in sorted(folder.glob("*.lua")):
            self.load(path.name, path.read_text(encoding="utf-8", errors="replace"))
        return [s.name for s in self.scripts]

    def load(self, name: str, source: str) -> None:
        """Compile and run one script's chunk; schedule what it returns."""
        chunk, err = self._load(name, source)
        if chunk is None:
            self._fail(name, str(err))
            return
        script = Script(name, chunk, 0)
        self._run(script, self.vehicle.millis())
        self._raise_missing()

    def update(self) -> None:
        """Run each script whose time has come (at most once per call)."""
        now = self.vehicle.millis()
        for script in list(self.scripts):
            if now >= script.next_ms:
                self._run(script, now)
        self._raise_missing()

    def _run(self, script: Script, now: int) -> None:
        """One run of a script under the instruction budget; reschedule, end or fail it."""
        limit = int(self.vehicle.param_get("SCR_VM_I_COUNT") or DEFAULT_VM_I_COUNT)
        hook, step = self._arm(limit)
        self._sethook(hook, "", step)
        try:
            out = script.fn()
            error = None
        except lua53.LuaError as exc:
            out, error = None, str(exc)
        finally:
            self._sethook()
        script.runs += 1
        script.max_instructions = max(script.max_instructions, int(self._used()))
        if script in self.scripts:
            self.scripts.remove(script)
        if error is not None:
            if "exceeded time limit" in error:
                error = f"{script.name} exceeded time limit"  # ArduPilot's words
            self._fail(script.name, error)
            return
        if out is None:
            return  # the script ended
        fn, delay = out if isinstance(out, tuple) else (out, None)
        if not (
            lua53.lua_type(fn) == "function"
            and isinstance(delay, int | float)
            and math.isfinite(delay)
            and delay >= 0
        ):
            self._fail(script.name, "callback must return a function and a delay in ms")
            return
        script.fn, script.next_ms = fn, now + int(delay)
        self.scripts.append(script)

    def _fail(self, name: str, message: str) -> None:
        """A script stops on an error: ArduPilot's "Lua: ..." text (``message`` names the file)."""
        message = message.split("\nstack traceback")[0].strip()
        if name not in message:
            message = f"{name}: {message}"
        self.vehicle.send_text(SEVERITY_CRITICAL, f"Lua: {message}"[:200])

    def _raise_missing(self) -> None:
        """Raise MissingBindingError for the bindings the last runs used and lacked (strict)."""
        if self.strict and self.missing:
            names = ", ".join(sorted(set(self.missing)))
            self.missing.clear()
            raise MissingBindingError(f"a script used bindings the emulator lacks: {names}")


def _tuple_of(values: tuple[float, ...] | None) -> tuple[float, ...] | None:
    """A mission item's fields for Lua as they are (integers stay integers), or None."""
    return None if values is None else tuple(values)


def _tuple(values: tuple[float, ...] | None) -> tuple[float, ...] | None:
    """Floats for Lua (or None, which Lua sees as nil)."""
    return None if values is None else tuple(float(x) for x in values)


def _no_attributes(obj: object, name: str, is_setting: bool) -> str:
    """lupa's attribute filter: a script reaches no Python attribute of what it is given."""
    raise AttributeError("scripts may not reach Python attributes")
