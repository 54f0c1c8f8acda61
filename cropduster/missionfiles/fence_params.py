"""The ArduPilot fence parameters of an uploaded mission: `upload` sets FENCE_ACTION,
FENCE_MARGIN and FENCE_TYPE from the mission file, `start-mission` sets FENCE_ENABLE and
confirms all four by reading them back (docs/autopilot-notes.md#fence).

FENCE_TYPE is the altitude and polygon fences (1 + 4): ArduCopter's default 7 adds a 150 m
circle around home, which a larger field's plan breaches (measured on 4.7 SITL: "Circle fence
breached" 150 m out, then RTL). DO_FENCE_ENABLE is not used: 4.7 accepts it but FENCE_ENABLE
stays 0, so it cannot be confirmed by reading back."""

from __future__ import annotations

from typing import Protocol

from cropduster.errors import LinkError
from cropduster.link.codec import mavlink as M
from cropduster.missionfiles.items import DroneMission


class ParamLink(Protocol):
    """What the fence set-up needs of a mission link (cropduster.missionfiles.upload.MissionLink)."""

    where: str

    def set_param(self, name: str, value: float, ptype: int) -> float:
        """Set a parameter and return the value the vehicle confirms."""
        ...

    def params(self, names: tuple[str, ...]) -> dict[str, float]:
        """Read parameters by name."""
        ...


__all__ = ["FENCE_TYPE_ALT_POLYGON", "set_fence_params", "enable_fence"]

FENCE_TYPE_ALT_POLYGON = 1 | 4  # AC_FENCE_TYPE_ALT_MAX | AC_FENCE_TYPE_POLYGON
INT8 = M.MAV_PARAM_TYPE_INT8


def _set(link: ParamLink, name: str, value: float, ptype: int) -> None:
    """Set one parameter; LinkError unless the vehicle answers with the value (float32)."""
    got = link.set_param(name, value, ptype)
    if abs(got - value) > 1e-4 * max(1.0, abs(value)):
        raise LinkError(f"{link.where}: {name} = {got:g} after setting it to {value:g}")


def set_fence_params(link: ParamLink, m: DroneMission) -> None:
    """FENCE_TYPE (altitude + polygon), FENCE_ACTION and FENCE_MARGIN of mission ``m``."""
    _set(link, "FENCE_TYPE", FENCE_TYPE_ALT_POLYGON, INT8)
    _set(link, "FENCE_ACTION", m.fence_action, INT8)
    _set(link, "FENCE_MARGIN", m.fence_margin_m, M.MAV_PARAM_TYPE_REAL32)


def enable_fence(link: ParamLink) -> dict[str, float]:
    """FENCE_ENABLE 1, then read FENCE_ENABLE, FENCE_TYPE, FENCE_ACTION and FENCE_MARGIN back:
    LinkError unless the fence is enabled, includes the polygon and has an action."""
    _set(link, "FENCE_ENABLE", 1, INT8)
    got = link.params(("FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "FENCE_MARGIN"))
    if got["FENCE_ENABLE"] != 1:
        raise LinkError(f"{link.where}: FENCE_ENABLE = {got['FENCE_ENABLE']:g}: the fence is off")
    if not int(got["FENCE_TYPE"]) & 4:
        raise LinkError(
            f"{link.where}: FENCE_TYPE = {got['FENCE_TYPE']:g}: the polygon fence is off "
            "(upload the .plan again)"
        )
    if int(got["FENCE_ACTION"]) == 0:
        raise LinkError(f"{link.where}: FENCE_ACTION = 0: a breach would only be reported")
    return got
