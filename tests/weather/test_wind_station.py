"""Wind from a weather station on the sensor network: the `"kind": "wind"` reading's schema and its
refusals, its readings.csv row read back by replay, and `cropduster fly` on the emulator taking a
station's wind over real UDP (the station's readings in place of its pest readings, on the
network's own clock) ahead of the vehicles' WIND, cutting the pumps above the wind limit and
handing the wind back to the vehicles once the station has gone quiet for sensors.max_age_s."""

from __future__ import annotations

import csv
import json
import socket
import threading
from dataclasses import replace

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.sensors import ReadingError, WindReading, decode, encode
from cropduster.sensors.ingest import read_csv_readings
from cropduster.service.rundir import RunDirectory
from cropduster.weather.aim import peak_wind, planner_wind
from cropduster.weather.stations import StationWinds
from cropduster.weather.wind import wind_vector
from tests.service_helpers import (
    decisions,
    fly_command,
    free_udp_port,
    readings_rows,
    run_planner,
    start_world,
    write_mission,
)

STATION = "ws-1"
GOOD = {"sensor": STATION, "kind": "wind", "t": 12.5, "x_m": 110.0, "y_m": 80.0}


def _wind(**kw: object) -> bytes:
    """The station's 8 m/s westerly as a datagram, with `kw` changed."""
    return json.dumps({**GOOD, "wind_m_s": 8.0, "wind_from_deg": 270.0, **kw}).encode()


def test_a_wind_reading_decodes_and_encodes_back():
    r = decode(_wind())
    assert isinstance(r, WindReading)
    assert (r.sensor, r.t, r.x_m, r.y_m, r.wind_m_s, r.wind_from_deg) == (
        STATION,
        12.5,
        110.0,
        80.0,
        8.0,
        270.0,
    )
    assert decode(encode(r)) == r
    assert decode(_wind(wind_from_deg=360)).wind_from_deg == 360.0  # north, either way round


@pytest.mark.parametrize(
    ("data", "field", "why"),
    [
        (
            b'{"sensor":"ws-1","kind":"wind","t":1,"x_m":1,"y_m":1,"wind_m_s":NaN,"wind_from_deg":270}',
            "wind_m_s",
            "must be finite",
        ),
        (_wind(wind_m_s=-0.5), "wind_m_s", "must be a finite speed >= 0 (m/s)"),
        (_wind(wind_from_deg=400.0), "wind_from_deg", "must be in 0..360 (degrees from north)"),
        (_wind(wind_from_deg=-1), "wind_from_deg", "must be in 0..360"),
        (_wind(kind="rain"), "kind", 'must be "wind"'),
        (_wind(value=0.3), "value", "unknown field"),
        (json.dumps({**GOOD, "wind_m_s": 3.0}).encode(), "wind_from_deg", "missing"),
        (_wind(t="soon"), "t", "must be a number"),
    ],
)
def test_bad_wind_readings_are_refused_naming_the_field(data, field, why):
    with pytest.raises(ReadingError) as e:
        decode(data)
    assert e.value.field == field
    assert why in str(e.value)
    assert str(e.value).startswith(f"reading.{field} = ")


def test_a_wind_row_of_readings_csv_reads_back_as_the_wind_reading(tmp_path):
    run = RunDirectory(tmp_path)
    r = decode(_wind(wind_m_s=3.25, wind_from_deg=12.5))
    run.reading(14.0, r, "accepted")
    run.close()
    (row,) = readings_rows(tmp_path)
    assert row["value"] == "wind 3.25 m/s from 12.5"
    ((t_rx, back),) = list(read_csv_readings(tmp_path / "readings.csv"))
    assert (t_rx, back) == (14.0, r)


