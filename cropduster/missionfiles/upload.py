"""The MAVLink mission protocol from the ground: upload a DroneMission (mission, fence, rally),
download each back and compare, and start it in AUTO (docs/autopilot-notes.md#mission-protocol).

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT ... -> MISSION_ACK;
download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT.
On ArduPilot item 0 of the mission is home (the vehicle overwrites it with its own, so it is
not compared). Fence vertices: MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION/EXCLUSION, p1 = the
polygon's vertex count; rally points MAV_CMD_NAV_RALLY_POINT."""

from __future__ import annotations

import time
from dataclasses import dataclass

from cropduster.errors import LinkError
from cropduster.geo import degE7
from cropduster.link.codec import connect, result_name
from cropduster.link.codec import mavlink as M
from cropduster.missionfiles.fence_params import enable_fence, set_fence_params
from cropduster.missionfiles.items import DroneMission, MissionItem
from cropduster.missionfiles.verify import difference, same_wire
from cropduster.onboard.config import DOSE_SPEED_PARAM

__all__ = ["MissionLink", "wire_items", "upload_mission", "start_mission", "UploadReport", "same_wire"]

GUIDED, AUTO = 4, 3
EKF_OK = 0x33F  # EKF_STATUS_REPORT flags of a usable position; none of 0x480 may be set
TYPES = {
    "mission": M.MAV_MISSION_TYPE_MISSION,
    "fence": M.MAV_MISSION_TYPE_FENCE,
    "rally": M.MAV_MISSION_TYPE_RALLY,
}


def _wire(seq: int, it: MissionItem, mtype: int) -> M.MAVLink_mission_item_int_message:
    return M.MAVLink_mission_item_int_message(
        0,
        0,
        seq,
        it.frame,
        it.command,
        0,
        int(it.autocontinue),
        *it.params,
        degE7(it.lat_deg),
        degE7(it.lon_deg),
        it.alt_m,
        mtype,
    )


def wire_items(m: DroneMission) -> dict[str, list[M.MAVLink_mission_item_int_message]]:
    """The MISSION_ITEM_INTs of each mission type (seq set; targets filled on sending)."""
    items = list(m.items)
    if m.autopilot == "ardupilot":  # row 0 is home on ArduPilot
        items.insert(
            0,
            MissionItem(
                M.MAV_CMD_NAV_WAYPOINT,
                M.MAV_FRAME_GLOBAL,
                lat_deg=m.home[0],
                lon_deg=m.home[1],
                alt_m=m.home[2],
            ),
        )
    fence = []
    for poly in m.fence:
        cmd = (
            M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            if poly.inclusion
            else M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        )
        for lat, lon in poly.vertices:
            fence.append(
                MissionItem(cmd, M.MAV_FRAME_GLOBAL, (float(len(poly.vertices)), 0, 0, 0), lat, lon, 0.0)
            )
    rally = [
        MissionItem(M.MAV_CMD_NAV_RALLY_POINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, (0, 0, 0, 0), lat, lon, alt)
        for lat, lon, alt in m.rally
    ]
    return {
        "mission": [_wire(i, it, TYPES["mission"]) for i, it in enumerate(items)],
        "fence": [_wire(i, it, TYPES["fence"]) for i, it in enumerate(fence)],
        "rally": [_wire(i, it, TYPES["rally"]) for i, it in enumerate(rally)],
    }


@dataclass(frozen=True)
class UploadReport:
    """What an upload sent (items per mission type) and whether each came back as sent."""

    counts: dict[str, int]
    verified: bool


