"""Wind and drift: the still-release closed form, the meteorological convention, series rules,
and mass conservation of the deposit between targets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Polygon, box

from cropduster.errors import ConfigError
from cropduster.weather import SETTLING_M_S, DriftModel, Wind, WindSeries, deposit_fractions, wind_vector


def test_a_westerly_blows_east_and_a_northerly_blows_south():
    assert np.allclose(wind_vector(3.0, 270.0), [3.0, 0.0])
    assert np.allclose(wind_vector(2.0, 0.0), [0.0, -2.0])
    assert np.allclose(wind_vector(2.0, 360.0), [0.0, -2.0])
    assert np.allclose(Wind(5.0, 90.0).vector(0.0), [-5.0, 0.0])


@pytest.mark.parametrize("droplet", sorted(SETTLING_M_S))
def test_a_still_release_lands_h_u_over_vs_downwind(droplet):
    m = DriftModel(droplet, release_height_m=4.0)
    u = wind_vector(3.0, 270.0)
    centre, radius = m.landing(np.array([10.0, 20.0]), 1.5, u)
    assert np.allclose(centre, [10.0 + 4.0 * 3.0 / SETTLING_M_S[droplet], 20.0])
    assert radius == 1.5  # no turbulence: the footprint keeps its size
    assert np.allclose(m.aim(centre, u), [10.0, 20.0])  # aiming is the inverse of drifting
    # turbulence I scatters the landing point by I |u| h / v_s
    _, grown = m.landing(np.zeros(2), 1.5, u, turbulence=0.2)
    sigma = 0.2 * 3.0 * 4.0 / SETTLING_M_S[droplet]
    assert math.isclose(grown, math.hypot(1.5, 2 * sigma))


def test_finer_droplets_drift_farther():
    u = wind_vector(3.0, 0.0)
    d = {k: float(np.hypot(*DriftModel(k, 4.0).offset_m(u))) for k in SETTLING_M_S}
    assert d["fine"] > d["medium"] > d["coarse"] > 0


def test_the_deposit_is_conserved_between_the_field_and_what_drifts_off_it():
    field = Polygon([(0, 0), (100, 0), (100, 60), (40, 60), (40, 100), (0, 100)])  # concave
    rng = np.random.default_rng(3)
    for _ in range(50):
        c = rng.uniform(-10, 110, 2)
        r = rng.uniform(0.5, 8.0)
        big = box(-1e4, -1e4, 1e4, 1e4)
        f = deposit_fractions(c, r, {"field": field, "outside": big.difference(field)})
        assert f["field"] + f["outside"] == pytest.approx(1.0, abs=1e-9)
        assert -1e-12 <= f["field"] <= 1.0 + 1e-12
    inside = deposit_fractions(np.array([20.0, 20.0]), 3.0, {"field": field})
    assert inside["field"] == pytest.approx(1.0)
    half = deposit_fractions(np.array([100.0, 30.0]), 3.0, {"field": field})
    assert half["field"] == pytest.approx(0.5, abs=1e-3)
    assert deposit_fractions(np.array([200.0, 0.0]), 0.0, {"field": field}) == {"field": 0.0}


def test_a_series_interpolates_the_vector_and_refuses_bad_rows():
    s = WindSeries([(0.0, 2.0, 350.0), (10.0, 2.0, 10.0)])
    speed, frm = s.at(5.0)  # a veer through north: halfway is from 0, not from 180
    assert frm == pytest.approx(0.0, abs=1e-6) or frm == pytest.approx(360.0, abs=1e-6)
    assert speed == pytest.approx(2.0 * math.cos(math.radians(10)))
    assert s.at(-5.0) == pytest.approx((2.0, 350.0))
    with pytest.raises(ConfigError, match="row 3.*monotone"):
        WindSeries([(0.0, 1.0, 0.0), (5.0, 1.0, 0.0), (5.0, 1.0, 0.0)])
    with pytest.raises(ConfigError, match="wind_m_s"):
        WindSeries([(0.0, -1.0, 0.0)])
    with pytest.raises(ConfigError, match="wind_from_deg"):
        Wind(1.0, 400.0)
    with pytest.raises(ConfigError, match="vehicles.droplet"):
        DriftModel("mist")
    csv = WindSeries.from_csv("w.csv", "t_s,wind_m_s,wind_from_deg\n0,1,90\n60,3,90\n")
    assert csv.at(30.0) == pytest.approx((2.0, 90.0))
    with pytest.raises(ConfigError, match="w.csv:2"):
        WindSeries.from_csv("w.csv", "t_s,wind_m_s,wind_from_deg\n0,1\n")
