"""The odometry's body rate from a rate gyro on the body (``body_rate = gyro``), or dropped (``none``).

Tier (a): ``mk_onboard.Onboard`` fed chosen inputs, against what the gyro model and (11) say by hand.
Tier (c): the controller FMU on the full plant, through the master: the reading is the plant's rate
plus the bias at every sample, and the controller's pose error is the odometry recomputed from the rows.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path

import pytest

from cosim.config import RunConfig
from cosim.experiment import run
from fmu_src import mk_model as mk
from fmu_src import mk_sensors
from fmu_src.mk_onboard import Measured, Onboard
from fmu_src.mk_variables import BODY_RATE, CONTROLLER, FEEDBACK, parameter_defaults

TS = 0.01
R = mk.PAPER_ROBOT.R
GYRO, PLANT_RATE, NONE = BODY_RATE["gyro"], BODY_RATE["plant"], BODY_RATE["none"]


def _onboard(**changes: float | int) -> Onboard:
    return Onboard(parameter_defaults(CONTROLLER, Ts=TS, feedback=FEEDBACK["odometry"], **changes))


def _drive(onboard: Onboard, rates: list[float]) -> list[tuple[float, float]]:
    """Step ``onboard`` at Ts with the wheels still and the body rate ``rates[k]``: (x_hat, alpha_dot_hat) each."""
    seen = []
    for k, rate in enumerate(rates):
        assert onboard.step(k * TS, TS, Measured(alpha_dot=rate)) is None
        seen.append((onboard.x_hat, onboard.alpha_dot_hat))
    return seen


def test_a_gyro_bias_drifts_the_travel_by_r_times_the_bias() -> None:
    """Wheels still, body still, bias b: the odometry's body term R·Δα grows by R·b·Ts per sample (heading 0)."""
    bias, n = 0.02, 200
    seen = _drive(_onboard(body_rate=GYRO, gyro_bias=bias), [0.0] * n)
    assert all(hat == bias for _, hat in seen)
    # the first sample starts the odometry; each later one adds the trapezoid 0.5·(b + b)·Ts times R
    x = 0.0
    for k in range(1, n):
        x += R * (0.5 * (bias + bias) * TS)
        assert seen[k][0] == pytest.approx(x, rel=1e-12, abs=0.0)  # the same sum, in the onboard's own order
    assert seen[-1][0] == pytest.approx(R * bias * (n - 1) * TS, rel=1e-12)  # 1.0e-3 m after 2 s


def test_an_ideal_gyro_is_the_plant_rate_and_none_drops_the_term() -> None:
    rates = [0.3 * math.sin(0.05 * k) for k in range(300)]
    plant = _drive(_onboard(body_rate=PLANT_RATE), rates)
    gyro = _drive(_onboard(body_rate=GYRO), rates)
    assert gyro == plant  # bias, noise and resolution 0: the reading is the rate itself
    assert any(x != 0.0 for x, _ in plant)
    dropped = _drive(_onboard(body_rate=NONE), rates)
    assert dropped == _drive(_onboard(body_rate=PLANT_RATE), [0.0] * len(rates))
    assert all(hat == 0.0 for _, hat in dropped)


@pytest.mark.parametrize(
    ("rate", "reading"), [(0.0149, 0.01), (0.0151, 0.02), (-0.0151, -0.02), (0.0, 0.0), (0.5, 0.5)]
)
def test_the_reading_is_rounded_to_its_resolution(rate: float, reading: float) -> None:
    (_, hat), *_ = _drive(_onboard(body_rate=GYRO, gyro_lsb=0.01), [rate])
    assert hat == pytest.approx(reading, abs=1e-15)  # k·0.01 for an integer k (0.01 itself is not exact)
    assert mk_sensors.gyro_rate(rate, 0.0, 0.0, 0.01) == hat


def test_a_resolution_finer_than_any_float_leaves_the_reading() -> None:
    """reading/lsb overflows for lsb = 5e-324 and any rate above ~1e-15 rad/s: the reading itself, not a failure."""
    seen = _drive(_onboard(body_rate=GYRO, gyro_lsb=5e-324), [0.3, 0.0, -2.0])
    assert [hat for _, hat in seen] == [0.3, 0.0, -2.0]
    assert mk_sensors.gyro_rate(0.3, 0.0, 0.0, 5e-324) == 0.3


def test_the_noise_is_white_gaussian_of_its_deviation_and_seeded() -> None:
    sigma, rate, n = 0.05, 0.3, 20_000
    errors = [hat - rate for _, hat in _drive(_onboard(body_rate=GYRO, gyro_noise=sigma), [rate] * n)]
    # four standard errors: of the mean sigma/sqrt(n), of the deviation sigma/sqrt(2n) (Gaussian)
    assert abs(statistics.fmean(errors)) < 4 * sigma / math.sqrt(n)
    assert abs(statistics.stdev(errors) - sigma) < 4 * sigma / math.sqrt(2 * n)
    lag1 = statistics.correlation(errors[:-1], errors[1:])
    assert abs(lag1) < 4 / math.sqrt(n)  # white: the lag-1 correlation of independent draws is ~N(0, 1/n)
    again = [hat - rate for _, hat in _drive(_onboard(body_rate=GYRO, gyro_noise=sigma), [rate] * n)]
    assert again == errors
    other = [hat - rate for _, hat in _drive(_onboard(body_rate=GYRO, gyro_noise=sigma, seed=2), [rate] * 50)]
    assert other != errors[:50]


