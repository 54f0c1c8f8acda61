"""A finished run directory as the live map's states, for ``cropduster view``.

Reads decisions.jsonl (goals, events, interventions, the estimate summary), the vehicles'
``vehicle-<sysid>.tlog`` (positions, heading, mode, armed, pump by SERVO_OUTPUT_RAW, battery),
readings.csv, summary.json (speedup, sysids, the link events) and, when the demo left it, the
emulator's truth (emulator/truth.npz, its clock ``truth_offset_s`` ahead of the mission's). The
run directory keeps no estimate grid, so the heat map is the latest reading of each sensor
spread to its nearest cells; the as-applied coverage is built from the tlogs (cropduster.web.
coverage). ``state_at(t)`` and ``heat_at(t)`` are cheap lookups once loaded.
"""

from __future__ import annotations

import bisect
import csv
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from cropduster.web.coverage import AppliedCoverage
from cropduster.web.state import (
    DroneView,
    FieldView,
    Grid,
    HeatLayers,
    InterventionView,
    MapState,
    ReadingView,
    field_view,
    voronoi_polygons,
)
from cropduster.web.tracks import VehicleTrack, read_tlog, wall_at_mission_zero

__all__ = ["RunPlayback", "ESTIMATE_LABEL", "COVERAGE_EVERY"]

log = logging.getLogger(__name__)
ESTIMATE_LABEL = "latest readings (nearest sensor): the run directory keeps no estimate grid"
COVERAGE_EVERY = 5  # ticks between stored coverage grids (1 s of mission time on the demo)
MAX_LOG = 100  # interventions listed
SPRAY_NOTE = "spray "  # a link's note of each pump command: the pump column shows those


def _last(ts: np.ndarray, t: float) -> int:
    """Index of the last stamp at or before t (-1: none)."""
    return int(np.searchsorted(ts, t, side="right")) - 1


