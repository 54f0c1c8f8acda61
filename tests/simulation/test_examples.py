"""The paper's Examples I and II end to end on the shipped missions (slow, but run in CI).

Each claim is checked against the paper's text (Cao, Chen & Li, §5) or against our own
uncontrolled run; the measured numbers are printed (pytest -s) and collected in docs/results.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.guidance.lawnmower import equal_pesticide
from cropduster.simulation.closed_loop import SimOptions, SimResult, simulate

pytestmark = pytest.mark.slow

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
EX1 = MISSIONS / "paper-example-1.toml"
EX2 = MISSIONS / "paper-example-2.toml"
QUIET = dict(frames=0, snapshot_times=())


_RUNS: dict[tuple[str, bool], SimResult] = {}


def run(path: Path, *sets: str, control: bool = True) -> SimResult:
    """One run of a shipped mission with overrides, memoized across the tests of this file by
    the mission it makes (its TOML text): an override that restates the file's own value, like
    the alpha sweep's alpha = 0.7 on Example I, reuses the run without it."""
    mission = load_mission(path, overrides=sets)
    key = (mission.to_toml(), control)
    if key not in _RUNS:
        _RUNS[key] = simulate(mission, SimOptions(control=control, **QUIET))
    return _RUNS[key]


def rises_after_peak(r: SimResult) -> float:
    """Largest increase of the sensor total after its peak (<= 0 means monotonic)."""
    d = np.diff(r.total[int(np.argmax(r.total)) :])
    return float(d.max()) if len(d) else 0.0


def test_example_1_control_is_monotonic_and_reaches_the_papers_ratio() -> None:
    on, off = run(EX1), run(EX1, control=False)
    print(
        f"\nExample I: final/peak {on.final / on.peak:.3f} with control (paper 0.19), "
        f"{off.final / off.peak:.3f} without; amount at t_end {on.amount[-1]:.3f} vs "
        f"{off.amount[-1]:.3f}; sprayed {on.sprayed.sum():.2f}, killed {on.killed.sum():.2f};"
        f" peak {on.peak:.0f} at {on.peak_t:.2f}; {on.wall_time_s:.1f} s"
    )
    assert on.peak_t > 0.4  # the peak comes after control starts at t = 0.4
    assert rises_after_peak(on) < 0  # "the decreasing process is monotonic" (every sample)
    assert on.final / on.peak <= 0.25
    assert off.final / off.peak >= 2 * on.final / on.peak  # far higher without control
    assert on.amount[-1] < 0.5 * off.amount[-1]
    assert np.all(on.killed <= on.sprayed) and np.all(on.sprayed <= on.payload)


@pytest.mark.parametrize("control", [False, True])
def test_alpha_sweep_lower_alpha_lower_peak(control: bool) -> None:
    peaks = [run(EX1, f"model.alpha={a}", control=control).peak for a in (0.7, 0.8, 0.9, 1.0)]
    print(
        f"\nalpha 0.7/0.8/0.9/1.0 peaks ({'control' if control else 'no control'}): "
        + ", ".join(f"{p:.0f}" for p in peaks)
    )
    assert np.all(np.diff(peaks) > 0)  # "the peak of the pollution becomes lower as alpha decreases"


def test_kp_sweep_recorded() -> None:
    """The sweep at dt = 0.004 (twice the mission's step, to keep this file near a minute);
    docs/make_figures.py records it at the mission's dt = 0.002."""
    rows = []
    for kp in range(1, 10):
        r = run(EX1, "model.dt=0.004", f"vehicles.kp={kp}")
        rows.append((kp, r.peak, r.final / r.peak, float(r.amount[-1]), rises_after_peak(r)))
    print("\nkp  peak      final/peak  amount(t_end)  rise/peak")
    for kp, pk, fp, am, rise in rows:
        print(f"{kp:2d}  {pk:8.0f}  {fp:10.3f}  {am:12.3f}  {rise / pk:9.2g}")
    off = run(EX1, "model.dt=0.004", control=False)
    for kp, _pk, fp, am, rise in rows:
        assert am < 0.5 * off.amount[-1], f"kp={kp} did not control the infestation"
        # monotonic too: every sample after the peak is lower than the one before (measured:
        # the smallest drop is 3e-5 x peak, at kp = 7)
        assert fp <= 0.25 and rise < 0, f"kp={kp}"
    # faster drones reach the source sooner: the peak falls as kp grows (at kv = 1)
    assert np.all(np.diff([pk for _, pk, *_ in rows]) < 0)


