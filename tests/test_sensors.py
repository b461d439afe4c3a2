"""Tier (a): encoders, odometry, wheel-rate estimates, DAC and the controller's number formats."""

from __future__ import annotations

import math
import random

import pytest

from fmu_src import mk_arith as ar
from fmu_src import mk_model as mk
from fmu_src import mk_sensors as ms


@pytest.mark.parametrize("counts", [1, 7, 512, 4096, 100_000])
def test_quantised_angle_within_one_count(counts: int) -> None:
    q = 2 * math.pi / counts
    rng = random.Random(counts)
    for _ in range(500):
        phi = rng.uniform(-200.0, 200.0)
        reading = ms.encoder_angle(phi, counts)
        assert 0.0 <= phi - reading < q * (1 + 1e-12)  # a count is reported once reached
        assert round(reading / q) * q == pytest.approx(reading, abs=1e-9 * q)  # on the count grid


def test_ideal_encoder_is_exact() -> None:
    assert ms.encoder_angle(1.2345, 0) == 1.2345


def _wheels(t: float) -> tuple[float, float]:
    """Smooth wheel angles [rad] of a curving drive, and their exact pose by fine integration below."""
    return 3.0 * t + 0.4 * math.sin(1.3 * t), 3.4 * t - 0.3 * math.cos(0.9 * t) + 0.3


def _true_pose(t_end: float, R: float, d: float, n: int = 200_000) -> tuple[float, float]:
    """Reference: (3) integrated with the exact wheel rates by the composite midpoint rule, n steps."""
    x = y = 0.0
    h = t_end / n
    for i in range(n):
        t = (i + 0.5) * h
        p1, p2 = _wheels(t)
        r1 = 3.0 + 0.52 * math.cos(1.3 * t)
        r2 = 3.4 + 0.27 * math.sin(0.9 * t)
        theta = R / (2 * d) * ((p2 - _wheels(0)[1]) - (p1 - _wheels(0)[0]))
        v = R / 2 * (r1 + r2)
        x += h * v * math.cos(theta)
        y += h * v * math.sin(theta)
    return x, y


def _odometry(t_end: float, ts: float, R: float, d: float) -> tuple[float, float]:
    p1, p2 = _wheels(0.0)
    s = ms.odometry_start(0.0, 0.0, 0.0, p1, p2)
    for k in range(1, round(t_end / ts) + 1):
        a1, a2 = _wheels(k * ts)
        s = ms.odometry_update(s, a1, a2, R, d, 0.0, (p1, p2))
    return s.x, s.y


