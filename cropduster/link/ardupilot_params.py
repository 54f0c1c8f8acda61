"""The parameters an ArduPilot link sets or checks at prepare: AC_Sprayer's configuration, and the
GCS failsafe the mission asks for (vehicles.link_loss_action), with the vehicle's own values kept
to put back at the end of a flight. Every PARAM_SET is confirmed by the PARAM_VALUE of its name."""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

from cropduster.errors import LinkError
from cropduster.link.codec import mavlink as M
from cropduster.link.vehicle import LINK_LOSS_ACTIONS, LinkConfig

log = logging.getLogger(__name__)

SPRAYER_PUMP = 22  # SERVOn_FUNCTION SprayerPump: the output AC_Sprayer drives
MIN_FAILSAFE_WALL_S = 1.5  # FS_GCS_TIMEOUT is at least this much wall time (x speedup)
FAILSAFE_PARAMS = ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT")
SERVO_PUMP_CAVEAT = (
    "pump_method 'servo': a two-way link cut does not stop the pump (ArduCopter "
    "holds a DO_SET_SERVO output through the GCS failsafe and disarm; 'sprayer' "
    "stops it; docs/reference.md#link-loss)"
)


# a parameter's echo is waited for at least this long in wall seconds, whatever the speedup: the
# vehicle answers a batch of PARAM_SETs (the guard's, cropduster.onboard.prepare) at its host's
# pace, which a speedup does not scale (a loaded machine at 25x left one unanswered in 3 x 0.06 s)
PARAM_REPLY_FLOOR_S = 1.0


class ParamExchange:
    """PARAM_REQUEST_READ and PARAM_SET over ArduPilotLink's wire (a mixin: the link sends and
    hands each received message to its waiters)."""

    cfg: LinkConfig
    target_system: int | None
    target_component: int

    if TYPE_CHECKING:

        def send(self, msg: Any) -> None:
            """Provided by ArduPilotLink (declared here for the type checker only)."""

        async def wait_message(
            self, pred: Callable[[Any], bool], timeout_s: float, floor_s: float = 0.0
        ) -> Any:
            """Provided by ArduPilotLink (declared here for the type checker only)."""

    async def get_param(self, name: str) -> float:
        """A parameter's value, asked by name and matched by name (PARAM_VALUEs come unasked)."""
        for _ in range(self.cfg.command_attempts):
            self.send(
                M.MAVLink_param_request_read_message(
                    self.target_system, self.target_component, name.encode(), -1
                )
            )
            m = await self.wait_message(
                lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
                self.cfg.command_timeout_s,
                PARAM_REPLY_FLOOR_S,
            )
            if m is not None:
                return float(m.param_value)
        raise LinkError(f"vehicle {self.target_system}: parameter {name} not answered")

    async def set_param(self, name: str, value: float) -> None:
        """PARAM_SET, confirmed by the echoed PARAM_VALUE of that name (an unknown name gets none)."""
        for _ in range(self.cfg.command_attempts):
            self.send(
                M.MAVLink_param_set_message(
                    self.target_system,
                    self.target_component,
                    name.encode(),
                    float(value),
                    M.MAV_PARAM_TYPE_REAL32,
                )
            )
            m = await self.wait_message(
                lambda m: (
                    m.get_type() == "PARAM_VALUE"
                    and m.param_id == name
                    and math.isclose(m.param_value, value, rel_tol=1e-6, abs_tol=1e-6)
                ),
                self.cfg.command_timeout_s,
                PARAM_REPLY_FLOOR_S,
            )
            if m is not None:
                return
        raise LinkError(
            f"vehicle {self.target_system}: PARAM_SET {name} = {value!r} not confirmed (unknown parameter?)"
        )


class ParamPeer(Protocol):
    """What the preparation needs of a link (cropduster/link/ardupilot.py's ArduPilotLink)."""

    cfg: LinkConfig
    target_system: int | None

    async def get_param(self, name: str) -> float: ...
    async def set_param(self, name: str, value: float) -> None: ...
    def event(self, text: str) -> None: ...


async def pump_range(link: ParamPeer, n: int) -> tuple[int, int]:
    """Output ``n``'s SERVOn_MIN and SERVOn_MAX (µs), a usable PWM range, and the link's pump
    calibration checked against it: the off PWM (MIN, what the pump guard holds) must give no
    flow and the table's PWMs must lie within the range; else a LinkError naming them."""
    who = f"vehicle {link.target_system}: SERVO{n}"
    lo, hi = await link.get_param(f"SERVO{n}_MIN"), await link.get_param(f"SERVO{n}_MAX")
    if not (math.isfinite(lo) and math.isfinite(hi) and 500 <= lo < hi <= 2500):
        raise LinkError(f"{who}_MIN/MAX = {lo:g}/{hi:g}: not a usable PWM range")
    cal = link.cfg.pump_calibration
    if cal is not None:
        if float(cal.flow_l_min(lo)) > 0.0:
            raise LinkError(
                f"{who}_MIN = {lo:g} us gives {float(cal.flow_l_min(lo)):g} L/min by "
                "vehicles.flow_calibration: the off PWM must give no flow"
            )
        if cal.pwm_us[-1] > hi:
            raise LinkError(
                f"{who}_MAX = {hi:g} us is below vehicles.flow_calibration's highest PWM "
                f"{cal.pwm_us[-1]:g} us: the pump cannot reach the table's top flow"
            )
    return int(lo), int(hi)