def test_station_winds_are_their_median_while_fresh_and_forgotten_when_stale():
    s = StationWinds(max_age_s=20.0)
    assert s.median(0.0) is None
    s.add("a", 10.0, 4.0, 270.0)
    s.add("b", 11.0, 6.0, 270.0)
    s.add("c", 12.0, 5.0, 0.0)  # from the north: (0, -5)
    np.testing.assert_allclose(s.median(12.0), [4.0, 0.0], atol=1e-12)
    s.add("a", 9.0, 30.0, 90.0)  # older than a's latest: kept out
    np.testing.assert_allclose(s.median(12.0), [4.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.median(30.5), [3.0, -2.5], atol=1e-12)  # a (t 10) stale: b, c
    np.testing.assert_allclose(s.median(31.5), [0.0, -5.0], atol=1e-12)  # c alone
    assert s.median(32.5) is None


class StationRelay:
    """The UDP hop between the world's sensors and the planner: each pest reading of the station's
    id becomes its wind reading (same t and place: the network's clock), `count` of them once the
    planner listens, then the station goes quiet; with the first, a NaN, a negative and an
    out-of-range reading."""

    def __init__(self, target_port: int, wind_m_s: float, from_deg: float, count: int) -> None:
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.bind(("127.0.0.1", 0))
        self.rx.settimeout(0.2)
        self.port = self.rx.getsockname()[1]
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.target = ("127.0.0.1", target_port)
        self.wind = (wind_m_s, from_deg)
        self.left = count
        self.sent: list[float] = []  # the t of each wind reading sent
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        """Forward, replacing the station's readings (see the class doc)."""
        head = b'{"sensor":"%s"' % STATION.encode()
        while not self._stop:
            try:
                data = self.rx.recv(65536)
            except TimeoutError:
                continue
            if not data.startswith(head):
                self.tx.sendto(data, self.target)
                continue
            if self.left <= 0 or not self._listening():
                continue
            self.left -= 1
            r = json.loads(data)
            base = {"sensor": STATION, "kind": "wind", "t": r["t"], "x_m": r["x_m"], "y_m": r["y_m"]}
            if not self.sent:
                self.tx.sendto(
                    json.dumps({**base, "wind_m_s": float("nan"), "wind_from_deg": 1}).encode(), self.target
                )
                self.tx.sendto(
                    json.dumps({**base, "wind_m_s": -2.0, "wind_from_deg": 1}).encode(), self.target
                )
                self.tx.sendto(
                    json.dumps({**base, "wind_m_s": 2.0, "wind_from_deg": 400}).encode(), self.target
                )
            self.tx.sendto(
                json.dumps({**base, "wind_m_s": self.wind[0], "wind_from_deg": self.wind[1]}).encode(),
                self.target,
            )
            self.sent.append(float(r["t"]))

    def _listening(self) -> bool:
        """Whether the planner has bound its sensor port (a datagram sent before is lost)."""
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.bind(self.target)
        except OSError:
            return True
        finally:
            probe.close()
        return False

    def close(self) -> None:
        """Stop the thread and release the sockets."""
        self._stop = True
        self.thread.join(3)
        self.rx.close()
        self.tx.close()


def _station_mission(tmp_path):
    """The service test's mission with its mesh as a registry file plus the weather station."""
    mp = write_mission(tmp_path, t_end=90.0, at_end="land")
    mesh = load_mission(mp).sensors.positions_m
    reg = tmp_path / "registry.csv"
    with open(reg, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["id", "x_m", "y_m"])
        w.writerows([k, float(x), float(y)] for k, (x, y) in enumerate(mesh))
        w.writerow([STATION, 110.0, 80.0])
    text = mp.read_text().replace("mesh = [12, 9]\n", f'registry = "{reg}"\n', 1)
    mp.write_text(text.replace("[vehicles]\n", "[vehicles]\nmax_wind_m_s = 5.0\n", 1))
    return mp


def test_fly_takes_a_stations_wind_over_udp_and_holds_the_pumps_off_above_the_limit(tmp_path):
    mp = _station_mission(tmp_path)
    port = free_udp_port()
    relay = StationRelay(port, 8.0, 270.0, count=10)  # 10 readings at sensors.period_s 2 s
    th = start_world(mp, tmp_path / "emu", relay.port)
    try:
        # the wind rule is the planner's: no on-board guard to prepare (its parameter round trips
        # timed out once on a loaded machine)
        r = run_planner(fly_command(mp, th, tmp_path / "run", port, "--no-guard"))
    finally:
        th.stop()
        relay.close()
    assert r.returncode == 0, r.stderr[-2000:]
    assert len(relay.sent) == 10
    rows = readings_rows(tmp_path / "run")
    accepted = [row for row in rows if row["sensor"] == STATION and row["status"] == "accepted"]
    assert len(accepted) == 10
    assert all(row["value"] == "wind 8.0 m/s from 270.0" for row in accepted)
    reasons = sorted(row["reason"] for row in rows if row["reason"].startswith("malformed: reading.wind"))
    assert reasons == [
        "malformed: reading.wind_from_deg = 400.0: must be in 0..360 (degrees from north)",
        "malformed: reading.wind_m_s = -2.0: must be a finite speed >= 0 (m/s)",
        "malformed: reading.wind_m_s = nan: must be finite (not NaN or infinity)",
    ]
    lines = decisions(tmp_path / "run")
    station = [d for d in lines if d["wind"]["wind_m_s"] == pytest.approx(8.0, abs=0.01)]
    assert len(station) >= 10  # 20 s of station readings at a 1 s tick, and max_age_s more
    assert all(d["wind"]["measured"] and d["wind"]["wind_from_deg"] == pytest.approx(270.0) for d in station)
    assert all(max(d["rates"]) == 0.0 for d in station)
    cuts = [iv for d in station for iv in d.get("interventions", ()) if iv["rule"] == "wind_limit"]
    assert cuts  # the law wanted to spray: the station's wind held it off
    last = max(d["t"] for d in station)
    after = [d for d in lines if d["t"] > last]
    assert after, "the flight ended before the station's wind went stale"
    # the calm emulator's vehicles report 0 m/s: their WIND again once the station is stale
    assert all(d["wind"]["measured"] and d["wind"]["wind_m_s"] == 0.0 for d in after)
    assert any(max(d["rates"]) > 0.0 for d in after)  # below the limit: spraying again


def test_the_wind_limit_holds_on_the_strongest_source():
    """The aim flies by the station's 3 m/s, but the drones measure 6 m/s at spray height: above
    the 5 m/s limit the pumps are cut all the same (safety first); with both at 3 m/s they run."""
    from tests.weather.test_planner_wind import _cmd, _gate, _obs

    station, team = wind_vector(3.0, 270.0), wind_vector(6.0, 270.0)
    assert planner_wind(team, station) is station
    assert peak_wind(team, station) == pytest.approx(6.0)
    assert peak_wind(None, None) is None
    assert peak_wind(np.array([np.nan, 0.0]), station) == pytest.approx(3.0)
    m, gate, aim, _ = _gate()
    aim.update(0.0, planner_wind(team, station))
    base = _obs(m, 0.0)
    windy = replace(base, wind_m_s=station, wind_peak_m_s=peak_wind(team, station))
    out = gate.apply(_cmd(m, [1.0, 0.0, 2.0, 1.0]), windy, aim)
    assert np.all(out.rates == 0)
    assert {iv.rule for iv in out.interventions} == {"wind_limit"}
    assert out.interventions[0].detail == "wind 6.00 m/s above 5 m/s"
    assert out.wind is not None and out.wind["wind_m_s"] == pytest.approx(3.0)  # the aim's wind
    m, gate, aim, _ = _gate()
    aim.update(0.0, station)
    calm = replace(base, wind_m_s=station, wind_peak_m_s=peak_wind(station, station))
    assert not any(
        iv.rule == "wind_limit" for iv in gate.apply(_cmd(m, [1.0, 0.0, 2.0, 1.0]), calm, aim).interventions
    )
