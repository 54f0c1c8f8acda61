"""The pump guard (cropduster/onboard/pump_guard.lua) run by the emulator's Lua host
(cropduster_sim.scripting) against a fake vehicle on a simulated millisecond clock: each
condition forces the pump off within one 100 ms period, nothing is forced while all is well, the
announced hash is the planner's, and the host's ArduPilot rules (missing bindings, errors,
instruction budget, boot) hold."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from shapely.geometry import Polygon

from cropduster.config import load_mission
from cropduster.geo import GeoOrigin
from cropduster.onboard import SCRIPT_NAME, SCRIPT_PATH
from cropduster.onboard.config import (
    CONDITION_BITS,
    MAX_VERTICES,
    OVERRIDE_S,
    GuardConfig,
    config_hash,
    float32,
    guard_config,
    hash_from_halves,
    mission_guard_config,
    parse_announcement,
)
from cropduster_sim.scripting import MissingBindingError, ScriptHost, ServoOverrides

ROOT = Path(__file__).resolve().parents[2]
GUIDED, AUTO, RTL, LAND = 4, 3, 6, 9


class FakeVehicle:
    """A ScriptVehicle whose state a test sets: local position (x east, y north) about
    ``origin``, heartbeats at 1 Hz while ``planner_alive``, overrides and messages recorded."""

    def __init__(self, origin: GeoOrigin) -> None:
        self.origin = origin
        self.t_ms = 0
        self.params: dict[str, float] = {"SCR_ENABLE": 1.0}
        self.armed, self.mode = True, GUIDED
        self.xy, self.alt_m, self.vel = (100.0, 75.0), 4.0, (0.0, 3.0, 0.0)
        self.has_fix = True
        self.planner_alive, self.last_hb = True, 0
        self.overrides = ServoOverrides()
        self.override_log: list[tuple[int, int, int, int]] = []
        self.texts: list[tuple[int, int, str]] = []
        self.named: list[tuple[int, str, float]] = []

    def millis(self) -> int:
        return self.t_ms

    def gcs_last_seen_ms(self) -> int:
        return self.last_hb

    def is_armed(self) -> bool:
        return self.armed

    def mode_number(self) -> int:
        return self.mode

    def location(self) -> tuple[float, float, float] | None:
        if not self.has_fix:
            return None
        lat, lon, _ = self.origin.to_geodetic(self.xy[0], self.xy[1], 0.0)
        return lat, lon, self.alt_m

    def velocity_ned(self) -> tuple[float, float, float] | None:
        return self.vel if self.has_fix else None

    def override_output(self, output: int, pwm_us: int, timeout_ms: int) -> None:
        self.overrides.set(output, pwm_us, timeout_ms, self.t_ms)
        self.override_log.append((self.t_ms, output, pwm_us, timeout_ms))

    def send_text(self, severity: int, text: str) -> None:
        self.texts.append((self.t_ms, severity, text))

    def send_named_float(self, name: str, value: float) -> None:
        self.named.append((self.t_ms, name, value))

    def param_get(self, name: str) -> float | None:
        return self.params.get(name)

    def param_set(self, name: str, value: float) -> bool:
        if name not in self.params:
            return False
        self.params[name] = float32(value)
        return True

    def param_add(self, name: str, default: float) -> bool:
        self.params.setdefault(name, float32(default))
        return True

    def advance(self, host: ScriptHost, ms: int, step_ms: int = 10) -> None:
        """Move the clock ``ms`` in ``step_ms`` steps (a 1 Hz heartbeat while the planner lives,
        the position following the velocity), running the scripts at each step."""
        for _ in range(ms // step_ms):
            self.t_ms += step_ms
            if self.planner_alive and self.t_ms % 1000 == 0:
                self.last_hb = self.t_ms
            self.xy = (self.xy[0] + self.vel[1] * step_ms / 1000, self.xy[1] + self.vel[0] * step_ms / 1000)
            host.update()

    def texts_matching(self, word: str) -> list[tuple[int, int, str]]:
        return [t for t in self.texts if word in t[2]]


@pytest.fixture(scope="module")
def demo():
    return load_mission(ROOT / "missions" / "demo-field.toml")


def prepared(cfg: GuardConfig, origin: GeoOrigin) -> tuple[FakeVehicle, ScriptHost]:
    """A fake vehicle booted with the guard in its scripts folder, then configured like
    `prepare` does (PARAM_SET of every CDG_* value), 2 s in, all well."""
    v = FakeVehicle(origin)
    host = ScriptHost(v)
    host.load(SCRIPT_NAME, SCRIPT_PATH.read_text())
    v.advance(host, 200)
    for name, value in cfg.params.items():
        assert v.param_set(name, value), name
    v.advance(host, 1800)
    return v, host


@pytest.fixture
def guarded(demo):
    cfg = mission_guard_config(demo)
    v, host = prepared(cfg, demo.field.origin)
    return cfg, v, host


def last_named(v: FakeVehicle, name: str) -> float:
    return [value for _, n, value in v.named if n == name][-1]


def test_the_guard_announces_the_planners_hash(guarded):
    cfg, v, _ = guarded
    announced = [parse_announcement(t) for _, _, t in v.texts if parse_announcement(t)]
    assert announced[0] != (1, cfg.hash)  # first the defaults, before prepare set the values
    assert announced[-1] == (1, cfg.hash)
    assert cfg.announcement in [t for _, _, t in v.texts]
    assert hash_from_halves(last_named(v, "CDG_HHI"), last_named(v, "CDG_HLO")) == cfg.hash


def test_all_well_is_never_forced(guarded):
    _, v, host = guarded
    v.override_log.clear()
    v.vel = (0.5, 3.0, 0.0)  # a slow pass across the field's middle
    v.advance(host, 10_000)
    assert v.override_log == []
    assert last_named(v, "CDG_OK") == 0
    assert v.texts_matching("pump released")  # the guard said it let go after prepare
    assert host.scripts[0].runs > 100


def _heartbeat(v):
    v.planner_alive = False


CASES = {
    "disarmed": lambda v: setattr(v, "armed", False),
    "mode": lambda v: setattr(v, "mode", RTL),
    "outside": lambda v: setattr(v, "xy", (100.0, 160.0)),
    "exclusion": lambda v: setattr(v, "xy", (39.0, 123.0)),  # the demo's no-spray zone
    "low": lambda v: setattr(v, "alt_m", 1.5),
    "fast": lambda v: setattr(v, "vel", (0.0, 8.5, 0.0)),
    "no position": lambda v: setattr(v, "has_fix", False),
}


@pytest.mark.parametrize("condition", sorted(CASES))
def test_each_condition_forces_the_pump_off_within_100_ms(guarded, condition):
    cfg, v, host = guarded
    v.override_log.clear()
    v.advance(host, 437)  # an arbitrary phase against the guard's 100 ms period
    t0 = v.t_ms
    CASES[condition](v)
    v.advance(host, 300)
    first = v.override_log[0]
    assert first[0] - t0 <= 100
    assert first[1:] == (9, 1000, 300)  # pump_servo 9 at plan.pwm_off for 300 ms
    assert v.overrides.active(9, v.t_ms) == 1000
    v.advance(host, 1000)
    assert int(last_named(v, "CDG_OK")) & CONDITION_BITS[condition]
    assert any(condition in t for _, _, t in v.texts_matching("pump off"))


def test_a_silent_planner_forces_the_pump_off_within_100_ms_of_the_timeout(guarded):
    _, v, host = guarded
    v.override_log.clear()
    v.advance(host, 500)
    v.planner_alive = False
    last = v.last_hb
    v.advance(host, 2500)
    first = v.override_log[0][0]
    assert last + 1500 < first <= last + 1500 + 100
    assert int(last_named(v, "CDG_OK")) & CONDITION_BITS["heartbeat"]


def test_the_override_lapses_when_the_guard_stops(guarded):
    _, v, host = guarded
    v.armed = False
    v.advance(host, 500)
    host.scripts.clear()  # the script dies
    last = v.override_log[-1][0]
    v.advance(host, 400)
    assert v.override_log[-1][0] == last
    lapse_ms = round(OVERRIDE_S * 1000)  # the planner waits this long before it sends its level again
    assert v.overrides.active(9, last + lapse_ms) == 1000
    assert v.overrides.active(9, last + lapse_ms + 1) is None


SQUARE = Polygon([(0, 0), (100, 0), (100, 100), (0, 100)])
ORIGIN = GeoOrigin(41.98702, -93.63125, 300.0)


def test_a_drone_pushed_out_at_6_m_s_is_stopped_before_its_centre_crosses_the_edge():
    cfg = guard_config(SQUARE, (), ORIGIN, servo=9, pwm_off=1100, min_alt_m=2.0, max_speed_m_s=8.0)
    v, host = prepared(cfg, ORIGIN)
    v.xy, v.vel = (8.0, 50.0), (0.0, -6.0, 0.0)  # heading west, out of the field
    v.override_log.clear()
    while not v.override_log:
        v.advance(host, 10)
    assert v.xy[0] > 0.0  # still inside when the pump went off
    assert v.override_log[0][1:] == (9, 1100, 300)


def test_the_heaviest_configuration_fits_arducopters_instruction_budget():
    n = MAX_VERTICES // 5

    def ring(cx: float, cy: float, r: float, k: int) -> Polygon:
        return Polygon(
            [
                (cx + r * math.cos(2 * math.pi * i / k), cy + r * math.sin(2 * math.pi * i / k))
                for i in range(k)
            ]
        )

    zones = tuple(ring(20 + 20 * i, 50, 5, n) for i in range(4))
    cfg = guard_config(
        ring(50, 50, 49, MAX_VERTICES - 4 * n),
        zones,
        ORIGIN,
        servo=9,
        pwm_off=1000,
        min_alt_m=2.0,
        max_speed_m_s=8.0,
    )
    assert sum(1 for k in cfg.params if k.startswith(("CDG_V", "CDG_W"))) == 2 * MAX_VERTICES
    v, host = prepared(cfg, ORIGIN)
    v.xy = (50.0, 90.0)
    v.advance(host, 3000)
    assert parse_announcement(v.texts_matching("cfg")[-1][2]) == (1, cfg.hash)
    assert last_named(v, "CDG_OK") == 0
    # SCR_VM_I_COUNT's default is 10000; the heaviest run (a configuration read) measured 4600
    assert host.scripts[0].max_instructions < 7_000
    with pytest.raises(ValueError, match="the guard holds 62"):
        guard_config(
            ring(50, 50, 49, MAX_VERTICES + 1),
            (),
            ORIGIN,
            servo=9,
            pwm_off=1000,
            min_alt_m=2.0,
            max_speed_m_s=8.0,
        )


def test_the_hash_reads_values_as_float32_centi_units():
    values = [1.5, 9.0, 1000.0, 147.32, -3.0, 0.3]
    assert config_hash([float32(x) for x in values]) == config_hash(values)
    assert config_hash(values) != config_hash([*values[:-1], 0.31])
    assert config_hash([]) == 0x811C9DC5


def test_an_unconfigured_guard_forces_the_pump_off():
    v = FakeVehicle(ORIGIN)
    host = ScriptHost(v)
    host.load(SCRIPT_NAME, SCRIPT_PATH.read_text())
    v.advance(host, 1500)
    assert v.override_log and v.override_log[-1][1:] == (9, 1000, 300)
    assert int(last_named(v, "CDG_OK")) & CONDITION_BITS["config"]


def test_a_long_list_of_conditions_fits_one_statustext():
    v = FakeVehicle(ORIGIN)
    v.armed, v.mode, v.alt_m, v.xy, v.vel = False, LAND, 0.0, (-50.0, -50.0), (0.0, 9.0, 0.0)
    host = ScriptHost(v)
    host.load(SCRIPT_NAME, SCRIPT_PATH.read_text())
    v.advance(host, 1500)
    bits = sum(CONDITION_BITS[c] for c in ("disarmed", "mode", "outside", "low", "fast", "config"))
    assert [t for _, _, t in v.texts_matching("pump off")] == [f"CDG pump off: CDG_OK {bits}"]
    assert all(len(t) <= 50 for _, _, t in v.texts)


# -- the host's ArduPilot rules


def _run(source: str, ms: int = 300) -> tuple[FakeVehicle, ScriptHost]:
    v = FakeVehicle(ORIGIN)
    host = ScriptHost(v)
    host.load("t.lua", source)
    v.advance(host, ms)
    return v, host


@pytest.mark.parametrize(
    "source, name",
    [
        ("return function() battery:voltage(0) return nil end, 10", "battery"),
        (
            "local ok = pcall(function() return gcs:send_named_string('A', 'b') end)\n"
            "return function() return nil end, 10",
            "gcs:send_named_string",
        ),
        ("return function() local l = Location() l:offset(1, 1) end, 10", "Location_ud:offset"),
        ("return function() mission:set_item(1, mavlink_mission_item_int_t()) end, 10", "mission:set_item"),
        (
            "return function() mavlink_mission_item_int_t():autocontinue() end, 10",
            "item_int_t_ud:autocontinue",
        ),
    ],
)
def test_a_binding_the_host_lacks_raises_naming_it(source, name):
    with pytest.raises(MissingBindingError, match=name):
        _run(source)


def test_a_runtime_error_stops_the_script_with_a_lua_text():
    v, host = _run(
        "local n = 0\nlocal function f() n = n + 1 if n == 3 then error('boom') end "
        "return f, 10 end\nreturn f, 0"
    )
    assert host.scripts == []
    assert [t for _, s, t in v.texts if s == 2 and t.startswith("Lua: t.lua:2: boom")]
    assert host.scripts == [] and host.missing == []


def test_a_run_past_the_instruction_budget_stops_even_under_pcall():
    v, host = _run(
        "return function() pcall(function() while true do end end) "
        "gcs:send_text(6, 'survived') return nil end, 10"
    )
    assert host.scripts == []
    assert any("exceeded time limit" in t for _, _, t in v.texts)
    assert not v.texts_matching("survived")


def test_millis_is_a_wrapping_uint32_and_refuses_negatives():
    v, host = _run("""
        local a = uint32_t(4294967295) + 2
        assert(a:toint() == 1 and tostring(a) == '1')
        assert((uint32_t(5) - 7):tofloat() == 4294967294.0)
        assert(millis() > uint32_t(0) or millis():toint() == 0)
        local ok = pcall(function() return uint32_t(3) - -1 end)
        assert(not ok)
        gcs:send_text(6, 'uint32 ok')
    """)
    assert v.texts_matching("uint32 ok")


def test_boot_loads_scripts_only_with_scripting_enabled(tmp_path):
    (tmp_path / SCRIPT_NAME).write_text(SCRIPT_PATH.read_text())
    (tmp_path / "notes.txt").write_text("not a script")
    v = FakeVehicle(ORIGIN)
    v.params["SCR_ENABLE"] = 0.0
    assert ScriptHost(v).boot(tmp_path) == []
    v.params["SCR_ENABLE"] = 1.0
    host = ScriptHost(v)
    assert host.boot(tmp_path) == [SCRIPT_NAME]
    v.advance(host, 300)
    assert v.texts_matching("CDG pump guard v1")
