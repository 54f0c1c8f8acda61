"""Upload verification against a recording of real ArduCopter 4.7 SITL: what it sent and what
it downloaded back of the demo field's drone-1.plan (tests/data/arducopter-4.7-download.json).
The normalised comparison accepts ArduCopter's answer and still names a real difference."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from cropduster.errors import LinkError
from cropduster.link.codec import mavlink as M
from cropduster.missionfiles.items import DroneMission, FencePolygon, MissionItem
from cropduster.missionfiles.upload import TYPES, upload_mission
from cropduster.missionfiles.verify import difference, same_wire

DATA = Path(__file__).parents[1] / "data" / "arducopter-4.7-download.json"
REC = json.loads(DATA.read_text())


def _msg(row: list) -> M.MAVLink_mission_item_int_message:
    """A recorded row (fields in REC["fields"], null = NaN) as a MISSION_ITEM_INT."""
    d = dict(zip(REC["fields"], row, strict=True))
    p = [math.nan if d[f"param{k}"] is None else d[f"param{k}"] for k in range(1, 5)]
    return M.MAVLink_mission_item_int_message(
        0,
        0,
        d["seq"],
        d["frame"],
        d["command"],
        0,
        d["autocontinue"],
        *p,
        d["x"],
        d["y"],
        d["z"],
        d["mission_type"],
    )


def recorded(kind: str, which: str) -> list:
    return [_msg(r) for r in REC[kind][which]]


def test_the_recording_is_the_hard_case() -> None:
    # ArduCopter changed 194 of the 194 mission items after home (frame 2 -> 0 on the DO items
    # and RTL, NaN -> 0 in the NAV items' param4): a plain comparison fails on every one
    sent, got = recorded("mission", "sent"), recorded("mission", "got")
    assert len(sent) == len(got) == 195
    strict = [difference(a, b, ardupilot=False) for a, b in zip(sent[1:], got[1:], strict=True)]
    assert all(d is not None for d in strict)
    assert {d.field for d in strict} == {"frame", "param4"}
    assert got[0].x == got[0].y == 0  # home before the vehicle has one: not compared


@pytest.mark.parametrize("kind", ["mission", "fence", "rally"])
def test_arducopters_download_verifies(kind: str) -> None:
    sent, got = recorded(kind, "sent"), recorded(kind, "got")
    skip = 1 if kind == "mission" else 0
    for a, b in zip(sent[skip:], got[skip:], strict=True):
        assert difference(a, b, autocontinue=kind == "mission") is None, a.seq
        assert same_wire(a, b)


def _changed(msg, **kw):
    d = {
        f: getattr(msg, f)
        for f in (
            "seq",
            "frame",
            "command",
            "current",
            "autocontinue",
            "param1",
            "param2",
            "param3",
            "param4",
            "x",
            "y",
            "z",
            "mission_type",
        )
    }
    d.update(kw)
    return M.MAVLink_mission_item_int_message(0, 0, *d.values())


def _first(items, command):
    return next(i for i, m in enumerate(items) if m.command == command)


@pytest.mark.parametrize(
    ("command", "change", "field"),
    [
        (M.MAV_CMD_DO_SET_SERVO, {"param2": 1450.0}, "param2"),  # another PWM: another dose
        (M.MAV_CMD_DO_SET_SERVO, {"param1": 10.0}, "param1"),  # another output
        (M.MAV_CMD_DO_CHANGE_SPEED, {"param2": 2.5}, "param2"),
        (M.MAV_CMD_NAV_WAYPOINT, {"x": None}, "x"),  # 1e-7 degrees (1.1 cm) north
        (M.MAV_CMD_NAV_WAYPOINT, {"z": 14.0}, "z"),
        (M.MAV_CMD_NAV_WAYPOINT, {"frame": M.MAV_FRAME_GLOBAL}, "frame"),  # AMSL, not relative
        (M.MAV_CMD_NAV_WAYPOINT, {"param1": 3.0}, "param1"),  # another hold
        (M.MAV_CMD_NAV_WAYPOINT, {"command": M.MAV_CMD_NAV_LOITER_UNLIM}, "command"),
        (M.MAV_CMD_NAV_WAYPOINT, {"autocontinue": 0}, "autocontinue"),
    ],
)
def test_a_real_difference_still_fails_naming_item_and_field(command, change, field) -> None:
    sent, got = recorded("mission", "sent"), recorded("mission", "got")
    k = _first(sent[1:], command) + 1
    if change.get("x", 0) is None:
        change = {"x": got[k].x + 1}
    bad = _changed(got[k], **change)
    d = difference(sent[k], bad)
    assert d is not None and (d.seq, d.field) == (k, field), d
    assert f"item {k} (" in str(d) and f" {field}: sent " in str(d)


class RecordedVehicle:
    """A MissionLink stand-in that stores nothing and answers downloads with the recording
    (optionally one item altered): upload_mission's whole verification against it."""

    autopilot = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    where = "recorded"
    guard_heard = False  # the recording's vehicle runs no pump guard

    def __init__(self, alter: dict | None = None) -> None:
        self.alter = alter or {}
        self.params = {"SERVO9_MIN": 1000.0, "SERVO9_MAX": 2000.0}

    def recv(self, types, timeout_s=None, cond=None):
        return None  # nothing but the answers below ever comes

    def param(self, name: str) -> float:
        return self.params[name]

    def set_param(self, name: str, value: float, ptype: int = 0) -> float:
        self.params[name] = value
        return value

    def upload(self, items: list, mtype: int) -> None:
        pass

    def download(self, mtype: int) -> list:
        kind = {v: k for k, v in TYPES.items()}[mtype]
        got = recorded(kind, "got")
        for seq, change in self.alter.get(kind, {}).items():
            got[seq] = _changed(got[seq], **change)
        return got