class MissionLink:
    """A pymavlink connection to one vehicle, as a ground station (system 255)."""

    def __init__(self, conn: str, timeout_s: float = 5.0, source_system: int = 255) -> None:
        self.where = conn
        self.timeout_s = timeout_s
        self.guard_heard = False  # a pump guard's NAMED_VALUE_FLOAT CDG_* was received
        try:
            self.conn = connect(conn, source_system=source_system, source_component=190, autoreconnect=False)
        except (OSError, ValueError) as exc:
            raise LinkError(f"--vehicle = {conn!r}: unreachable ({exc})") from None
        hb = self.recv("HEARTBEAT", cond=lambda m: m.type != M.MAV_TYPE_GCS)
        if hb is None:
            self.close()
            raise LinkError(f"--vehicle = {conn!r}: unreachable (no HEARTBEAT in {timeout_s:g} s)")
        self.system = hb.get_srcSystem()
        self.autopilot = hb.autopilot
        self.mav = self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def recv(self, types: str | list[str], timeout_s: float | None = None, cond=None):
        """The next message of ``types`` that passes ``cond``; None after the timeout. A pump
        guard's report heard on the way sets `guard_heard`."""
        end = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        types = [types] if isinstance(types, str) else types
        while (left := end - time.monotonic()) > 0:
            m = self.conn.recv_match(
                type=[*types, "NAMED_VALUE_FLOAT"], blocking=True, timeout=min(left, 0.25)
            )
            if m is not None and m.get_type() == "NAMED_VALUE_FLOAT" and m.name.startswith("CDG_"):
                self.guard_heard = True
            if m is not None and m.get_type() in types and (cond is None or cond(m)):
                return m
        return None

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, cmd: int, *params: float, timeout_s: float | None = None) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.system, 0, cmd, 0, *p)
        ack = self.recv("COMMAND_ACK", timeout_s, cond=lambda m: m.command == cmd)
        return None if ack is None else ack.result

    def param(self, name: str) -> float:
        """A parameter's value (PARAM_REQUEST_READ -> PARAM_VALUE); LinkError when unanswered."""
        for _attempt in range(3):
            self.mav.param_request_read_send(self.system, 0, name.encode(), -1)
            m = self.recv("PARAM_VALUE", cond=lambda m: m.param_id == name)
            if m is not None:
                return float(m.param_value)
        raise LinkError(f"{self.where}: parameter {name} not answered")

    def params(self, names: tuple[str, ...]) -> dict[str, float]:
        """Several parameters, asked for at once (one round trip); LinkError when unanswered."""
        got: dict[str, float] = {}
        for _attempt in range(3):
            for n in names:
                if n not in got:
                    self.mav.param_request_read_send(self.system, 0, n.encode(), -1)
            while len(got) < len(names):
                m = self.recv("PARAM_VALUE", cond=lambda m: m.param_id in names)
                if m is None:
                    break
                got[m.param_id] = float(m.param_value)
            if len(got) == len(names):
                return got
        missing = ", ".join(n for n in names if n not in got)
        raise LinkError(f"{self.where}: parameter {missing} not answered")

    def count(self, mtype: int) -> int:
        """How many items of a mission type the vehicle holds (MISSION_REQUEST_LIST)."""
        for _attempt in range(3):
            self.mav.mission_request_list_send(self.system, 0, mtype)
            c = self.recv("MISSION_COUNT", cond=lambda m: getattr(m, "mission_type", 0) == mtype)
            if c is not None:
                self.mav.mission_ack_send(self.system, 0, M.MAV_MISSION_ACCEPTED, mtype)
                return int(c.count)
        raise LinkError(f"{self.where}: no MISSION_COUNT")

    def set_param(self, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32) -> float:
        """PARAM_SET, then the value the vehicle answers (PARAM_VALUE); LinkError when silent."""
        for _attempt in range(3):
            self.mav.param_set_send(self.system, 0, name.encode(), float(value), ptype)
            m = self.recv("PARAM_VALUE", cond=lambda m: m.param_id == name)
            if m is not None:
                return float(m.param_value)
        raise LinkError(f"{self.where}: parameter {name} not answered")

    def upload(self, items: list, mtype: int) -> None:
        """One mission type's upload; LinkError on a NAK or a silent vehicle."""
        name = {v: k for k, v in TYPES.items()}[mtype]
        for _attempt in range(3):
            self.mav.mission_count_send(self.system, 0, len(items), mtype)
            while True:
                m = self.recv(
                    ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                    cond=lambda m: getattr(m, "mission_type", 0) == mtype,
                )
                if m is None:
                    break  # silent: send the count again
                if m.get_type() == "MISSION_ACK":
                    if m.type != M.MAV_MISSION_ACCEPTED:
                        what = M.enums["MAV_MISSION_RESULT"][m.type].name
                        raise LinkError(f"{self.where}: {name} upload refused: {what}")
                    return
                if not 0 <= m.seq < len(items):
                    raise LinkError(
                        f"{self.where}: {name} upload: vehicle asked for item {m.seq} of {len(items)}"
                    )
                it = items[m.seq]
                it.target_system, it.target_component = self.system, 0
                self.mav.send(it)
        raise LinkError(f"{self.where}: {name} upload: no answer from the vehicle")

    def download(self, mtype: int) -> list:
        name = {v: k for k, v in TYPES.items()}[mtype]
        self.mav.mission_request_list_send(self.system, 0, mtype)
        c = self.recv("MISSION_COUNT", cond=lambda m: getattr(m, "mission_type", 0) == mtype)
        if c is None:
            raise LinkError(f"{self.where}: {name} download: no MISSION_COUNT")
        out = []
        for seq in range(c.count):
            for _attempt in range(3):
                self.mav.mission_request_int_send(self.system, 0, seq, mtype)
                m = self.recv(
                    "MISSION_ITEM_INT", cond=lambda m, s=seq: m.seq == s and m.mission_type == mtype
                )
                if m is not None:
                    break
            else:
                raise LinkError(f"{self.where}: {name} download: no item {seq}")
            out.append(m)
        self.mav.mission_ack_send(self.system, 0, M.MAV_MISSION_ACCEPTED, mtype)
        return out


