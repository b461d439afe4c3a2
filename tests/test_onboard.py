"""Tier (c): the onboard effects (odometry, quantisation, delay, jitter, arithmetic) in the built FMUs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main
from cosim.config import RunConfig
from cosim.experiment import RunResult, run

IDEAL = {
    "feedback": 0,
    "encoder_counts": 0,
    "velocity_estimator": 0,
    "dac_bits": 0,
    "delay": 0.0,
    "jitter": 0.0,
    "arithmetic": 0,
}
COLUMNS = ("plant.x", "plant.y", "plant.theta", "plant.u1", "plant.u2", "plant.effort")


def _run(fmus: dict[str, Path], **kw: object) -> RunResult:
    result = run(RunConfig(**kw), fmus)  # type: ignore[arg-type]
    assert result.ok, result.metrics["message"]
    return result


def _same(a: RunResult, b: RunResult) -> bool:
    return all(np.array_equal(a.simulation.column(c), b.simulation.column(c)) for c in COLUMNS)


def test_every_effect_ideal_is_the_ideal_run_exactly(fmus: dict[str, Path]) -> None:
    default = _run(fmus, dt=0.01)
    explicit = _run(fmus, dt=0.01, parameters={"controller": {**IDEAL, "seed": 99, "velocity_window": 7}})
    assert _same(default, explicit)
    assert default.metrics == explicit.metrics


def test_odometry_with_ideal_sensors_converges_with_the_period(fmus: dict[str, Path]) -> None:
    errors = []
    for ts in (0.01, 0.005, 0.0025):
        result = _run(fmus, dt=ts, stop_time=8.0, parameters={"controller": {"feedback": 1}})
        errors.append(result.metrics["odometry_pose_error_max"])
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    # measured 1.99 and 1.99: the midpoint-heading rule is second order (tests/test_sensors.py)
    assert orders == pytest.approx([2.0, 2.0], abs=0.1)
    assert errors[-1] < 1e-6


def test_odometry_with_coarse_encoders_degrades_tracking(fmus: dict[str, Path]) -> None:
    fine = _run(fmus, dt=0.002, parameters={"controller": {"feedback": 1, "encoder_counts": 4096}})
    coarse = _run(fmus, dt=0.002, parameters={"controller": {"feedback": 1, "encoder_counts": 512}})
    smoothed = _run(
        fmus, dt=0.002, parameters={"controller": {"feedback": 1, "encoder_counts": 512, "velocity_estimator": 1}}
    )
    assert coarse.metrics["velocity_estimate_error_rms"] > 3 * fine.metrics["velocity_estimate_error_rms"]
    # the windowed least-squares estimate recovers much of what the backward difference loses
    assert smoothed.metrics["velocity_estimate_error_rms"] < 0.5 * coarse.metrics["velocity_estimate_error_rms"]
    assert smoothed.metrics["error_final"] < coarse.metrics["error_final"]


def test_delay_of_one_period_is_jacobi_and_half_lies_between(fmus: dict[str, Path]) -> None:
    ts, stop = 0.01, 8.0
    none = _run(fmus, dt=ts, stop_time=stop)
    full = _run(fmus, dt=ts, stop_time=stop, parameters={"controller": {"delay": ts}})
    jacobi = _run(fmus, dt=ts, stop_time=stop, exchange="jacobi")
    assert _same(full, jacobi)  # tau = Ts with Gauss-Seidel is the Jacobi exchange, to the bit
    half = _run(fmus, dt=ts, stop_time=stop, parameters={"controller": {"delay": ts / 2}})
    assert not _same(half, none)
    assert not _same(half, full)
    errs = [r.metrics["error_rms"] for r in (none, half, full)]
    assert errs[0] < errs[1] < errs[2]  # measured 0.34123, 0.34269, 0.34442 m


def test_delay_is_not_rounded_to_the_base_step(fmus: dict[str, Path]) -> None:
    """tau = 3.7 ms on a 10 ms grid and on a 1 ms grid: the plant's steps are cut at t_k + tau in both."""
    cfg = {"controller": {"delay": 0.0037}}
    coarse = _run(fmus, dt=0.01, stop_time=4.0, parameters=cfg)
    fine = _run(fmus, dt=0.001, stop_time=4.0, steps={"controller": 0.01}, parameters=cfg)
    x_coarse, x_fine = coarse.simulation.column("plant.x"), fine.simulation.column("plant.x")[::10]
    # the same torque switching instants; only RK4's split of the steps differs (4.6e-12 m measured)
    np.testing.assert_allclose(x_coarse, x_fine, rtol=0, atol=1e-9)
    rounded = _run(
        fmus, dt=0.001, stop_time=4.0, steps={"controller": 0.01}, parameters={"controller": {"delay": 0.004}}
    )
    assert np.abs(rounded.simulation.column("plant.x")[::10] - x_coarse).max() > 1e-7


def test_jitter_is_reproducible_from_its_seed(fmus: dict[str, Path]) -> None:
    jit = {"jitter": 0.004, "seed": 7}
    a = _run(fmus, dt=0.01, stop_time=8.0, parameters={"controller": jit})
    b = _run(fmus, dt=0.01, stop_time=8.0, parameters={"controller": jit})
    c = _run(fmus, dt=0.01, stop_time=8.0, parameters={"controller": {**jit, "seed": 8}})
    normal = _run(fmus, dt=0.01, stop_time=8.0, parameters={"controller": {**jit, "jitter_distribution": 1}})
    periodic = _run(fmus, dt=0.01, stop_time=8.0)
    zero = _run(fmus, dt=0.01, stop_time=8.0, parameters={"controller": {"jitter": 0.0, "seed": 7}})
    assert _same(a, b)
    assert not _same(a, c)
    assert not _same(a, normal)
    assert not _same(a, periodic)
    assert _same(zero, periodic)
    assert a.metrics["controller_samples"] == periodic.metrics["controller_samples"] == 800