def recorded_mission() -> DroneMission:
    """The recorded upload as a DroneMission (items after home, fence polygons, rally)."""
    sent = recorded("mission", "sent")
    items = [
        MissionItem(
            m.command,
            m.frame,
            (m.param1, m.param2, m.param3, m.param4),
            m.x / 1e7,
            m.y / 1e7,
            m.z,
            bool(m.autocontinue),
        )
        for m in sent[1:]
    ]
    polys, cur = [], []
    for m in recorded("fence", "sent"):
        cur.append((m.x / 1e7, m.y / 1e7))
        if len(cur) == int(m.param1):
            polys.append(FencePolygon(tuple(cur), m.command == 5001))
            cur = []
    rally = [(m.x / 1e7, m.y / 1e7, m.z) for m in recorded("rally", "sent")]
    return DroneMission((sent[0].x / 1e7, sent[0].y / 1e7, sent[0].z), items, polys, rally)


def test_upload_mission_accepts_arducopters_download_and_sets_the_fence_params() -> None:
    v = RecordedVehicle()
    rep = upload_mission(v, recorded_mission())
    assert rep.verified and rep.counts == {"fence": 8, "rally": 1, "mission": 195}
    assert (v.params["FENCE_TYPE"], v.params["FENCE_ACTION"]) == (5, 1)  # altitude + polygon, RTL
    assert v.params["FENCE_MARGIN"] == 2.0


def test_upload_mission_names_the_item_and_field_that_came_back_wrong() -> None:
    v = RecordedVehicle({"mission": {40: {"param2": 1234.0}}})
    with pytest.raises(LinkError) as exc:
        upload_mission(v, recorded_mission())
    msg = str(exc.value)
    assert msg.startswith("recorded: mission verify: item 40 (") and "param2: sent" in msg, msg
    assert "got 1234" in msg
    v = RecordedVehicle({"fence": {2: {"y": recorded("fence", "got")[2].y - 7}}})
    with pytest.raises(LinkError, match=r"fence verify: item 2 \(NAV_FENCE_POLYGON_VERTEX_INCLUSION\) y"):
        upload_mission(v, recorded_mission())