def test_the_gyro_noise_does_not_move_the_jitter() -> None:
    """Jitter and noise draw from separate seeded sequences: the sampling instants stay where they were."""

    def instants(**changes: float | int) -> list[float]:
        onboard = _onboard(jitter=0.004, **changes)
        t, seen = 0.0, []
        while len(seen) < 100:
            before = onboard.n_samples
            assert onboard.step(t, onboard.t_next - t, Measured(alpha_dot=0.1)) is None
            if onboard.n_samples > before:
                seen.append(t)
            t = onboard.t_next
        return seen

    assert instants(body_rate=GYRO, gyro_noise=0.1) == instants(body_rate=GYRO)


@pytest.mark.pythonfmu_binary
def test_the_fmu_reads_the_plant_rate_through_the_gyro(fmus: dict[str, Path]) -> None:
    """Full plant, odometry, gyro bias 0.02 rad/s on the circle: each reading is the plant's rate + bias.

    The controller's pose error is the odometry (11) recomputed from the recorded rows with those readings;
    measured: 0.028 m, where the ideal gyro's is 1.9e-4 m (``tests/test_full_plant.py``).  The bias drifts the
    travel by R·b = 5.1 mm/s along the heading: on the circle the heading turns it round (the error swings
    between 3 and 10 mm with the circle's 8 s period), once the robot stands (24 s) it grows 4.8 mm/s.
    """
    bias = 0.02
    parameters = {
        "plant": {"model": 1, "h_max": 0.002},
        "controller": {"feedback": FEEDBACK["odometry"], "body_rate": GYRO, "gyro_bias": bias},
    }
    sim = run(RunConfig(dt=TS, stop_time=32.0, parameters=parameters), fmus).simulation
    assert sim.status == "ok"
    rate, hat = sim.column("plant.alpha_dot"), sim.column("controller.alpha_dot_hat")
    # row k holds the plant's rate at t_k and the controller's outputs after its step from t_(k-1): the
    # reading of the sample at t_(k-1)
    readings = list(hat[1:])
    assert readings == [r + bias for r in rate[:-1]]
    phi1, phi2, x, y = (sim.column(f"plant.{c}") for c in ("phi1", "phi2", "x", "y"))
    o = mk_sensors.odometry_start(0.0, 0.0, 0.0, phi1[0], phi2[0])
    worst = 0.0  # the pose error of the latest sample, as the controller reports it: up to t_(n-2)
    for k in range(1, len(readings)):
        dalpha = 0.5 * (readings[k - 1] + readings[k]) * TS
        o = mk_sensors.odometry_update(o, phi1[k], phi2[k], R, mk.PAPER_ROBOT.d, 0.0, (phi1[0], phi2[0]), dalpha)
        worst = max(worst, math.hypot(o.x - x[k], o.y - y[k]))
    reported = sim.column("controller.pose_error_max")[-1]
    assert reported == pytest.approx(worst, rel=1e-9)  # the same operations; the rows are the plant's outputs
    assert reported > 0.01


@pytest.mark.pythonfmu_binary
def test_the_fmu_drops_the_body_term_with_none(fmus: dict[str, Path]) -> None:
    """``body_rate = none`` is (11) without R·dalpha: on the full plant the estimate drifts with the body's swing."""
    parameters = {
        "plant": {"model": 1, "h_max": 0.002},
        "controller": {"feedback": FEEDBACK["odometry"], "body_rate": NONE},
    }
    sim = run(RunConfig(dt=TS, stop_time=32.0, parameters=parameters), fmus).simulation
    assert sim.status == "ok"
    assert not sim.column("controller.alpha_dot_hat").any()
    phi1, phi2, x, y = (sim.column(f"plant.{c}") for c in ("phi1", "phi2", "x", "y"))
    o = mk_sensors.odometry_start(0.0, 0.0, 0.0, phi1[0], phi2[0])
    worst = 0.0
    for k in range(1, len(phi1) - 1):  # the latest sample the controller reports is at t_(n-2)
        o = mk_sensors.odometry_update(o, phi1[k], phi2[k], R, mk.PAPER_ROBOT.d, 0.0, (phi1[0], phi2[0]))
        worst = max(worst, math.hypot(o.x - x[k], o.y - y[k]))
    reported = sim.column("controller.pose_error_max")[-1]
    assert reported == pytest.approx(worst, rel=1e-9)  # the same operations; the rows are the plant's outputs
    assert reported > 0.1  # measured 0.20 m; the plant's rate gives 1.9e-4 m (tests/test_full_plant.py)
