"""Run logs under --log DIR: vehicle tracks (CSV), events and STATUSTEXTs, drop/ignore counts, and
one .tlog per client (written by cropduster.link.tlog.TlogWriter, the project's one tlog writer).
Vehicles are named by system id and clients counted from 1 per vehicle: v2-c1.tlog is vehicle 2's
first client."""

from __future__ import annotations

import csv
import json
import time
from collections import Counter
from pathlib import Path

from cropduster.link.tlog import TlogWriter


class RunLog:
    """Writes tracks.csv while running (every ``period_s`` simulated seconds) and, on close,
    events.csv and stats.json. Flushed on close (SIGINT/SIGTERM stop the emulator cleanly)."""

    def __init__(self, directory: Path, emu, period_s: float = 1.0) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.emu = emu
        self.period = period_s
        self.next_t = 0.0
        self._fh = open(self.dir / "tracks.csv", "w", newline="")  # noqa: SIM115
        self._w = csv.writer(self._fh)
        self._w.writerow(
            [
                "t_s",
                "sysid",
                "north_m",
                "east_m",
                "alt_m",
                "vn_m_s",
                "ve_m_s",
                "mode",
                "armed",
                "spray_fraction",
                "tank_l",
            ]
        )
        self._epoch_us = int(time.time() * 1e6)
        self._tlogs: dict[str, TlogWriter] = {}
        self._clients: Counter[int] = Counter()  # clients so far, by vehicle system id

    def open_tlog(self, vehicle):
        """A new telemetry log for one client of ``vehicle``; returns a writer of frames.

        Both directions, stamped with the wall time at start plus the vehicle's simulated time
        (the time its frames are built at), so time gaps read back exactly as simulated."""
        self._clients[vehicle.sysid] += 1
        name = f"v{vehicle.sysid}-c{self._clients[vehicle.sysid]}.tlog"
        (self.dir / name).unlink(missing_ok=True)  # a new run's log (TlogWriter appends)
        tlog = TlogWriter(self.dir / name)
        self._tlogs[name] = tlog
        epoch_s = self._epoch_us / 1e6

        def write(frame: bytes) -> None:
            tlog.write(frame, epoch_s + vehicle.t)

        write.close = lambda: self._close_tlog(name)  # type: ignore[attr-defined]
        return write

    def _close_tlog(self, name: str) -> None:
        """Close one client's tlog when it disconnects (no fd per past client)."""
        tlog = self._tlogs.pop(name, None)
        if tlog is not None:
            tlog.close()

    def update(self, t: float) -> None:
        if t < self.next_t:
            return
        self.next_t = t + self.period
        for v in self.emu.vehicles:
            self._w.writerow(
                [
                    f"{v.t:.3f}",
                    v.sysid,
                    f"{v.n:.3f}",
                    f"{v.e:.3f}",
                    f"{v.alt:.3f}",
                    f"{v.vn:.3f}",
                    f"{v.ve:.3f}",
                    v.mode,
                    int(v.armed),
                    f"{v.spray_fraction:.4f}",
                    f"{v.tank.level_l:.4f}",
                ]
            )

    def close(self) -> None:
        self._fh.close()
        for tlog in self._tlogs.values():
            tlog.close()
        with open(self.dir / "events.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", "sysid", "kind", "text"])
            rows = []
            for v in self.emu.vehicles:
                rows += [(t, v.sysid, "event", e) for t, e in v.events]
                rows += [(t, v.sysid, f"statustext:{sev}", s) for t, sev, s in v.statustexts]
            for r in sorted(rows, key=lambda r: r[0]):
                w.writerow([f"{r[0]:.3f}", r[1], r[2], r[3]])
        with open(self.dir / "stats.json", "w") as fh:
            json.dump(
                {"stats": self.emu.stats(), "errors": self.emu.errors, "ticks": self.emu.ticks}, fh, indent=1
            )
