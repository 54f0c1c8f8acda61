"""The one truth world: sensors read the truth (bilinear) with ids and positions, drones'
collocated sensors at every sample, sprays as the field model's sinks; simulate and the emulator's
world both sample by this rule."""

from __future__ import annotations

import numpy as np

from cropduster.field import Spray
from cropduster.guidance.laws import SprayContext
from cropduster.scenario import build_field_model
from cropduster.simulation.closed_loop import SampleEvent, SimOptions, StepEvent, evolve
from cropduster.simulation.world import TruthWorld
from tests.simulation.test_simulate import small


def _bilinear(values: np.ndarray, xy: np.ndarray, n: int) -> np.ndarray:
    """Hand-written bilinear interpolation on the unit square's (n+1)^2 nodes."""
    out = []
    for x, y in xy:
        i, j = min(int(x * n), n - 1), min(int(y * n), n - 1)
        fx, fy = x * n - i, y * n - j
        v = values
        out.append(
            (1 - fx) * (1 - fy) * v[j, i]
            + fx * (1 - fy) * v[j, i + 1]
            + (1 - fx) * fy * v[j + 1, i]
            + fx * fy * v[j + 1, i + 1]
        )
    return np.array(out)


def test_truth_world_samples_and_sprays() -> None:
    m = small(sets=("sensors.collocated=true",))
    w = TruthWorld(m)
    ref = build_field_model(m)
    drones = np.array([[0.31, 0.47], [0.8, 0.2]])
    total = 0.0
    for _ in range(20):
        removed = w.step(drones, np.array([0.0, 2.0]))
        got = ref.step(sprays=[Spray((0.8, 0.2), 2.0, 0.1)])
        assert removed[0] == 0.0 and removed[1] == got[0]
        total += removed[1]
    assert total > 0
    np.testing.assert_array_equal(w.model.values, ref.values)
    b = w.sample(drones, [7, 9])
    n = len(m.sensors.positions_m)
    assert b.sensors == (*range(n), "drone-7", "drone-9") and b.t == w.t_s
    np.testing.assert_array_equal(b.positions_m[:n], m.sensors.positions_m)
    np.testing.assert_array_equal(b.positions_m[n:], drones)
    want = _bilinear(ref.values, np.vstack([m.sensors.positions_m, drones]), 20)
    np.testing.assert_allclose(b.values, want, rtol=1e-12, atol=1e-12)
    readings = list(b)
    assert readings[-1].sensor == "drone-9" and readings[-1].value == b.values[-1]


def test_simulate_reads_the_collocated_sensors_at_every_sample() -> None:
    m = small(sets=("sensors.collocated=true",))
    n = len(m.sensors.positions_m)
    seen: list[SprayContext] = []

    def spy(ctx: SprayContext) -> np.ndarray:
        seen.append(ctx)
        return np.zeros(len(ctx.positions))

    sampled_at = None
    checked = 0
    for ev in evolve(m, SimOptions(law=spy, frames=0)):
        if isinstance(ev, SampleEvent):
            sampled_at = None  # the drones' positions at this sample: the next step's start
        elif isinstance(ev, StepEvent):
            if sampled_at is None:
                sampled_at = ev.spray_positions_m
            if seen and len(seen[-1].readings) == n + 2:
                # the drone points are where the drones were when the sensors were last read
                pts = m.field.to_metres(seen[-1].sensor_positions[n:])
                np.testing.assert_allclose(pts, sampled_at, atol=1e-12)
                checked += 1
    assert seen and all(len(c.readings) == n + 2 for c in seen)
    assert checked == len(seen)