class RunPlayback:
    """Everything ``view`` shows of one run directory, loaded once."""

    def __init__(
        self,
        run_dir: str | Path,
        mission: Any,
        *,
        speed: float = 10.0,
        speedup: float | None = None,
        track_s: float = 30.0,
    ) -> None:
        self.dir = Path(run_dir)
        self.mission = mission
        self.speed = float(speed)
        self.track_s = float(track_s)
        self.field: FieldView = field_view(mission)
        summ = self.dir / "summary.json"
        self.summary: dict[str, Any] = json.loads(summ.read_text()) if summ.exists() else {}
        self.speedup = float(speedup or self.summary.get("speedup") or 1.0)
        self.decisions = [json.loads(line) for line in (self.dir / "decisions.jsonl").open() if line.strip()]
        if not self.decisions:
            raise ValueError(f"{self.dir}/decisions.jsonl: no decisions")
        self.ticks = np.array([d["t"] for d in self.decisions], dtype=float)
        self.period_s = float(np.median(np.diff(self.ticks))) if len(self.ticks) > 1 else 0.2
        self.tracks = self._tracks()
        self._grid_setup()
        self._readings()
        self._truth()
        self.log = self._interventions()
        self._tank_and_coverage()
        self._cells: dict[int, list[list[list[float]]]] = {}
        self._heat_cache: dict[tuple[int, int, int], HeatLayers] = {}

    # ---- loading ------------------------------------------------------------------------------
    def _tracks(self) -> list[VehicleTrack]:
        v = self.mission.vehicles
        sysids = [int(x["sysid"]) for x in self.summary.get("vehicles", []) if x.get("sysid")]
        if not sysids:
            sysids = sorted(int(p.stem.split("-")[1]) for p in self.dir.glob("vehicle-*.tlog"))
        tracks = [
            read_tlog(self.dir / f"vehicle-{s}.tlog", self.mission.field.origin, int(v.pump_servo))
            for s in sysids
        ]
        sp = np.array([d["setpoints_m"] for d in self.decisions], dtype=float)
        zeros = [
            wall_at_mission_zero(tr, self.ticks, sp[:, i], self.speedup)
            for i, tr in enumerate(tracks)
            if i < sp.shape[1]
        ]
        found = [z for z in zeros if z is not None]
        if found:
            self.wall_t0 = float(np.median(found))
        else:  # no setpoint in the tlogs: the links opened just before mission time 0
            self.wall_t0 = min(float(tr.heard_t[0]) for tr in tracks if len(tr.heard_t))
            log.warning("%s: no setpoint in the tlogs; mission time 0 taken at the first frame", self.dir)
        for tr in tracks:
            tr.to_mission(self.wall_t0, self.speedup)
        return tracks

    def _grid_setup(self) -> None:
        from shapely import contains_xy

        m = self.mission
        self.shape = (int(m.model.ny), int(m.model.nx))
        self.bounds = self.field.bounds
        xmin, ymin, xmax, ymax = self.bounds
        ny, nx = self.shape
        xc = xmin + (np.arange(nx) + 0.5) * (xmax - xmin) / nx
        yc = ymin + (np.arange(ny) + 0.5) * (ymax - ymin) / ny
        self.centres = np.stack(np.meshgrid(xc, yc), axis=-1).reshape(-1, 2)
        self.inside = contains_xy(m.field.polygon, self.centres[:, 0], self.centres[:, 1]).reshape(ny, nx)

    def _readings(self) -> None:
        cols: dict[str, list[Any]] = {k: [] for k in ("t", "sensor", "x", "y", "v", "ok", "why")}
        path = self.dir / "readings.csv"
        if path.exists():
            with path.open(newline="") as fh:
                for row in csv.DictReader(fh):
                    try:
                        vals = (
                            float(row["t_received_s"]),
                            float(row["x_m"]),
                            float(row["y_m"]),
                            float(row["value"]),
                        )
                    except (TypeError, ValueError):
                        continue  # a malformed datagram has no position to draw
                    cols["t"].append(vals[0])
                    cols["x"].append(vals[1])
                    cols["y"].append(vals[2])
                    cols["v"].append(vals[3])
                    cols["sensor"].append(row["sensor"])
                    cols["ok"].append(row["status"] == "accepted")
                    cols["why"].append(row["reason"] or "")
        order = np.argsort(np.array(cols["t"], dtype=float), kind="stable")
        self.r_t = np.array(cols["t"], dtype=float)[order]
        self.r_xy = np.array([cols["x"], cols["y"]], dtype=float).T.reshape(-1, 2)[order]
        self.r_v = np.array(cols["v"], dtype=float)[order]
        self.r_ok = np.array(cols["ok"], dtype=bool)[order]
        self.r_why = [cols["why"][i] for i in order]
        self.r_sensor = [cols["sensor"][i] for i in order]
        self.sensor_period_s = float(self.mission.sensors.period_s)

    def _truth(self) -> None:
        self.truth_t: np.ndarray | None = None
        path = self.dir / "emulator" / "truth.npz"
        if not path.exists() or "truth_offset_s" not in self.summary:
            return
        with np.load(path) as z:
            self.truth_t = np.asarray(z["t_s"], dtype=float) - float(self.summary["truth_offset_s"])
            self.truth_v = np.asarray(z["values"], dtype=float)

    def _interventions(self) -> list[InterventionView]:
        """Each intervention or event once, when it starts (a rule holding over many ticks is one
        entry), and the vehicles' link events of summary.json; oldest first."""
        out: list[InterventionView] = []
        active: set[tuple[str, int | None, str]] = set()
        for d in self.decisions:
            now: set[tuple[str, int | None, str]] = set()
            for iv in d.get("interventions", []):
                now.add((iv["rule"], iv.get("vehicle"), iv.get("detail", "")))
            for ev in d.get("events", []):
                now.add((ev["kind"], ev.get("vehicle"), ev.get("reason", "")))
            out += [InterventionView(float(d["t"]), r, v, det) for r, v, det in sorted(now - active, key=str)]
            active = now
        for v in self.summary.get("vehicles", []):
            for t, what in v.get("events", []):
                if str(what).startswith(SPRAY_NOTE):
                    continue
                out.append(InterventionView(float(t), "link", int(v.get("index", 0)), str(what)))
        out.sort(key=lambda iv: iv.t_s)
        return out

    def _tank_and_coverage(self) -> None:
        v, m = self.mission.vehicles, self.mission
        n = len(self.tracks)
        full = float(v.payload)
        use = float(v.spray_max_rate) * self.period_s / float(m.field.time_scale_s)
        refills = {
            int(x.get("index", 0)): sorted(float(t) for t, w in x.get("events", []) if "refilled" in w)
            for x in self.summary.get("vehicles", [])
        }
        self.tank = np.zeros((len(self.ticks), n))
        cov = AppliedCoverage(self.bounds, self.shape, float(v.footprint_radius_m), self.inside)
        self.coverage = [cov.copy_values()]
        self.coverage_sizer = cov
        left = np.full(n, full)
        done = [0] * n
        for k, t in enumerate(self.ticks):
            pos = np.full((n, 2), np.nan)
            frac = np.zeros(n)
            for i, tr in enumerate(self.tracks):
                j, s = _last(tr.pos_t, t), _last(tr.servo_t, t)
                if j >= 0:
                    pos[i] = tr.xy[j]
                frac[i] = tr.pump_fraction[s] if s >= 0 else 0.0
                r = refills.get(i, [])
                while done[i] < len(r) and r[done[i]] <= t:
                    left[i], done[i] = full, done[i] + 1
            left = np.maximum(left - frac * use, 0.0)
            self.tank[k] = left / full * 100.0 if full > 0 else 0.0
            cov.add(pos, frac.tolist(), self.period_s)
            if (k + 1) % COVERAGE_EVERY == 0:
                self.coverage.append(cov.copy_values().astype(np.float32))

    # ---- lookups ------------------------------------------------------------------------------
    @property
    def t_end_s(self) -> float:
        return float(self.ticks[-1])

    def meta(self) -> dict[str, Any]:
        lag = self.summary.get("lag_s", {})
        return {
            "run": str(self.dir),
            "field": self.field,
            "t_start_s": float(self.ticks[0]),
            "t_end_s": self.t_end_s,
            "speed": self.speed,
            "lag_p99_s": lag.get("p99"),
        }

    def tick_index(self, t: float) -> int:
        return max(_last(self.ticks, t), 0)

    def cells(self, k: int) -> list[list[list[float]]]:
        """The Voronoi cells of tick k's goals (computed once per goal set)."""
        goals = self.decisions[k]["goals_m"]
        key = hash(json.dumps(goals))
        if key not in self._cells:
            self._cells[key] = voronoi_polygons(np.array(goals, dtype=float), self.mission.field.polygon)
        return self._cells[key]

    def drone(self, i: int, t: float, k: int) -> DroneView:
        tr = self.tracks[i]
        j, h, s, b, a = (
            _last(tr.pos_t, t),
            _last(tr.hb_t, t),
            _last(tr.servo_t, t),
            _last(tr.battery_t, t),
            _last(tr.heard_t, t),
        )
        x = y = hdg = None
        track: list[list[float]] = []
        if j >= 0:
            x, y = (round(float(c), 3) for c in tr.xy[j])
            hdg = round(float(tr.heading_deg[j]), 1)
            j0 = _last(tr.pos_t, t - self.track_s) + 1
            step = max(1, (j - j0) // 30)
            track = np.round(tr.xy[j0:j:step], 2).tolist()
        frac = float(tr.pump_fraction[s]) if s >= 0 else 0.0
        cov = self.decisions[k].get("in_coverage", [])
        return DroneView(
            index=i,
            sysid=tr.sysid,
            x_m=x,
            y_m=y,
            heading_deg=hdg,
            mode=tr.modes[h] if h >= 0 else "-",
            armed=bool(tr.armed[h]) if h >= 0 else False,
            pump=frac > 0.005,
            pump_fraction=round(frac, 3),
            tank_pct=round(float(self.tank[k, i]), 1),
            battery_pct=float(tr.battery_pct[b]) if b >= 0 else None,
            link_age_s=round(t - float(tr.heard_t[a]), 3) if a >= 0 else None,
            track=track,
            in_coverage=bool(cov[i]) if i < len(cov) else False,
        )

    def _reading_window(self, t: float) -> tuple[int, int]:
        """The readings received in the sensor period ending at t (indices into the arrays)."""
        hi = int(np.searchsorted(self.r_t, t, side="right"))
        lo = int(np.searchsorted(self.r_t, t - self.sensor_period_s, side="right"))
        return lo, hi

    def state_at(self, t: float) -> MapState:
        t = float(min(max(t, self.ticks[0]), self.t_end_s))
        k = self.tick_index(t)
        rec = self.decisions[k]
        lo, hi = self._reading_window(t)
        readings = [
            ReadingView(
                round(float(self.r_xy[q, 0]), 2),
                round(float(self.r_xy[q, 1]), 2),
                round(float(self.r_v[q]), 4) if math.isfinite(self.r_v[q]) else 0.0,
                not bool(self.r_ok[q]),
                self.r_why[q],
            )
            for q in range(lo, hi)
        ]
        n_log = bisect.bisect_right([iv.t_s for iv in self.log], t)
        recent = self.log[max(0, n_log - MAX_LOG) : n_log][::-1]
        return MapState(
            t_s=round(t, 3),
            drones=[self.drone(i, t, k) for i in range(len(self.tracks))],
            goals=rec["goals_m"],
            cells=self.cells(k),
            readings=readings,
            interventions=recent,
            lag_s=None,
            estimate=rec.get("estimate", {}),
            t_end_s=self.t_end_s,
        )

    def heat_at(self, t: float) -> HeatLayers:
        """The grids at t: each sensor's latest accepted reading (over two sensor periods) to its
        nearest cells, the truth frame at or before t, the coverage of the last stored step."""
        from scipy.spatial import cKDTree

        t = float(min(max(t, self.ticks[0]), self.t_end_s))
        hi = int(np.searchsorted(self.r_t, t, side="right"))
        lo = int(np.searchsorted(self.r_t, t - 2 * self.sensor_period_s, side="right"))
        kc = min((self.tick_index(t) + 1) // COVERAGE_EVERY, len(self.coverage) - 1)
        kt = -1 if self.truth_t is None else _last(self.truth_t, t)
        key = (lo, hi, kc * 10_000 + kt)
        if key in self._heat_cache:
            return self._heat_cache[key]
        est = None
        latest: dict[str, int] = {}
        for q in range(lo, hi):
            if self.r_ok[q]:
                latest[self.r_sensor[q]] = q
        if latest:
            idx = np.array(list(latest.values()))
            _, near = cKDTree(self.r_xy[idx]).query(self.centres)
            vals = np.maximum(self.r_v[idx][near], 0.0).reshape(self.shape)
            est = Grid.from_array(np.where(self.inside, vals, np.nan), self.bounds)
        truth = None
        if kt >= 0 and self.truth_t is not None:
            tv = self.truth_v[kt]
            xmin, ymin, xmax, ymax = self.bounds
            hx, hy = (xmax - xmin) / (tv.shape[1] - 1) / 2, (ymax - ymin) / (tv.shape[0] - 1) / 2
            truth = Grid.from_array(tv, (xmin - hx, ymin - hy, xmax + hx, ymax + hy))
        layers = HeatLayers(
            t_s=round(t, 3),
            estimate=est,
            truth=truth,
            coverage=self.coverage_sizer.grid(self.coverage[kc].astype(float)),
            estimate_label=ESTIMATE_LABEL,
        )
        if len(self._heat_cache) > 64:
            self._heat_cache.clear()
        self._heat_cache[key] = layers
        return layers

    def frame(self, t_s: float, heat: bool) -> dict[str, Any]:
        """The page's playback request: the state at t_s, and the grids when asked."""
        return {"state": self.state_at(t_s), "heat": self.heat_at(t_s) if heat else None}
