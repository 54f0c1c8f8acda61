"""The team at the field: before any drone arms, each vehicle's position and home must lie within
vehicles.max_start_distance_m of the field (a wrong field.origin or a vehicle elsewhere would fly
the field's targets across country: a flyaway); in flight, a drone that strays that far is told
to hold, then to RTL, and the intervention is logged."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from shapely.geometry import Point

from cropduster.config import Mission
from cropduster.errors import ConfigError
from cropduster.link.vehicle import Setpoint
from cropduster.service.drone import Drone

__all__ = ["AtField"]


class AtField:
    """The start distance rule of one mission's field (docs/reference.md, vehicles keys)."""

    def __init__(self, mission: Mission) -> None:
        self.polygon = mission.field.polygon
        self.max_m = float(mission.vehicles.max_start_distance_m)
        self.origin = mission.field.origin

    def distance_m(self, x_m: float, y_m: float) -> float:
        """Metres from the local point to the field (0 inside it)."""
        return float(self.polygon.distance(Point(x_m, y_m)))

    def check_start(self, drones: Sequence[Drone]) -> None:
        """ConfigError naming the first vehicle whose position or home is farther from the field
        than vehicles.max_start_distance_m (or whose position is unknown), before any arms."""
        for d in drones:
            s = d.link.state
            if s.x_m is None or s.y_m is None:
                raise ConfigError(
                    f"vehicle {d.index + 1}", "no position", "cannot check it is at the field: not flown"
                )
            places = [("position", (s.x_m, s.y_m))]
            home = d.link.home_m()
            if home is not None:
                places.append(("home", home))
            for what, (x, y) in places:
                dist = self.distance_m(x, y)
                if dist > self.max_m:
                    raise ConfigError(
                        f"vehicle {d.index + 1} {what}",
                        f"{dist:.0f} m from the field",
                        f"beyond vehicles.max_start_distance_m = {self.max_m:g} m: is field.origin "
                        f"{self._origin_text()} where the field is, and the vehicle at the field?",
                    )

    def _origin_text(self) -> str:
        """field.origin as the mission gives it, for the refusal."""
        o = self.origin
        return "(unset)" if o is None else f"({o.lat_deg:.6f}, {o.lon_deg:.6f})"

    def strays(self, drones: Sequence[Drone]) -> list[dict[str, Any]]:
        """Drones flying under our control farther from the field than the start distance: each
        told to hold, then to RTL (pump off first), and an intervention for each."""
        out = []
        for d in drones:
            s = d.link.state
            if not (d.ready and d.link.flying and not d.busy) or s.x_m is None or s.y_m is None:
                continue
            dist = self.distance_m(s.x_m, s.y_m)
            if dist > self.max_m:
                what = (
                    f"{dist:.0f} m from the field, beyond vehicles.max_start_distance_m = "
                    f"{self.max_m:g} m: hold, then RTL"
                )
                d.note(what)
                d.set_rate(0.0)
                d.start(_hold_then_rtl(d), "stray")
                out.append({"rule": "too_far", "vehicle": d.index, "detail": what})
        return out


async def _hold_then_rtl(d: Drone) -> None:
    """Hold where the drone is, then RTL (the pump off first: VehicleLink.finish)."""
    s = d.link.state
    if s.x_m is not None and s.y_m is not None and s.alt_m is not None:
        await d.link.hold(Setpoint(float(s.x_m), float(s.y_m), float(s.alt_m)))
    await d.link.finish("rtl")