def test_fixed_point_in_the_loop(fmus: dict[str, Path]) -> None:
    ref = _run(fmus, dt=0.01)
    long = _run(fmus, dt=0.01, parameters={"controller": {"arithmetic": 2, "word_length": 64, "fraction_length": 40}})
    short = _run(fmus, dt=0.01, parameters={"controller": {"arithmetic": 2, "word_length": 12, "fraction_length": 8}})
    assert long.metrics["overflowed_samples"] == 0
    # within the 2048 LSB of tests/test_sensors.py (measured in the loop: ~440 LSB = 4e-10 N·m)
    lsb = 2.0**-40
    for u in ("controller.u1_cmd", "controller.u2_cmd"):
        np.testing.assert_allclose(long.simulation.column(u), ref.simulation.column(u), rtol=0, atol=2048 * lsb)
    assert short.metrics["overflowed_samples"] > 0  # counted, not hidden
    assert ref.metrics["overflowed_samples"] == 0
    assert long.metrics["operations_per_step"] == {"add": 32, "mul": 38, "trig": 2}
    assert long.metrics["execution_time_estimate"] == pytest.approx((32 * 2 + 38 * 50 + 600) / 16.78e6)


def test_dac_torques_sit_on_its_levels(fmus: dict[str, Path]) -> None:
    result = _run(fmus, dt=0.01, stop_time=4.0, parameters={"controller": {"dac_bits": 6}})
    lsb = 1.5 / 31  # symmetric: levels k * 1.5/31, |k| <= 31
    u = result.simulation.column("plant.u1")
    np.testing.assert_allclose(u / lsb, np.round(u / lsb), atol=1e-9)
    assert u.max() == pytest.approx(1.5)  # the full scales are levels
    assert u.min() == pytest.approx(-1.5)


@pytest.mark.pythonfmu_binary
@pytest.mark.parametrize(
    ("setting", "words"),
    [
        ("controller.encoder_counts=-1", "encoder_counts = -1 is not allowed"),
        ("controller.dac_bits=-3", "dac_bits = -3 is not allowed"),
        ("controller.dac_bits=1", "dac_bits = 1 is not allowed: it must be 0 (ideal) or lie in 2..32"),
        ("controller.encoder_counts=nan", "encoder_counts = nan is not allowed: it must be an integer"),
        ("controller.seed=inf", "seed = inf is not allowed: it must be an integer"),
        ("controller.encoder_counts=3000000000", "must fit a 32-bit integer"),
        ("controller.velocity_estimator=median", "'median' is not a known velocity_estimator choice"),
        ("controller.jitter_distribution=cauchy", "'cauchy' is not a known jitter_distribution choice"),
        ("controller.word_length=2", "word_length = 2 is not allowed: it must lie in 3..64"),
        ("controller.delay=-0.001", "delay = -0.001 is not allowed: it must lie in [0, Ts]"),
        ("controller.delay=0.02", "delay = 0.02 is not allowed"),
        ("controller.jitter=0.01", "jitter = 0.01 is not allowed: it must lie in [0, Ts)"),
        ("controller.jitter=-0.001", "jitter = -0.001 is not allowed"),
        ("controller.fraction_length=40", "fraction_length = 40 is not allowed"),
        ("controller.fraction_length=30", "fraction_length = 30 is not allowed: it must lie in 0..word_length-3"),
        ("controller.word_length=65", "word_length = 65 is not allowed: it must lie in 3..64"),
        ("controller.feedback=gps", "'gps' is not a known feedback choice; choose one of: ideal, odometry"),
        ("controller.arithmetic=bcd", "'bcd' is not a known arithmetic choice; choose one of: float64"),
        ("controller.velocity_window=1", "velocity_window = 1 is not allowed"),
        ("controller.Ts=0.02", "controller.Ts is the controller's step"),
    ],
)
def test_bad_onboard_settings(tmp_path: Path, capsys: pytest.CaptureFixture[str], setting: str, words: str) -> None:
    out = tmp_path / "run"
    assert main(["run", "--no-plot", "--stop-time", "1", "--set", setting, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert words in err, err
    assert not out.exists()


def test_delay_with_jacobi_is_rejected(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    args = ["run", "--exchange", "jacobi", "--set", "controller.delay=0.005", "--out", str(tmp_path / "x")]
    assert main(args) == 2
    assert "a Jacobi exchange already delays the torque" in capsys.readouterr().err


def test_jitter_and_delay_together_on_two_grids(fmus: dict[str, Path]) -> None:
    """Jitter plus delay: the events fall where the controller says, whatever the base grid."""
    cfg = {"controller": {"jitter": 0.006, "delay": 0.0037, "seed": 3, "jitter_distribution": 1}}
    coarse = _run(fmus, dt=0.01, stop_time=4.0, parameters=cfg)
    fine = _run(fmus, dt=0.001, stop_time=4.0, steps={"controller": 0.01}, parameters=cfg)
    # the same switching instants; only RK4's split of the plant's steps differs (2.0e-12 m measured)
    np.testing.assert_allclose(
        coarse.simulation.column("plant.x"), fine.simulation.column("plant.x")[::10], rtol=0, atol=1e-9
    )
    plain = _run(fmus, dt=0.01, stop_time=4.0, parameters={"controller": {"jitter": 0.006, "seed": 3}})
    assert not _same(coarse, plain)
