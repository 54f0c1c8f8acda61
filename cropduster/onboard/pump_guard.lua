-- cropduster pump guard for ArduCopter 4.7 (AP_Scripting, Lua 5.3 with 32-bit numbers).
--
-- Every 100 ms the guard forces the pump output to its off PWM while any of these holds:
-- the planner's heartbeat is older than CDG_TIMEOUT, the vehicle is disarmed, the mode is
-- neither GUIDED nor AUTO, the position (now or CDG_LEAD seconds ahead) is outside the field or
-- inside an exclusion zone, the altitude above home is below CDG_MIN_ALT, the ground speed is
-- above CDG_MAX_SPD, there is no position estimate, or the configuration is unusable. Forcing
-- uses SRV_Channels:set_output_pwm_chan_timeout, so the override lapses by itself OVERRIDE_MS
-- after the script last ran (an output without a function then keeps the off PWM).
--
-- The dose per metre (AUTO only, CDG_DOSE_SPD > 0): while nothing forces the pump off, the guard
-- holds the pump at off + (commanded - off) x groundspeed / CDG_DOSE_SPD, at most SERVOn_MAX of
-- the pump output, so a drone slowing at a corner sprays less per second and the same per metre.
-- The commanded PWM is the mission's last DO_SET_SERVO on the pump output at or before the
-- current NAV item (AP_Mission runs the DO items before a NAV item as that item starts), read
-- with mission:get_item, never the output itself (which shows the guard's own override).
--
-- Parameters (param:add_table; all values are written by `cropduster prepare` in centi-units,
-- i.e. multiples of 0.01, so the configuration hash is the same in Python and here):
--   CDG_  (key 190) TIMEOUT s, SERVO output number (SERVOn), PWM_OFF us, MIN_ALT m above home,
--         MAX_SPD m/s, LEAD s, the guard origin as degrees*1e7 split OLAT_HI*10000 + OLAT_LO
--         (and OLON_*) so that float32 parameters hold it exactly, NFLD field vertex count and
--         NZ1..NZ4 the vertex counts of up to four exclusion zones; then DOSE_SPD m/s (0 = off,
--         the default), which `cropduster upload` writes for each sortie and which the
--         configuration hash leaves out (a sortie's setting, not the field's).
--   CDG_V (key 191) and CDG_W (key 192): 62 vertices CDG_V01N/CDG_V01E .. CDG_W31N/CDG_W31E,
--         metres north/east of the guard origin as Location:get_distance_NE measures them; the
--         field's vertices come first, then each exclusion zone's, in order.
-- Reports: STATUSTEXT "CDG pump guard v1 cfg XXXXXXXX" at start and whenever the configuration
-- changes; NAMED_VALUE_FLOAT CDG_OK (a bit per active condition, below), CDG_HHI and CDG_HLO
-- (the two 16-bit halves of the configuration hash) once a second; a rate-limited STATUSTEXT
-- naming the conditions (or giving their CDG_OK mask when the names pass 50 characters)
-- whenever the set that forces the pump off changes.

local VERSION = 1
local PERIOD_MS = 100
local REPORT_MS = 1000
local TEXT_GAP_MS = 1000      -- at most one "pump off" text per second
local TEXT_MAX = 50           -- one STATUSTEXT: longer lists of conditions go as the bit mask
local OVERRIDE_MS = 300       -- outlives two missed runs; lapses 0.3 s after the script stops
local KEY_MAIN, KEY_V, KEY_W = 190, 191, 192
local SLOTS_PER_TABLE = 31    -- vertices per vertex table (62 parameters of the 63 allowed)
local MAX_ZONES = 4
local MODE_AUTO, MODE_GUIDED = 3, 4
local SEV_WARNING, SEV_INFO = 4, 6
local CMD_DO_SET_SERVO = 183
local SCAN_PER_RUN = 16       -- mission items looked at per run while finding the pump's command

-- one bit per condition, as CDG_OK reports them
local HEARTBEAT, DISARMED, MODE, OUTSIDE, EXCLUDED, LOW, FAST, NO_NAV, CONFIG =
  1, 2, 4, 8, 16, 32, 64, 128, 256
local NAMES = {
  {HEARTBEAT, "heartbeat"}, {DISARMED, "disarmed"}, {MODE, "mode"}, {OUTSIDE, "outside"},
  {EXCLUDED, "exclusion"}, {LOW, "low"}, {FAST, "fast"}, {NO_NAV, "no position"},
  {CONFIG, "config"},
}

local SCALARS = {"TIMEOUT", "SERVO", "PWM_OFF", "MIN_ALT", "MAX_SPD", "LEAD", "OLAT_HI",
                 "OLAT_LO", "OLON_HI", "OLON_LO", "NFLD", "NZ1", "NZ2", "NZ3", "NZ4"}
local DEFAULTS = {TIMEOUT = 1.5, SERVO = 9, PWM_OFF = 1000, MIN_ALT = 2, MAX_SPD = 8, LEAD = 0.3}

local function bind(name)
  local p = Parameter()
  assert(p:init(name), "CDG: no parameter " .. name)
  return p
end

local function add_main_table()
  assert(param:add_table(KEY_MAIN, "CDG_", #SCALARS + 1), "CDG: could not add table CDG_")
  for i, name in ipairs(SCALARS) do
    assert(param:add_param(KEY_MAIN, i, name, DEFAULTS[name] or 0), "CDG: could not add " .. name)
  end
  assert(param:add_param(KEY_MAIN, #SCALARS + 1, "DOSE_SPD", 0), "CDG: could not add DOSE_SPD")
end

local function add_vertex_table(key, prefix)
  assert(param:add_table(key, prefix, 2 * SLOTS_PER_TABLE), "CDG: could not add " .. prefix)
  for s = 1, SLOTS_PER_TABLE do
    local tag = string.format("%02d", s)
    assert(param:add_param(key, 2 * s - 1, tag .. "N", 0), "CDG: could not add vertex")
    assert(param:add_param(key, 2 * s, tag .. "E", 0), "CDG: could not add vertex")
  end
end

local scalar = {}     -- scalar[name] = Parameter
local vertex = {}     -- vertex[i] = {north Parameter, east Parameter}, i = 1..62
local dose_spd = nil  -- CDG_DOSE_SPD

local function bind_scalars()
  for _, name in ipairs(SCALARS) do scalar[name] = bind("CDG_" .. name) end
  dose_spd = bind("CDG_DOSE_SPD")
end

local function bind_vertex_table(prefix)
  for s = 1, SLOTS_PER_TABLE do
    local tag = prefix .. string.format("%02d", s)
    vertex[#vertex + 1] = {bind(tag .. "N"), bind(tag .. "E")}
  end
end

-- The configuration hash: FNV-1a (32 bit) taken over 32-bit words, one per value: the value
-- as an integer number of centi-units (floor(v * 100 + 0.5)), in the order SCALARS, then the
-- used vertices (north, east). The masks make 32-bit and 64-bit Lua agree (0xFFFFFFFF wraps to
-- -1 in ArduPilot's 32-bit Lua, where the multiplication wraps by itself).
local FNV_OFFSET, FNV_PRIME = 0x811C9DC5, 0x01000193

local function fnv(h, v)
  return ((h ~ (math.floor(v * 100 + 0.5) & 0xFFFFFFFF)) * FNV_PRIME) & 0xFFFFFFFF
end

local function count(v)
  local n = math.floor(v + 0.5)
  if n < 0 then return -1 end
  return n
end

-- every parameter value (a table by scalar name, plus .vertices = {n1, e1, n2, e2, ...} of
-- the used vertices), whether they make a usable configuration, and their hash
local function read_values()
  local c = {ok = true}
  local h = FNV_OFFSET
  for _, name in ipairs(SCALARS) do
    local v = scalar[name]:get()
    if v == nil or v ~= v or math.abs(v) > 1e7 then
      v = 0
      c.ok = false
    end
    c[name] = v
    h = fnv(h, v)
  end
  local counts = {count(c.NFLD)}
  for z = 1, MAX_ZONES do counts[z + 1] = count(c["NZ" .. z]) end
  local total = 0
  for i, n in ipairs(counts) do
    if n < 0 or (n > 0 and n < 3) or (i == 1 and n == 0) then c.ok = false end
    if n > 0 then total = total + n end
  end
  if total > #vertex then c.ok = false end
  local vs = {}
  if c.ok then
    for i = 1, total do
      local north, east = vertex[i][1]:get() or 0, vertex[i][2]:get() or 0
      vs[2 * i - 1], vs[2 * i] = north, east
      h = fnv(fnv(h, north), east)
    end
  end
  c.counts, c.vertices = counts, vs
  return c, h
end

-- the polygons (field first, then each exclusion zone), the output and the origin of ``c``
local function build(c)
  local polys, at = {}, 0
  for i, n in ipairs(c.counts) do
    local poly = {}
    if c.ok and n >= 3 then
      local n0, n1, e0, e1 = math.huge, -math.huge, math.huge, -math.huge
      for j = 1, n do
        local north, east = c.vertices[2 * at + 1], c.vertices[2 * at + 2]
        poly[j] = {north, east}
        n0, n1 = math.min(n0, north), math.max(n1, north)
        e0, e1 = math.min(e0, east), math.max(e1, east)
        at = at + 1
      end
      poly.n0, poly.n1, poly.e0, poly.e1 = n0, n1, e0, e1
    end
    polys[i] = poly
  end
  c.polys = polys
  c.servo = math.floor(c.SERVO + 0.5)
  c.pwm_off = math.floor(c.PWM_OFF + 0.5)
  c.servo_ok = c.servo >= 1 and c.servo <= 32 and c.pwm_off >= 500 and c.pwm_off <= 2500
  if not c.servo_ok then c.ok = false end
  -- the dose per metre never drives the pump past its output's range (nil: past its command)
  c.pwm_max = c.servo_ok and param:get(string.format("SERVO%d_MAX", c.servo)) or nil
  local origin = Location()
  origin:lat(math.floor(c.OLAT_HI + 0.5) * 10000 + math.floor(c.OLAT_LO + 0.5))
  origin:lng(math.floor(c.OLON_HI + 0.5) * 10000 + math.floor(c.OLON_LO + 0.5))
  c.origin = origin
  return c
end

local cfg = nil       -- the configuration in use
local cfg_hash = nil
local pending, pending_hash = nil, nil  -- a configuration read but not yet built

-- the crossing-number test of a point (north, east) against a polygon of {north, east}
-- vertices, after its bounding box (poly.n0, n1, e0, e1)
local function inside(poly, north, east)
  local n = #poly
  if n < 3 or north < poly.n0 or north > poly.n1 or east < poly.e0 or east > poly.e1 then
    return false
  end
  local hit = false
  local j = n
  for i = 1, n do
    local ni, ei = poly[i][1], poly[i][2]
    local nj, ej = poly[j][1], poly[j][2]
    if (ni > north) ~= (nj > north) then
      local e = ei + (north - ni) * (ej - ei) / (nj - ni)
      if east < e then hit = not hit end
    end
    j = i
  end
  return hit
end

local function place_bits(c, north, east)
  local bits = 0
  if not inside(c.polys[1], north, east) then bits = bits | OUTSIDE end
  for z = 2, #c.polys do
    if inside(c.polys[z], north, east) then bits = bits | EXCLUDED end
  end
  return bits
end

local speed = 0.0      -- the ground speed (m/s) the last conditions() saw
local mode = -1        -- and the mode

-- the set of conditions that hold now (a CDG_OK bit mask)
local function conditions(c)
  local bits = 0
  if not c.ok then bits = bits | CONFIG end
  local age_ms = (millis() - gcs:last_seen()):tofloat()
  if age_ms > c.TIMEOUT * 1000 then bits = bits | HEARTBEAT end
  if not arming:is_armed() then bits = bits | DISARMED end
  mode = vehicle:get_mode()
  if mode ~= MODE_GUIDED and mode ~= MODE_AUTO then bits = bits | MODE end
  if -ahrs:get_relative_position_D_home() < c.MIN_ALT then bits = bits | LOW end
  local loc = ahrs:get_location()
  local vel = ahrs:get_velocity_NED()
  if loc == nil or vel == nil then
    return bits | NO_NAV
  end
  local vn, ve = vel:x(), vel:y()
  speed = math.sqrt(vn * vn + ve * ve)
  if speed > c.MAX_SPD then bits = bits | FAST end
  local ne = c.origin:get_distance_NE(loc)
  local north, east = ne:x(), ne:y()
  bits = bits | place_bits(c, north, east)
  local lead = c.LEAD
  if lead > 0 then
    bits = bits | place_bits(c, north + vn * lead, east + ve * lead)
  end
  return bits
end

local function describe(bits)
  local words = {}
  for _, nb in ipairs(NAMES) do
    if bits & nb[1] ~= 0 then words[#words + 1] = nb[2] end
  end
  return table.concat(words, ",")
end

local function announce()
  gcs:send_text(SEV_INFO, string.format("CDG pump guard v%d cfg %08X", VERSION, cfg_hash))
end

local last_report = nil
local last_text = nil
local said = 0          -- the condition set the last text named
local held = 0          -- the condition set in force

local function force_off(c)
  SRV_Channels:set_output_pwm_chan_timeout(c.servo - 1, c.pwm_off, OVERRIDE_MS)
end

-- The pump PWM the mission commands: the last DO_SET_SERVO on the pump output before the
-- current NAV item, found by looking back from it (at most SCAN_PER_RUN items a run); when the
-- mission moves on, only the items since the last NAV item are looked at. NONE: the mission
-- commands nothing; nil: still looking.
local NONE = -1
local find = {count = -1, nav = -1, at = 0, floor = 0, base = NONE, pwm = NONE, done = false}

local function commanded(servo)
  local n, nav = mission:num_commands(), mission:get_current_nav_index()
  if n ~= find.count or nav < find.nav then  -- another mission, or back: look from the start
    find.count, find.floor, find.base = n, 0, NONE
    find.nav, find.at, find.done = nav, nav - 1, false
  elseif nav > find.nav then
    if find.done then find.floor, find.base = find.nav, find.pwm end
    find.nav, find.at, find.done = nav, nav - 1, false
  end
  local left = SCAN_PER_RUN
  while not find.done and left > 0 do
    if find.at <= find.floor then
      find.pwm, find.done = find.base, true
    else
      local item = mission:get_item(find.at)
      if item ~= nil and item:command() == CMD_DO_SET_SERVO and math.floor(item:param1() + 0.5) == servo then
        find.pwm, find.done = math.floor(item:param2() + 0.5), true
      end
      find.at = find.at - 1
      left = left - 1
    end
  end
  if find.done then return find.pwm end
  return nil
end

-- AUTO with CDG_DOSE_SPD > 0 and nothing held: the pump at its command scaled by ground speed
local function dose(c, ref)
  local cmd = commanded(c.servo)
  if cmd == NONE then return end  -- the mission commands nothing: the pump is left alone
  if cmd == nil or cmd <= c.pwm_off then
    force_off(c)  -- off (or not yet known: off until it is)
    return
  end
  local top = c.pwm_max or cmd
  if top < cmd then top = cmd end
  local pwm = c.pwm_off + (cmd - c.pwm_off) * speed / ref
  if pwm > top then pwm = top end
  SRV_Channels:set_output_pwm_chan_timeout(c.servo - 1, math.floor(pwm + 0.5), OVERRIDE_MS)
end

local function report(now)
  gcs:send_named_float("CDG_OK", held)
  gcs:send_named_float("CDG_HHI", (cfg_hash >> 16) & 0xFFFF)
  gcs:send_named_float("CDG_HLO", cfg_hash & 0xFFFF)
  last_report = now
end

local function tell(now)
  if said == held then return end
  if last_text ~= nil and (now - last_text):tofloat() < TEXT_GAP_MS then return end
  if held == 0 then
    gcs:send_text(SEV_INFO, "CDG pump released")
  else
    local text = "CDG pump off: " .. describe(held)
    if #text > TEXT_MAX then text = string.format("CDG pump off: CDG_OK %d", held) end
    gcs:send_text(SEV_WARNING, text)
  end
  said = held
  last_text = now
end

local function step()
  local now = millis()
  local due = last_report == nil or (now - last_report):tofloat() >= REPORT_MS
  if pending ~= nil then
    -- a new configuration, read in the run before: build it now (each run stays light)
    cfg, cfg_hash, pending = build(pending), pending_hash, nil
    announce()
    due = true  -- and report it at once
  elseif due then
    local c, h = read_values()
    if h ~= cfg_hash then pending, pending_hash = c, h end
  end
  if cfg == nil then return end  -- the first configuration is built in the next run
  held = conditions(cfg)
  if held ~= 0 then
    if cfg.servo_ok then force_off(cfg) end
  elseif mode == MODE_AUTO then
    local ref = dose_spd:get() or 0
    if ref > 0 then dose(cfg, ref) end
  end
  if due then report(now) end
  tell(now)
end

-- an error in a run forces the pump off (when the output is known) and the guard goes on;
-- its text is rate-limited like the others
local last_error = nil

local function update()
  local ok, err = pcall(step)
  if not ok then
    if cfg ~= nil and cfg.servo_ok then pcall(force_off, cfg) end
    local now = millis()
    if last_error == nil or (now - last_error):tofloat() >= TEXT_GAP_MS then
      gcs:send_text(SEV_WARNING, "CDG error: " .. tostring(err))
      last_error = now
    end
  end
  return update, PERIOD_MS
end

-- Setting up takes one table per run (adding its parameters, then binding them), so that no
-- run comes near ArduPilot's instruction budget (SCR_VM_I_COUNT); then the guard runs.
local SETUP = {
  function() add_vertex_table(KEY_V, "CDG_V") end,
  function() add_vertex_table(KEY_W, "CDG_W") end,
  function() bind_scalars() end,
  function() bind_vertex_table("CDG_V") end,
  function() bind_vertex_table("CDG_W") end,
}
local setup_step = 0

local function setup()
  setup_step = setup_step + 1
  SETUP[setup_step]()
  if setup_step < #SETUP then return setup, 0 end
  return update, 0
end

add_main_table()
return setup, 0