def check_servo_ranges(link: MissionLink, m: DroneMission) -> None:
    """ArduPilot: every DO_SET_SERVO PWM within its output's SERVOn_MIN..SERVOn_MAX, and a plan
    that starts with DO_SET_SERVO (cropduster's pump off) starting at SERVOn_MIN: a plan made
    for another PWM range would spray the wrong rates, or spray when it means off."""
    from cropduster.missionfiles.items import MissionFileError

    ranges: dict[int, tuple[float, float]] = {}
    for i, it in enumerate(m.items, start=1):
        if it.command != M.MAV_CMD_DO_SET_SERVO:
            continue
        ch = int(it.params[0])
        if ch not in ranges:
            ranges[ch] = (link.param(f"SERVO{ch}_MIN"), link.param(f"SERVO{ch}_MAX"))
        lo, hi = ranges[ch]
        pwm = it.params[1]
        where = f"item {i} (DO_SET_SERVO {ch})"
        if not lo <= pwm <= hi:
            raise MissionFileError(
                m.source or "mission",
                where,
                pwm,
                f"outside the vehicle's SERVO{ch}_MIN..MAX = {lo:g}..{hi:g}",
            )
        if i == 1 and pwm != lo:
            raise MissionFileError(
                m.source or "mission",
                where,
                pwm,
                f"the pump-off PWM is not the vehicle's SERVO{ch}_MIN = {lo:g} "
                "(set [plan] pwm_off / pwm_full to the vehicle's range)",
            )


def upload_mission(link: MissionLink, m: DroneMission) -> UploadReport:
    """Check the items against the fence (and, on ArduPilot, the servo PWMs against the
    vehicle's ranges), upload fence, rally and mission, download each back and compare item
    by item (LinkError naming the first difference)."""
    m.check_inside_fence()
    if link.autopilot != M.MAV_AUTOPILOT_PX4:
        check_servo_ranges(link, m)
    wired = wire_items(m)
    ardupilot = link.autopilot != M.MAV_AUTOPILOT_PX4
    counts = {}
    for name in ("fence", "rally", "mission"):
        items = wired[name]
        link.upload(items, TYPES[name])
        back = link.download(TYPES[name])
        if len(back) != len(items):
            raise LinkError(f"{link.where}: {name} verify: {len(back)} items back, {len(items)} sent")
        skip = 1 if name == "mission" and m.autopilot == "ardupilot" else 0  # home is the vehicle's
        for a, b in zip(items[skip:], back[skip:], strict=True):
            # ArduPilot keeps DO items with frame 0, NaN params as 0 and no autocontinue on
            # fence and rally items (docs/autopilot-notes.md#what-arducopter-keeps-of-a-mission-item)
            d = difference(a, b, ardupilot, autocontinue=name == "mission")
            if d is not None:
                raise LinkError(f"{link.where}: {name} verify: {d}")
        counts[name] = len(items)
    if ardupilot and m.fence:
        set_fence_params(link, m)
    if ardupilot:
        set_dose_speed(link, m)
    return UploadReport(counts, True)


