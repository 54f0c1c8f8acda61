"""The mission's [weather] table and vehicles.droplet / max_wind_m_s: what they read into, and bad
weather input as one line naming the key and value, exit 2 (a case per kind of mistake)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.weather import SETTLING_M_S, WindSeries

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "missions" / "demo-field.toml"


def _demo_text() -> str:
    """The demo mission with its field file's path absolute (to be written in another folder)."""
    kml = ROOT / "missions" / "fields" / "demo-farm.kml"
    return DEMO.read_text().replace('file = "fields/demo-farm.kml"', f'file = "{kml}"')


def test_a_steady_wind_and_the_droplets_are_read_from_the_mission():
    m = load_mission(
        DEMO,
        [
            "weather.wind_m_s=3.0",
            "weather.wind_from_deg=270",
            "weather.turbulence=0.2",
            "weather.gust_m_s=1.5",
            "vehicles.droplet='coarse'",
            "vehicles.max_wind_m_s=4.0",
        ],
    )
    w = m.weather
    assert np.allclose(w.vector(10.0), [3.0, 0.0])  # from the west: it blows east
    assert w.turbulence == 0.2 and w.droplet == "coarse" and not w.calm
    assert w.release_height_m == m.vehicles.altitude_m == 4.0
    assert w.drift.settling_m_s == SETTLING_M_S["coarse"]
    assert w.max_wind_m_s == 4.0  # stricter than the label's 4.5
    assert load_mission(DEMO, ["vehicles.max_wind_m_s=9"]).weather.max_wind_m_s == 4.5  # the label's
    calm = load_mission(DEMO).weather
    assert calm.calm and calm.droplet == "medium" and calm.max_wind_m_s == 4.5


def test_a_csv_series_is_read_relative_to_the_mission(tmp_path: Path):
    (tmp_path / "wind.csv").write_text("t_s,wind_m_s,wind_from_deg\n0,2,180\n300,6,180\n")
    text = _demo_text()
    (tmp_path / "m.toml").write_text(text + '\n[weather]\ncsv = "wind.csv"\nturbulence = 0.1\n')
    w = load_mission(tmp_path / "m.toml").weather
    assert isinstance(w.wind, WindSeries) and w.csv == str(tmp_path / "wind.csv")
    assert w.wind.at(150.0) == pytest.approx((4.0, 180.0))
    assert np.allclose(w.vector(150.0), [0.0, 4.0])  # from the south: it blows north
    assert w.turbulence == 0.1


@pytest.mark.parametrize(
    ("sets", "csv", "line"),
    [
        (["weather.wind_m_s=-2"], None, "weather.wind_m_s = -2.0: must be a finite speed >= 0"),
        (
            ["weather.wind_m_s=3", "weather.wind_from_deg=400"],
            None,
            "weather.wind_from_deg = 400.0: must be in 0..360",
        ),
        (["weather.wind_from_deg=-10"], None, "weather.wind_from_deg = -10.0: must be in 0..360"),
        (["weather.wind_m_s='fast'"], None, "weather.wind_m_s = 'fast': must be a number"),
        (["weather.turbulence=-0.1"], None, "weather.turbulence = -0.1: must be finite and >= 0"),
        (["weather.breeze=1"], None, "weather.breeze = 1: unknown key"),
        (["vehicles.droplet='mist'"], None, "vehicles.droplet = 'mist': must be one of fine, medium, coarse"),
        (["vehicles.max_wind_m_s=-1"], None, "vehicles.max_wind_m_s = -1: must be"),
        (["weather.csv='w.csv'"], "0,1,90\n10,2,90\n10,3,90\n", "w.csv row 3 = 10.0: t_s must rise strictly"),
        (
            ["weather.csv='w.csv'"],
            "0,1,90\n10,-2,90\n",
            "w.csv row 2.wind_m_s = -2.0: must be a finite speed",
        ),
        (
            ["weather.csv='w.csv'"],
            "0,1,90\n10,2,361\n",
            "w.csv row 2.wind_from_deg = 361.0: must be in 0..360",
        ),
        (
            ["weather.csv='w.csv'"],
            "0,1,90\nten,2,90\n",
            "w.csv:2 = 'ten,2,90': must be t_s,wind_m_s,wind_from_deg",
        ),
        (
            ["weather.csv='w.csv'", "weather.wind_m_s=2"],
            "0,1,90\n",
            "weather.wind_m_s = 2: give either weather.csv",
        ),
    ],
)
def test_bad_weather_is_one_line_exit_2(tmp_path: Path, capsys, sets, csv, line):
    text = _demo_text()
    mission = tmp_path / "m.toml"
    mission.write_text(text)
    if csv is not None:
        (tmp_path / "w.csv").write_text(csv)
    args = [a for s in sets for a in ("--set", s)]
    assert main(["simulate", str(mission), "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert line in err, err
    assert not (tmp_path / "o" / "summary.json").exists()


def test_a_bundled_mission_carries_its_wind_series(tmp_path: Path):
    """A sweep worker that cannot see the mission's folder gets the series in the bundle."""
    from cropduster.simulation.bundle import MissionBundle

    (tmp_path / "wind.csv").write_text("0,2,180\n300,6,180\n")
    (tmp_path / "m.toml").write_text(_demo_text() + '\n[weather]\ncsv = "wind.csv"\n')
    bundle = MissionBundle.of(load_mission(tmp_path / "m.toml"))
    (tmp_path / "wind.csv").unlink()
    with bundle.opened() as m:
        assert m.weather.wind.at(150.0) == pytest.approx((4.0, 180.0))