def test_example_2_beta_sweep_control_reduces_the_amount() -> None:
    for beta in (2, 1.9, 1.7, 1.6, 1.5):
        on = run(EX2, f"model.beta={beta}")
        off = run(EX2, f"model.beta={beta}", control=False)
        print(
            f"\nbeta {beta}: peak {on.peak:.0f} (no control {off.peak:.0f}), final/peak "
            f"{on.final / on.peak:.3f} ({off.final / off.peak:.3f}), amount(t_end) "
            f"{on.amount[-1]:.3f} ({off.amount[-1]:.3f}), rise/peak "
            f"{rises_after_peak(on) / on.peak:.2g}",
            end="",
        )
        assert on.amount[-1] < 0.75 * off.amount[-1]
        assert on.peak < off.peak
        assert rises_after_peak(on) < 0  # strictly decreasing (smallest drop 6e-6 x peak)


def test_cvt_beats_lawnmower_at_equal_pesticide() -> None:
    cvt, off = run(EX1), run(EX1, control=False)
    per = float(cvt.sprayed.sum()) / len(cvt.sprayed)  # the CVT run's pesticide per drone
    mow_m = equal_pesticide(load_mission(EX1), per)
    mow = simulate(mow_m, SimOptions(**QUIET))
    print(
        f"\nExample I at t_end: amount CVT {cvt.amount[-1]:.3f}, lawnmower {mow.amount[-1]:.3f},"
        f" no control {off.amount[-1]:.3f}; final/peak {cvt.final / cvt.peak:.3f} vs "
        f"{mow.final / mow.peak:.3f}; sprayed {cvt.sprayed.sum():.3f} vs "
        f"{mow.sprayed.sum():.3f}; killed {cvt.killed.sum():.2f} vs {mow.killed.sum():.2f}; "
        f"lawnmower cap {mow_m.vehicles.spray_max_rate:.4g}"
    )
    # equal pesticide: the uniform pass releases the planned total to within one step's worth
    assert mow.sprayed.sum() == pytest.approx(cvt.sprayed.sum(), rel=1e-3)
    assert off.amount[-1] > mow.amount[-1] > cvt.amount[-1]


def test_example_1_sparse_noisy_sensors_the_estimate_driven_loop_does_better() -> None:
    """docs/results.md: Example I on an 8 x 8 sensor mesh at 5 % noise (of the
    peak noiseless reading, 282.4 -> sigma 14.12), control.estimator "model" against the paper's
    "readings". Measured 18 Dec 2026 (the CVT on the estimate's coarse sampling): truth amount
    final/peak 0.267 vs 0.418, amount at t = 6 3.18 vs 5.23 (no control 9.59), pest killed per
    unit pesticide 0.730 vs 0.613 (0.266, 3.17, 0.731 on every grid node)."""
    from cropduster.estimator.evaluation import peak_reading

    sigma = 0.05 * peak_reading(load_mission(EX1, overrides=["sensors.mesh=[8, 8]"]))
    sets = ("sensors.mesh=[8, 8]", f"sensors.noise_std={sigma!r}")
    model = run(EX1, *sets, "control.estimator='model'")
    paper = run(EX1, *sets, "control.estimator='readings'")
    off = run(EX1, control=False)

    def figures(r: SimResult) -> tuple[float, float, float]:
        return (
            float(r.amount[-1] / r.amount.max()),
            float(r.amount[-1]),
            float(r.killed.sum() / r.sprayed.sum()),
        )

    (fm, am, km), (fr, ar, kr) = figures(model), figures(paper)
    print(
        f"\n8x8 sensors, sigma {sigma:.3f}: amount final/peak model {fm:.3f} vs readings "
        f"{fr:.3f}; amount at t_end {am:.2f} vs {ar:.2f} (no control {off.amount[-1]:.2f}); "
        f"killed/sprayed {km:.3f} vs {kr:.3f}; sensor total final/peak "
        f"{model.final / model.peak:.3f} vs {paper.final / paper.peak:.3f}"
    )
    assert fm < 0.8 * fr and am < 0.8 * ar  # the estimate-driven loop leaves less pest
    assert km > 1.1 * kr  # ... and kills more per unit of pesticide
    assert am < 0.5 * off.amount[-1]
    assert (fr, kr) == pytest.approx((0.418, 0.613), abs=0.01)  # the paper's loop, as measured
