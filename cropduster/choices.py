"""The named choices a mission key or a link option can take, defined once: `config` validates
mission keys against them and `link` acts on them. A StrEnum member equals its string, so TOML
values and CLI flags compare directly."""

from __future__ import annotations

from enum import StrEnum

__all__ = ["AtEnd", "Autopilot", "LinkLossAction", "PumpMethod", "values"]


class AtEnd(StrEnum):
    """`run.at_end`: how `cropduster fly` ends each flight."""

    RTL = "rtl"
    LAND = "land"


class Autopilot(StrEnum):
    """`plan.autopilot` and `fly --autopilot` (`AUTO`: detected from the HEARTBEAT, links only)."""

    AUTO = "auto"
    ARDUPILOT = "ardupilot"
    PX4 = "px4"


class LinkLossAction(StrEnum):
    """`vehicles.link_loss_action`: the vehicle's GCS failsafe (ArduPilot FS_GCS_ENABLE)."""

    LAND = "land"
    BRAKE = "brake"
    RTL = "rtl"
    OFF = "off"


class PumpMethod(StrEnum):
    """`vehicles.pump_method` / `plan.spray`: DO_SET_SERVO on the pump output, or AC_Sprayer."""

    SERVO = "servo"
    SPRAYER = "sprayer"


class DoseBasis(StrEnum):
    """`plan.dose`: each spray leg's PWM releases its amount over the leg's modelled time, or
    per metre of track (the pump guard scales it by ground speed in AUTO, CDG_DOSE_SPD)."""

    TIME = "time"
    METRE = "metre"


def values(choice: type[StrEnum], *, exclude: tuple[str, ...] = ()) -> tuple[str, ...]:
    """The choice's strings in definition order (for `validate.choice` and error messages)."""
    return tuple(m.value for m in choice if m.value not in exclude)
