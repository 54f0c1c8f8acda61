"""The MAVLink mission protocol (mission and fence): stored plans and per-client transfers.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(seq) ... MISSION_ITEM_INT -> MISSION_ACK.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST(_INT)(seq) -> MISSION_ITEM(_INT).
Items are stored as MISSION_ITEM_INT messages; item 0 of a mission (type 0) is home, as in ArduPilot.
They are stored as AP_Mission keeps them (measured on ArduCopter 4.7, docs/autopilot-notes.md
#what-arducopter-keeps-of-a-mission-item): a command without a location gets frame 0, a NaN
param 0, params float32; fence and rally items come back with autocontinue 0.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from cropduster.link.codec import mavlink
from cropduster_sim.consts import MavMessage

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
SUPPORTED_TYPES = (MISSION, FENCE, RALLY)
MAX_ITEMS = 700


class MissionItemInt(Protocol):
    """A stored item: MISSION_ITEM_INT's fields (pymavlink's message classes are untyped)."""

    target_system: int
    target_component: int
    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int


class ItemFactory(Protocol):
    """pymavlink's MISSION_ITEM_INT constructor, with its argument types."""

    def __call__(
        self,
        target_system: int,
        target_component: int,
        seq: int,
        frame: int,
        command: int,
        current: int,
        autocontinue: int,
        param1: float,
        param2: float,
        param3: float,
        param4: float,
        x: int,
        y: int,
        z: float,
        mission_type: int = 0,
    ) -> MissionItemInt: ...


Item: ItemFactory = mavlink.MAVLink_mission_item_int_message


