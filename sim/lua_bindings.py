"""The ArduPilot scripting bindings the emulator provides, written in Lua over a small Python
``__host`` table (sim/scripting.py), following ArduPilot's ``libraries/AP_Scripting/docs/docs.lua``.

Provided: ``millis``, ``uint32_t`` (boxed unsigned 32-bit, as lua_boxed_numerics.cpp: wrapping
arithmetic, comparisons, ``toint``/``tofloat``, negative numbers refused), ``Location``,
``Vector2f``, ``Vector3f``, ``Parameter``, ``gcs`` (send_text, send_named_float, last_seen),
``arming:is_armed``, ``vehicle:get_mode``, ``ahrs`` (get_location, get_velocity_NED,
get_relative_position_D_home), ``SRV_Channels:set_output_pwm_chan_timeout``, ``param``
(get, set, set_and_save, add_table, add_param) and ``mission`` (num_commands,
get_current_nav_index, get_item: a ``mavlink_mission_item_int_t`` copy of the stored item,
home at index 0, nil out of range). Integer arguments are checked like the generated
bindings (``luaL_checkinteger`` plus the range). Any other method of these objects, and any other
ArduPilot global (``AP_GLOBALS``), raises "not emulated" and is recorded, so a script never runs
on a binding that silently does nothing.
"""

from __future__ import annotations

# ArduPilot's top-level scripting names (docs.lua): reading one the emulator lacks is an error.
AP_GLOBALS = frozenset(
    {
        "AC_AttitudeControl",
        "AP_HAL",
        "CAN",
        "CANFrame",
        "EFI_State",
        "ESCTelemetryData",
        "Location",
        "Parameter",
        "PWMSource",
        "Quaternion",
        "RC_Channel",
        "RangeFinder_State",
        "SRV_Channels",
        "Vector2f",
        "Vector3f",
        "ahrs",
        "arming",
        "attitude_control",
        "baro",
        "battery",
        "camera",
        "dirlist",
        "efi",
        "esc_telem",
        "follow",
        "fs",
        "gcs",
        "gps",
        "gripper",
        "i2c",
        "ins",
        "logger",
        "mavlink",
        "micros",
        "millis",
        "mission",
        "mission_receive",
        "motors",
        "mount",
        "networking",
        "notify",
        "onvif",
        "optical_flow",
        "param",
        "periph",
        "precland",
        "proximity",
        "rangefinder",
        "rc",
        "relay",
        "remove",
        "rtc",
        "scripting",
        "serial",
        "serialLED",
        "simulate",
        "swarm",
        "terrain",
        "uint32_t",
        "uint64_t",
        "vehicle",
        "winch",
    }
)

# The standard library a script's environment sees (ArduPilot loads base, table, string, math;
# io, os and require are ArduPilot's own restricted versions and are not emulated).
STD_NAMES = (
    "assert",
    "error",
    "ipairs",
    "next",
    "pairs",
    "pcall",
    "select",
    "tonumber",
    "tostring",
    "type",
    "xpcall",
    "setmetatable",
    "getmetatable",
    "rawequal",
    "rawget",
    "rawlen",
    "rawset",
    "math",
    "string",
    "table",
    "utf8",
    "_VERSION",
)

HOST_SOURCE = "=scripting host"  # the prelude's chunk name