def test_odometry_converges_with_order_two() -> None:
    R, d, t_end = 0.254, 0.225, 4.0
    ref = _true_pose(t_end, R, d)
    errors = [math.dist(_odometry(t_end, ts, R, d), ref) for ts in (0.04, 0.02, 0.01)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert orders == pytest.approx([2.0, 2.0], abs=0.15)  # the midpoint-heading rule is second order


@pytest.mark.parametrize("estimator", ["backward", "least_squares"])
def test_wheel_rate_estimators_are_exact_on_a_line(estimator: str) -> None:
    times = [0.0, 0.01, 0.021, 0.03]
    angles = [0.5 + 2.5 * t for t in times]
    assert ms.wheel_rate(times, angles, ms.VELOCITY_ESTIMATORS[estimator]) == pytest.approx(2.5, rel=1e-12)
    assert ms.wheel_rate(times[:1], angles[:1], ms.VELOCITY_ESTIMATORS[estimator]) == 0.0


def test_least_squares_averages_quantisation_noise() -> None:
    """On a quantised ramp the windowed least-squares slope scatters less than the backward difference."""
    counts, rate, ts = 512, 2.0, 0.002
    times = [k * ts for k in range(400)]
    angles = [ms.encoder_angle(rate * t + 0.1, counts) for t in times]
    spread = {}
    for name, code in ms.VELOCITY_ESTIMATORS.items():
        est = [ms.wheel_rate(times[k - 8 : k], angles[k - 8 : k], code) for k in range(8, 400)]
        spread[name] = max(abs(e - rate) for e in est)
    assert spread["least_squares"] < 0.5 * spread["backward"]


@pytest.mark.parametrize("bits", [2, 4, 8, 12])
def test_dac_levels(bits: int) -> None:
    lsb = 1.5 / (2 ** (bits - 1) - 1)
    rng = random.Random(bits)
    for _ in range(300):
        u = rng.uniform(-3, 3)
        out = ms.dac(u, 1.5, bits)
        assert abs(round(out / lsb) - out / lsb) < 1e-9  # a level
        assert -1.5 <= out <= 1.5
        clipped = min(max(u, -1.5), 1.5)
        assert abs(out - clipped) <= lsb / 2 + 1e-12  # the nearest level
    assert ms.dac(5.0, 1.5, 2) == 1.5
    assert ms.dac(-5.0, 1.5, 2) == -1.5
    assert ms.dac(0.1, 1.5, 2) == 0.0
    assert ms.dac(0.7, 1.5, 0) == 0.7
    assert ms.dac(2.0, 1.5, 0) == 1.5


LAW = mk.ControlLaw(
    mk.coefficients(mk.PAPER_ROBOT._replace(alpha=0.2)), **mk.PAPER_CONTROLLER._replace(delta=0.3)._asdict()
)
INV = ar.reciprocals(LAW)


def _cases(n: int) -> list[tuple[list[float], tuple]]:
    rng = random.Random(3)
    out = []
    for _ in range(n):
        state = [
            rng.uniform(-1.5, 1.5),
            rng.uniform(-1.5, 1.5),
            rng.uniform(-6, 6),
            rng.uniform(-1, 1),
            rng.uniform(-1, 1),
        ]
        out.append((state, mk.circle(rng.uniform(0, 24))))
    return out


def test_float64_arithmetic_path_is_the_model_law() -> None:
    for state, ref in _cases(100):
        (u1, u2), z = mk.control(LAW, *state, ref)
        (v1, v2), w = ar.control_in(ar.Float64(), LAW, INV, *state, ref)
        # the same law with reciprocals instead of divisions: round-off only
        assert (v1, v2, *w) == pytest.approx((u1, u2, *z), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize(("word", "frac"), [(64, 40), (48, 30), (32, 16)])
def test_long_fixed_point_matches_float64_within_its_resolution(word: int, frac: int) -> None:
    lsb = 2.0**-frac
    for state, ref in _cases(100):
        (u1, u2), _ = mk.control(LAW, *state, ref)
        fixed = ar.Fixed(word, frac)
        (v1, v2), _ = ar.control_in(fixed, LAW, INV, *state, ref)
        assert fixed.overflows == 0
        # ~70 operations, each rounding by at most 1 LSB, times gains of up to ~20 on the way
        # to u (K0 = 10, 1/g_b = 2.5, M ~ 1.4), plus CORDIC's ~frac LSB: within 2048 LSB
        assert abs(v1 - u1) < 2048 * lsb
        assert abs(v2 - u2) < 2048 * lsb


def test_float32_matches_float64_to_single_precision() -> None:
    for state, ref in _cases(100):
        (u1, u2), _ = mk.control(LAW, *state, ref)
        (v1, v2), _ = ar.control_in(ar.Float32(), LAW, INV, *state, ref)
        scale = max(1.0, abs(u1), abs(u2))
        assert abs(v1 - u1) < 2e-4 * scale  # 2^-24 ~ 6e-8 per operation, amplified as above (< 2048x)
        assert abs(v2 - u2) < 2e-4 * scale


def test_short_fixed_point_overflows_and_counts_it() -> None:
    fixed = ar.Fixed(12, 8)  # range +-8: the start of the circle asks for more
    (u1, u2), _ = ar.control_in(fixed, LAW, INV, 0.0, 0.0, 0.0, 0.0, 0.0, mk.circle(0.0))
    assert fixed.overflows > 0
    assert max(abs(u1), abs(u2)) <= 8.0


@pytest.mark.parametrize("frac", [12, 20, 30])
def test_cordic(frac: int) -> None:
    fixed = ar.Fixed(frac + 4, frac)
    for a in [-7.0, -3.1, -1.6, -0.5, 0.0, 0.3, 1.5, 2.9, 6.5]:
        s, c = fixed.sin_cos(fixed.const(a))
        # frac iterations leave an angle error ~2^-frac, plus ~frac roundings of the shifts
        assert fixed.value(s) == pytest.approx(math.sin(a), abs=(frac + 4) * 2.0**-frac)
        assert fixed.value(c) == pytest.approx(math.cos(a), abs=(frac + 4) * 2.0**-frac)


def test_operation_counts_and_execution_time() -> None:
    counter = ar.Float64()
    ar.control_in(counter, LAW, INV, 0.1, 0.2, 0.3, 0.4, 0.5, mk.circle(1.0))
    # counted by hand in mk_law.control_law (tests/test_law.py); unchanged since the law was written once
    assert (counter.adds, counter.muls, counter.trigs) == (32, 38, 2)
    t = ar.execution_time(counter, 16.78e6, 2, 50, 300)
    assert t == pytest.approx((32 * 2 + 38 * 50 + 2 * 300) / 16.78e6, rel=1e-15)


def test_fixed_point_rejects_bad_formats() -> None:
    with pytest.raises(ValueError, match="word = 16, frac = 14"):
        ar.Fixed(16, 14)
    with pytest.raises(ValueError, match="word = 65"):
        ar.Fixed(65, 10)