def to_int_item(msg: MavMessage, mission_type: int) -> MissionItemInt:
    """Normalise MISSION_ITEM (float lat/lon) or MISSION_ITEM_INT into a MISSION_ITEM_INT."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM" and msg.frame in _GLOBAL_FRAMES:
        x, y = int(round(x * 1e7)), int(round(y * 1e7))
    else:
        x, y = int(round(x)), int(round(y))
    return Item(
        0,
        0,
        msg.seq,
        msg.frame,
        msg.command,
        msg.current,
        msg.autocontinue,
        msg.param1,
        msg.param2,
        msg.param3,
        msg.param4,
        x,
        y,
        msg.z,
        mission_type,
    )


_GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}


# commands that carry a place (AP_Mission stores a Location and keeps its frame)
_LOCATED = frozenset(
    {
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_LOITER_UNLIM,
        mavlink.MAV_CMD_NAV_LOITER_TURNS,
        mavlink.MAV_CMD_NAV_LOITER_TIME,
        mavlink.MAV_CMD_NAV_LAND,
        mavlink.MAV_CMD_NAV_TAKEOFF,
        mavlink.MAV_CMD_NAV_LOITER_TO_ALT,
        mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT,
        mavlink.MAV_CMD_NAV_PAYLOAD_PLACE,
        mavlink.MAV_CMD_DO_SET_HOME,
        mavlink.MAV_CMD_DO_LAND_START,
        mavlink.MAV_CMD_DO_SET_ROI,
        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
        mavlink.MAV_CMD_NAV_RALLY_POINT,
    }
)


def _f32(v: float) -> float:
    """A float32 value, NaN stored as 0 (AP_Mission packs params into float fields or ints)."""
    return 0.0 if math.isnan(v) else float(struct.unpack("<f", struct.pack("<f", v))[0])


def as_kept(item: MissionItemInt) -> MissionItemInt:
    """``item`` as ArduCopter 4.7 stores it (measured: DO items and RTL sent with frame 2 come
    back with frame 0, NaN params as 0; fence and rally items with autocontinue 0)."""
    frame = item.frame if item.command in _LOCATED else 0
    auto = item.autocontinue if item.mission_type == MISSION else 0
    return Item(
        0,
        0,
        item.seq,
        frame,
        item.command,
        0,
        auto,
        _f32(item.param1),
        _f32(item.param2),
        _f32(item.param3),
        _f32(item.param4),
        item.x,
        item.y,
        _f32(item.z),
        item.mission_type,
    )


def _bad_location(item: MissionItemInt) -> int:
    """MAV_MISSION_INVALID_PARAM5_X / PARAM6_Y for a global item with lat/lon out of range
    (0 when fine)."""
    if item.frame not in _GLOBAL_FRAMES:
        return 0
    if abs(item.x) > 900000000:
        return mavlink.MAV_MISSION_INVALID_PARAM5_X
    if abs(item.y) > 1800000000:
        return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    return 0


def to_float_item(item: MissionItemInt, target_system: int, target_component: int) -> object:
    """A stored item as the legacy MISSION_ITEM (for clients that ask with MISSION_REQUEST)."""
    x, y = (item.x / 1e7, item.y / 1e7) if item.frame in _GLOBAL_FRAMES else (item.x, item.y)
    return mavlink.MAVLink_mission_item_message(
        target_system,
        target_component,
        item.seq,
        item.frame,
        item.command,
        item.current,
        item.autocontinue,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        x,
        y,
        item.z,
        item.mission_type,
    )


@dataclass
class Upload:
    """An upload in progress on one client: the type, expected count, items so far, retry timer."""

    mission_type: int
    count: int
    items: list[MissionItemInt] = field(default_factory=list)
    last_t: float = 0.0
    retries: int = 0
    peer: tuple[int, int] = (255, 0)


class MissionTransfers:
    """Per-client protocol state. ``store`` maps mission_type -> list of items (shared per vehicle);
    ``on_stored(mission_type)`` is called after a complete upload or clear."""

    RETRIES = 8

    def __init__(
        self,
        store: dict[int, list[MissionItemInt]],
        on_stored: Callable[[int], None],
        home_item: Callable[[], MissionItemInt],
    ) -> None:
        self.store = store
        self.on_stored = on_stored
        self.home_item = home_item
        self.upload: Upload | None = None

    def handle(self, msg: MavMessage, send: Callable[[object], None], t: float) -> bool:
        """Handle one mission-protocol message; returns False if it is not one."""
        kind = msg.get_type()
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = getattr(msg, "mission_type", MISSION)
        if (
            kind
            in (
                "MISSION_COUNT",
                "MISSION_ITEM_INT",
                "MISSION_ITEM",
                "MISSION_REQUEST_LIST",
                "MISSION_REQUEST_INT",
                "MISSION_REQUEST",
                "MISSION_CLEAR_ALL",
            )
            and mtype not in SUPPORTED_TYPES
        ):
            send(self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype))
            return True
        if kind == "MISSION_COUNT":
            if msg.count > MAX_ITEMS:
                send(self._ack(peer, mavlink.MAV_MISSION_NO_SPACE, mtype))
                return True
            if msg.count == 0:
                self.store[mtype] = []
                self.upload = None
                self.on_stored(mtype)
                send(self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype))
                return True
            self.upload = Upload(mtype, msg.count, last_t=t, peer=peer)
            send(self._request(0))
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            up = self.upload
            if up is None or mtype != up.mission_type:
                send(self._ack(peer, mavlink.MAV_MISSION_DENIED, mtype))
                return True
            if msg.seq != len(up.items):  # duplicate or out of order: ask again for what we need
                if msg.seq > len(up.items):
                    send(self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype))
                else:
                    send(self._request(len(up.items)))
                return True
            item = to_int_item(msg, mtype)
            bad = _bad_location(item)
            if bad:  # AP_Mission's check_lat/check_lng: NAK, and the upload is abandoned
                self.upload = None
                send(self._ack(peer, bad, mtype))
                return True
            up.items.append(as_kept(item))
            up.last_t, up.retries = t, 0
            if len(up.items) == up.count:
                self.store[mtype] = up.items
                self.upload = None
                self.on_stored(mtype)
                send(self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype))
            else:
                send(self._request(len(up.items)))
        elif kind == "MISSION_REQUEST_LIST":
            send(mavlink.MAVLink_mission_count_message(peer[0], peer[1], len(self._items(mtype)), mtype))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self._items(mtype)
            if not 0 <= msg.seq < len(items):
                send(self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype))
                return True
            it = items[msg.seq]
            if kind == "MISSION_REQUEST":
                send(to_float_item(it, peer[0], peer[1]))
            else:
                send(
                    Item(
                        peer[0],
                        peer[1],
                        it.seq,
                        it.frame,
                        it.command,
                        it.current,
                        it.autocontinue,
                        it.param1,
                        it.param2,
                        it.param3,
                        it.param4,
                        it.x,
                        it.y,
                        it.z,
                        mtype,
                    )
                )
        elif kind == "MISSION_CLEAR_ALL":
            types = SUPPORTED_TYPES if mtype == mavlink.MAV_MISSION_TYPE_ALL else (mtype,)
            for ty in types:
                self.store[ty] = []
                self.on_stored(ty)
            self.upload = None
            send(self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype))
        elif kind == "MISSION_ACK":
            pass  # end of a download; nothing to keep
        else:
            return False
        return True

    def poll(self, t: float, retry_s: float, send: Callable[[object], None]) -> None:
        """Re-request the next item of a stalled upload; abandon it after RETRIES tries."""
        up = self.upload
        if up is None or t - up.last_t < retry_s:
            return
        up.retries += 1
        up.last_t = t
        if up.retries > self.RETRIES:
            self.upload = None
            send(self._ack(up.peer, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type))
            return
        send(self._request(len(up.items)))

    def _items(self, mtype: int) -> list[MissionItemInt]:
        items = list(self.store.get(mtype, []))
        if mtype == MISSION:
            home = self.home_item()
            items = [home] + items[1:] if items else [home]
        return items

    def _request(self, seq: int) -> object:
        up = self.upload
        if up is None:
            raise RuntimeError("MISSION_REQUEST_INT with no upload in progress")
        return mavlink.MAVLink_mission_request_int_message(up.peer[0], up.peer[1], seq, up.mission_type)

    @staticmethod
    def _ack(peer: tuple[int, int], result: int, mtype: int) -> object:
        return mavlink.MAVLink_mission_ack_message(peer[0], peer[1], result, mtype)