GUARD_REPORT_S = 1.2  # how long to listen for a guard's once-a-second report


def set_dose_speed(link: MissionLink, m: DroneMission) -> None:
    """The pump guard's CDG_DOSE_SPD for the mission: its reference speed when it doses per
    metre (LinkError without a guard: its PWMs would then be a dose over time), else 0 on a
    vehicle whose guard reports (so a speed left by an earlier sortie scales nothing)."""
    speed = float(m.dose_speed_m_s)
    if speed <= 0:
        if not link.guard_heard:  # the guard reports once a second
            link.recv("NAMED_VALUE_FLOAT", GUARD_REPORT_S, lambda msg: msg.name.startswith("CDG_"))
        if not link.guard_heard:
            return
    try:
        got = link.set_param(DOSE_SPEED_PARAM, speed)
    except LinkError:
        if speed <= 0:
            return  # a guard without the parameter (an older script) scales nothing
        raise LinkError(
            f"{link.where}: the plan doses per metre, and the vehicle has no pump guard to scale "
            f"it ({DOSE_SPEED_PARAM} not answered): run `cropduster prepare` first"
        ) from None
    if abs(got - speed) > 1e-4 * max(1.0, speed):
        raise LinkError(f"{link.where}: {DOSE_SPEED_PARAM} = {got:g} after setting it to {speed:g}")


def _ekf_ready(m) -> bool:
    return (m.flags & EKF_OK) == EKF_OK and not m.flags & 0x480


def ack_text(result: int | None) -> str:
    """A command's answer for an error: its MAV_RESULT by name, or that no COMMAND_ACK came."""
    return "no COMMAND_ACK" if result is None else result_name(result)


def start_mission(link: MissionLink, ready_timeout_s: float = 60.0, require_fence: bool = True) -> None:
    """Fly the uploaded mission: enable its fence (ArduPilot; confirmed by reading FENCE_* back,
    refused without a fence unless ``require_fence`` is False), wait for the position estimate,
    GUIDED, arm, AUTO, then MISSION_START (ArduCopter waits for it on the ground). LinkError
    on refusal."""
    n = link.count(TYPES["mission"])
    if n < 2:
        raise LinkError(f"{link.where}: no mission on the vehicle ({n} items): upload one first")
    px4 = link.autopilot == M.MAV_AUTOPILOT_PX4
    if not px4:
        vertices = link.count(TYPES["fence"])
        if vertices:
            enable_fence(link)
        elif require_fence:
            raise LinkError(
                f"{link.where}: no fence on the vehicle: upload a .plan with its fence "
                "(or start with --no-fence)"
            )
    if not px4:
        link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 2e5)
        end = time.monotonic() + ready_timeout_s
        while link.recv("EKF_STATUS_REPORT", max(end - time.monotonic(), 0.01), _ekf_ready) is None:
            if time.monotonic() >= end:
                raise LinkError(f"{link.where}: position estimate not ready in {ready_timeout_s:g} s")
        if link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED) != 0:
            raise LinkError(f"{link.where}: GUIDED refused")
    end = time.monotonic() + ready_timeout_s
    while (r := link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)) != M.MAV_RESULT_ACCEPTED:
        if time.monotonic() >= end:
            raise LinkError(f"{link.where}: arming refused: {ack_text(r)}")
        time.sleep(0.5)  # PreArm checks still failing: retry
    if not px4 and link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, AUTO) != 0:
        raise LinkError(f"{link.where}: AUTO refused")
    r = link.command(M.MAV_CMD_MISSION_START, 0, 0)
    if r != M.MAV_RESULT_ACCEPTED:
        raise LinkError(f"{link.where}: MISSION_START refused: {ack_text(r)}")
