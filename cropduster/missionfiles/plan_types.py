"""The plan's data: a sortie (one tankful as AUTO flies it), a drone's flight of sorties and the
missions written from them, and a whole plan with its prediction (cropduster.missionfiles.planning
builds them, cropduster.missionfiles.prediction replays them)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import Polygon

from cropduster.config import Mission
from cropduster.missionfiles.items import DroneMission

__all__ = ["Sortie", "Flight", "Plan"]


@dataclass(frozen=True)
class Sortie:
    """One tankful: vertex times (s; the closed loop's clock, after planning from its own
    MISSION_START at `start_s` on the mission clock), positions (m, local), the spray level of
    each segment (0 = off .. levels = full rate); where it lands for a refill (None: RTL), and
    whether it takes off from the station, with the seconds queued for it before that landing."""

    t_s: np.ndarray
    xy_m: np.ndarray
    level: np.ndarray
    start_s: float = 0.0
    land_m: np.ndarray | None = None
    from_station: bool = False
    queue_s: float = 0.0

    @property
    def length_m(self) -> float:
        """The sortie's flown distance in metres."""
        return float(np.sum(np.linalg.norm(np.diff(self.xy_m, axis=0), axis=1)))


@dataclass
class Flight:
    """One drone's plan: its sorties (simplified), the missions written from them, and what
    the plan releases (model amount) by the quantised rates."""

    index: int
    start_m: np.ndarray
    sorties: list[Sortie]
    missions: list[DroneMission] = field(default_factory=list)
    released: float = 0.0
    safety_offs: int = 0
    raw_vertices: int = 0


@dataclass
class Plan:
    """A whole plan: flights, Voronoi cells (metres, of the goals at the first goal update),
    the closed loop's own truth amount at t_end, and the prediction (filled by `predict`)."""

    mission: Mission
    pattern: str
    flights: list[Flight]
    cells_m: tuple[Polygon, ...]
    closed_loop_amount_final: float
    closed_loop_sprayed: float
    levels: int
    prediction: dict[str, float] = field(default_factory=dict)