async def prepare_sprayer(link: ParamPeer, n: int) -> None:
    """AC_Sprayer drives output ``n`` at the planner's rate: SPRAY_ENABLE 1 and SERVOn_FUNCTION
    22 are the vehicle's configuration (checked); SPRAY_PUMP_RATE 0 is set, so the pump is
    SPRAY_PUMP_MIN % of full flow while the copter moves faster than SPRAY_SPEED_MIN."""
    who = f"vehicle {link.target_system}: pump_method 'sprayer'"
    if await link.get_param("SPRAY_ENABLE") != 1:
        raise LinkError(f"{who} needs SPRAY_ENABLE = 1 on the vehicle")
    fn = await link.get_param(f"SERVO{n}_FUNCTION")
    if fn != SPRAYER_PUMP:
        raise LinkError(
            f"{who} needs SERVO{n}_FUNCTION = {SPRAYER_PUMP} (SprayerPump) on "
            f"the pump output (vehicles.pump_servo = {n}), not {fn:g}"
        )
    speed_min = await link.get_param("SPRAY_SPEED_MIN")
    if speed_min <= 0:
        raise LinkError(
            f"{who}: SPRAY_SPEED_MIN = {speed_min:g} cm/s would let the pump run "
            "in a hover; the sprayer must stop when the copter stops (> 0)"
        )
    await link.set_param("SPRAY_PUMP_RATE", 0.0)
    link.event(f"sprayer: pump on output {n}, off below {speed_min:g} cm/s")


def failsafe_timeout_s(cfg: LinkConfig) -> float:
    """FS_GCS_TIMEOUT for the mission's gcs_failsafe_timeout_s: at least MIN_FAILSAFE_WALL_S of
    wall time at the speedup (our heartbeats keep wall time, so at a speedup a busy planner's
    stall of a second would trip a short timeout in a healthy link; measured: the demo at 10x
    on a loaded machine), and at most 120 s."""
    return min(max(float(cfg.gcs_failsafe_timeout_s), MIN_FAILSAFE_WALL_S * cfg.speedup), 120.0)


def servo_pump_caveat(cfg: LinkConfig) -> str | None:
    """The caveat of a DO_SET_SERVO pump under a GCS failsafe
    (docs/autopilot-notes.md#pump-through-failsafes), or None where nobody can act on it:
    another pump method, no failsafe set, or a vehicle flown faster than real time (a simulated
    one: SITL or the emulator; the service refuses a speedup the vehicle's clock contradicts)."""
    if cfg.spray_method != "servo" or LINK_LOSS_ACTIONS[cfg.link_loss_action] is None:
        return None
    return SERVO_PUMP_CAVEAT if cfg.speedup == 1.0 else None


@functools.cache
def warn_once(text: str) -> None:
    """Log ``text`` as a warning the first time only (one line per run, not one per drone)."""
    log.warning("%s", text)


class GcsFailsafe:
    """The GCS failsafe of one vehicle: set from the mission at prepare (and again after a
    refill), the vehicle's own FS_GCS_* values put back at the end of each flight."""

    def __init__(self) -> None:
        self.saved: list[tuple[str, float]] = []  # the vehicle's own FS_GCS_* values

    async def set(self, link: ParamPeer) -> None:
        """FS_GCS_TIMEOUT and FS_GCS_ENABLE as the mission asks (nothing for 'off'); the
        vehicle's values are read first, once (a second prepare must not save the mission's)."""
        cfg = link.cfg
        action = LINK_LOSS_ACTIONS[cfg.link_loss_action]
        if action is None:
            return
        asked = float(cfg.gcs_failsafe_timeout_s)
        timeout = failsafe_timeout_s(cfg)
        if timeout != asked:
            link.event(
                f"FS_GCS_TIMEOUT {timeout:g} s, not {asked:g}: at least "
                f"{MIN_FAILSAFE_WALL_S:g} s of wall time at speedup {cfg.speedup:g}"
            )
        if not self.saved:
            self.saved = [(name, await link.get_param(name)) for name in FAILSAFE_PARAMS]
        await link.set_param("FS_GCS_TIMEOUT", timeout)
        await link.set_param("FS_GCS_ENABLE", float(action))
        caveat = servo_pump_caveat(cfg)
        if caveat is not None:
            warn_once(caveat)
        link.event(
            f"link loss: FS_GCS_ENABLE {action} ({cfg.link_loss_action}) after FS_GCS_TIMEOUT {timeout:g} s"
        )

    async def restore(self, link: ParamPeer) -> None:
        """The vehicle's own FS_GCS_* back (best effort: a vehicle that cannot hear us keeps the
        mission's failsafe, which is the safe side)."""
        saved, self.saved = self.saved, []
        try:
            for name, value in reversed(saved):
                await link.set_param(name, value)
        except LinkError as exc:
            link.event(f"GCS failsafe not restored: {exc}")
            log.warning("%s", exc)