PRELUDE = r"""
local H = ...
local B = {}                       -- the bindings a script's environment sees

local function missing(what)
  H.missing(what)
  error("scripting host: " .. what .. " is not emulated (see ArduPilot's docs.lua)", 3)
end

local function strict(class, methods)
  return {__index = function(_, k)
    local m = methods[k]
    if m == nil then missing(class .. ":" .. tostring(k)) end
    return m
  end}
end

local function int_arg(v, lo, hi, n, fname)
  local i = math.tointeger(v)
  if i == nil then
    error(string.format("bad argument #%d to '%s' (number has no integer representation)", n, fname), 3)
  end
  if i < lo or i > hi then
    error(string.format("bad argument #%d to '%s' (argument out of range)", n, fname), 3)
  end
  return i
end

local function num_arg(v, n, fname)
  if type(v) ~= "number" then
    error(string.format("bad argument #%d to '%s' (number expected, got %s)", n, fname, type(v)), 3)
  end
  return v
end

local function str_arg(v, n, fname)
  if type(v) ~= "string" and type(v) ~= "number" then
    error(string.format("bad argument #%d to '%s' (string expected, got %s)", n, fname, type(v)), 3)
  end
  return tostring(v)
end

-- uint32_t: an unsigned 32-bit box
local U32 = {}
local U32_methods = {}
local function u32(v) return setmetatable({v = v & 0xFFFFFFFF}, U32) end
local function coerce(x)
  if getmetatable(x) == U32 then return x.v end
  local t = math.type(x)
  if t == "integer" and x >= 0 then return x & 0xFFFFFFFF end
  if t == "float" and x >= 0 and x <= 4294967295 then return math.floor(x) end
  error("Unable to coerce to uint32_t", 3)
end
local function op(f) return function(a, b) return u32(f(coerce(a), coerce(b))) end end
local function nonzero(b) if b == 0 then error("uint32_t division by zero", 4) end return b end
U32.__add = op(function(a, b) return a + b end)
U32.__sub = op(function(a, b) return a - b end)
U32.__mul = op(function(a, b) return a * b end)
U32.__div = op(function(a, b) return a // nonzero(b) end)
U32.__idiv = U32.__div
U32.__mod = op(function(a, b) return a % nonzero(b) end)
U32.__band = op(function(a, b) return a & b end)
U32.__bor = op(function(a, b) return a | b end)
U32.__bxor = op(function(a, b) return a ~ b end)
U32.__shl = op(function(a, b) return a << b end)
U32.__shr = op(function(a, b) return a >> b end)
U32.__bnot = function(a) return u32(~coerce(a)) end
U32.__eq = function(a, b) return coerce(a) == coerce(b) end
U32.__lt = function(a, b) return coerce(a) < coerce(b) end
U32.__le = function(a, b) return coerce(a) <= coerce(b) end
U32.__tostring = function(a) return string.format("%d", a.v) end
U32.__index = function(_, k)
  local m = U32_methods[k]
  if m == nil then missing("uint32_t_ud:" .. tostring(k)) end
  return m
end
function U32_methods.toint(a)   -- a 32-bit Lua integer: values past 2^31 wrap negative
  local v = coerce(a)
  if v >= 0x80000000 then v = v - 0x100000000 end
  return v
end
function U32_methods.tofloat(a) return coerce(a) + 0.0 end
function B.uint32_t(v)
  if v == nil then return u32(0) end
  return u32(coerce(v))
end
function B.millis() return u32(H.millis()) end

-- Vector2f / Vector3f
local V2m, V3m = {}, {}
local V2, V3 = strict("Vector2f_ud", V2m), strict("Vector3f_ud", V3m)
local function v2(x, y) return setmetatable({_x = x, _y = y}, V2) end
local function v3(x, y, z) return setmetatable({_x = x, _y = y, _z = z}, V3) end
local function field(name, fname)
  return function(self, v)
    if v == nil then return self[name] end
    self[name] = num_arg(v, 2, fname)
  end
end
V2m.x, V2m.y = field("_x", "x"), field("_y", "y")
V3m.x, V3m.y, V3m.z = field("_x", "x"), field("_y", "y"), field("_z", "z")
function V2m.length(s) return math.sqrt(s._x * s._x + s._y * s._y) end
function V3m.length(s) return math.sqrt(s._x * s._x + s._y * s._y + s._z * s._z) end
function V2m.copy(s) return v2(s._x, s._y) end
function V3m.copy(s) return v3(s._x, s._y, s._z) end
function V3m.xy(s) return v2(s._x, s._y) end
function B.Vector2f() return v2(0.0, 0.0) end
function B.Vector3f() return v3(0.0, 0.0, 0.0) end

-- Location: lat/lng in degrees * 1e7, alt in cm (integers, as int32 fields)
local Lm = {}
local LOC = strict("Location_ud", Lm)
local function location(lat, lng, alt, relative)
  return setmetatable({_lat = lat, _lng = lng, _alt = alt, _rel = relative}, LOC)
end
local function int_field(name, fname)
  return function(self, v)
    if v == nil then return self[name] end
    self[name] = int_arg(v, -2147483648, 2147483647, 2, fname)
  end
end
Lm.lat, Lm.lng, Lm.alt = int_field("_lat", "lat"), int_field("_lng", "lng"), int_field("_alt", "alt")
function Lm.relative_alt(self, v)
  if v == nil then return self._rel end
  self._rel = v and true or false
end
function Lm.copy(s) return location(s._lat, s._lng, s._alt, s._rel) end
function Lm.get_distance_NE(s, o)
  if getmetatable(o) ~= LOC then error("bad argument #2 to 'get_distance_NE' (Location expected)", 2) end
  return v2(H.distance_ne(s._lat, s._lng, o._lat, o._lng))
end
function Lm.get_distance(s, o)
  return Lm.get_distance_NE(s, o):length()
end
function B.Location() return location(0, 0, 0, false) end

-- Parameter objects
local Pm = {}
local PAR = strict("Parameter_ud", Pm)
function Pm.init(self, name)
  name = str_arg(name, 2, "init")
  if H.param_get(name) == nil then return false end
  self._name = name
  return true
end
function Pm.get(self)
  if self._name == false then return nil end
  return H.param_get(self._name)
end
function Pm.set(self, v)
  if self._name == false then return false end
  return H.param_set(self._name, num_arg(v, 2, "set"))
end
Pm.set_and_save = Pm.set
function Pm.configured(self) return self._name ~= false end
function B.Parameter(name)
  local p = setmetatable({_name = false}, PAR)
  if name ~= nil and not Pm.init(p, name) then error("Parameter: not found: " .. tostring(name), 2) end
  return p
end

-- mavlink_mission_item_int_t: a copy of a stored item, its fields read and written by name
local MIm = {}
local MI = strict("mavlink_mission_item_int_t_ud", MIm)
local MI_FIELDS = {"seq", "frame", "command", "current", "param1", "param2", "param3", "param4",
                   "x", "y", "z"}
local MI_INT = {seq = true, frame = true, command = true, current = true, x = true, y = true}
for _, k in ipairs(MI_FIELDS) do
  local key = "_" .. k
  if MI_INT[k] then MIm[k] = int_field(key, k) else MIm[k] = field(key, k) end
end
local function mission_item(values)
  local item = setmetatable({}, MI)
  for i, k in ipairs(MI_FIELDS) do item["_" .. k] = values[i] end
  return item
end
function B.mavlink_mission_item_int_t()
  return mission_item({0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0})
end

-- singletons
local function singleton(class, methods)
  return setmetatable(methods, strict(class, {}))
end
local gcs, arming, vehicle, ahrs, SRV, param, mission = {}, {}, {}, {}, {}, {}, {}
function gcs:send_text(severity, text)
  H.send_text(int_arg(severity, 0, 7, 2, "send_text"), str_arg(text, 3, "send_text"))
end
function gcs:send_named_float(name, value)
  H.send_named_float(str_arg(name, 2, "send_named_float"), num_arg(value, 3, "send_named_float"))
end
function gcs:last_seen() return u32(H.last_seen()) end
function arming:is_armed() return H.armed() end
function vehicle:get_mode() return H.mode() end
function ahrs:get_location()
  local lat, lng, alt = H.location()
  if lat == nil then return nil end
  return location(lat, lng, alt, true)
end
function ahrs:get_velocity_NED()
  local n, e, d = H.velocity()
  if n == nil then return nil end
  return v3(n, e, d)
end
function ahrs:get_relative_position_D_home() return H.down_home() end
function SRV:set_output_pwm_chan_timeout(chan, pwm, timeout_ms)
  local f = "set_output_pwm_chan_timeout"
  H.override(int_arg(chan, 0, 31, 2, f) + 1, int_arg(pwm, 0, 65535, 3, f),
             int_arg(timeout_ms, 0, 65535, 4, f))
end
function param:get(name) return H.param_get(str_arg(name, 2, "get")) end
function param:set(name, v) return H.param_set(str_arg(name, 2, "set"), num_arg(v, 3, "set")) end
param.set_and_save = param.set
function param:add_table(key, prefix, n)
  return H.add_table(int_arg(key, 0, 200, 2, "add_table"), str_arg(prefix, 3, "add_table"),
                     int_arg(n, 1, 63, 4, "add_table"))
end
function param:add_param(key, idx, name, default)
  return H.add_param(int_arg(key, 0, 200, 2, "add_param"), int_arg(idx, 1, 63, 3, "add_param"),
                     str_arg(name, 4, "add_param"), num_arg(default, 5, "add_param"))
end
function mission:num_commands() return H.mission_count() end
function mission:get_current_nav_index() return H.mission_nav_index() end
function mission:get_item(index)
  local seq, frame, command, current, p1, p2, p3, p4, x, y, z =
    H.mission_item(int_arg(index, 0, 65535, 2, "get_item"))
  if seq == nil then return nil end
  return mission_item({seq, frame, command, current, p1, p2, p3, p4, x, y, z})
end
B.gcs = singleton("gcs", gcs)
B.arming = singleton("arming", arming)
B.vehicle = singleton("vehicle", vehicle)
B.ahrs = singleton("ahrs", ahrs)
B.SRV_Channels = singleton("SRV_Channels", SRV)
B.param = singleton("param", param)
B.mission = singleton("mission", mission)

-- a fresh environment per script: the bindings, the standard names, strict AP globals
local std, ap = {}, {}
for _, k in ipairs(H.std_names) do std[k] = _G[k] end
for _, k in ipairs(H.ap_globals) do ap[k] = true end
local function new_env()
  return setmetatable({}, {__index = function(_, k)
    local v = B[k]
    if v ~= nil then return v end
    v = std[k]
    if v ~= nil then return v end
    if ap[k] then missing(tostring(k)) end
    return nil
  end})
end

local HOST_SOURCE = H.source
-- the instruction budget of one run (ArduPilot's SCR_VM_I_COUNT): past it every instruction
-- errors, as ArduPilot's count hook does, so a script's own pcall cannot swallow the overrun
local used, budget = 0, 0
local STEP = 100
local function overrun() error("exceeded time limit", 2) end
local function hook()
  -- a sample every STEP instructions, charged to the script unless it fell in this host's own
  -- binding code (C code in ArduPilot, which its count hook never sees)
  if debug.getinfo(2, "S").source ~= HOST_SOURCE then used = used + STEP end
  if used > budget then
    debug.sethook(overrun, "", 1)
    error("exceeded time limit", 2)
  end
end
local function arm(limit)
  used, budget = 0, limit
  return hook, STEP
end
local function instructions() return used end

local function load_script(name, source)
  local chunk, err = load(source, "@" .. name, "t", new_env())
  return chunk, err
end

return load_script, arm, instructions
"""
