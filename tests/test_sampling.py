"""Tier (a): the onboard computer without pythonfmu: its sampling clock and its controller (``fmu_src.mk_onboard``)."""

from __future__ import annotations

import itertools
import math
import random
import subprocess
import sys

import pytest

from fmu_src import mk_model as mk
from fmu_src.mk_onboard import INITIAL_OUTPUTS, SAMPLE_OUTPUTS, STEP_OUTPUTS, Measured, Onboard, SampleClock
from fmu_src.mk_variables import CONTROLLER, JITTER_DISTRIBUTIONS, parameter_defaults

TS = 0.01
TOL = 1e-9 * TS  # the clock's: times closer than this are one instant (mk_onboard's docstring)


def _drive(clock: SampleClock, stop: float) -> list[tuple[str, float, tuple[float, float]]]:
    """Step the clock as an event-driven master does: each step ends at the ``t_next`` of the one before.

    At each step start ``t``: the releases due, then the sample due (its command ``(k, -k)``).
    Returns the events ``(kind, t, command)`` in order, kind ``"sample"`` or ``"apply"`` (a command
    takes effect at ``t``).
    """
    events: list[tuple[str, float, tuple[float, float]]] = []
    t, t_next = 0.0, clock.next_event_after(0.0)
    while t < stop - TOL:
        released = clock.release(t)
        if released is not None:
            events.append(("apply", t, released))
        if clock.sample_due(t):
            command = (float(clock.k), -float(clock.k))
            events.append(("sample", t, command))
            now = clock.sampled(t, command)
            if now is not None:
                events.append(("apply", t, now))
        end = t_next
        assert end > t + TOL, "a step of no length"
        t_next = clock.next_event_after(end)
        t = end
    return events


def _times(events: list[tuple[str, float, tuple[float, float]]], kind: str) -> list[float]:
    return [t for k, t, _ in events if k == kind]


def test_periodic_sampling_is_at_k_ts_and_applies_at_once() -> None:
    events = _drive(SampleClock(TS), stop=1.0)
    samples = _times(events, "sample")
    assert samples == [k * TS for k in range(100)]  # t_k = k*Ts from the counter k: exact
    assert _times(events, "apply") == samples  # no delay: each command at its own sample
    assert [c for kind, _, c in events if kind == "apply"] == [(float(k), -float(k)) for k in range(100)]


@pytest.mark.parametrize(("distribution", "seed"), [("uniform", 7), ("uniform", 8), ("normal", 7)])
def test_jittered_instants_are_the_documented_draws_of_the_seed(distribution: str, seed: int) -> None:
    """j_k in order from random.Random(seed): uniform J*U[0, 1), or min(|N(0, J/3)|, the float below J)."""
    jitter = 0.004
    clock = SampleClock(TS, jitter=jitter, distribution=JITTER_DISTRIBUTIONS[distribution], seed=seed)
    rng = random.Random(seed)
    expected = []
    for k in range(200):
        if distribution == "uniform":
            j = rng.random() * jitter
        else:
            j = min(abs(rng.gauss(0.0, jitter / 3.0)), math.nextafter(jitter, 0.0))
        expected.append(k * TS + j)
    assert _times(_drive(clock, stop=2.0), "sample") == expected
    assert all(k * TS <= t < k * TS + jitter for k, t in enumerate(expected))


def test_jitter_does_not_depend_on_the_order_instants_are_asked_for() -> None:
    ahead, in_order = SampleClock(TS, jitter=0.003, seed=3), SampleClock(TS, jitter=0.003, seed=3)
    late = ahead.sample_time(9)
    assert [ahead.sample_time(k) for k in range(10)] == [in_order.sample_time(k) for k in range(10)]
    assert late == in_order.sample_time(9)
    assert SampleClock(TS, jitter=0.003, seed=4).sample_time(9) != late


def test_a_delayed_command_takes_effect_delay_after_its_sample_in_order() -> None:
    delay = 0.0037
    events = _drive(SampleClock(TS, delay=delay), stop=0.5)
    samples, applied = _times(events, "sample"), _times(events, "apply")
    assert samples == [k * TS for k in range(50)]
    # the master steps to each release: t_k + delay, within round-off of the sum
    assert applied == pytest.approx([k * TS + delay for k in range(50)], abs=TOL)
    assert [c for kind, _, c in events if kind == "apply"] == [(float(k), -float(k)) for k in range(50)]
    # every event is its own step end: sample, release, sample, ... (no release is skipped or merged)
    assert [kind for kind, _, _ in events] == ["sample", "apply"] * 50


def test_a_delay_of_one_period_applies_each_command_at_the_next_sample() -> None:
    events = _drive(SampleClock(TS, delay=TS), stop=0.3)
    # at t_k the command of sample k-1 takes effect, then sample k is taken: one sample of delay
    assert [(kind, round(t / TS), c) for kind, t, c in events][:5] == [
        ("sample", 0, (0.0, -0.0)),
        ("apply", 1, (0.0, -0.0)),
        ("sample", 1, (1.0, -1.0)),
        ("apply", 2, (1.0, -1.0)),
        ("sample", 2, (2.0, -2.0)),
    ]
    ends = sorted({t for _, t, _ in events})
    assert ends == pytest.approx([k * TS for k in range(30)], abs=TOL)  # no step between t_k and t_k + tau


def test_with_jitter_a_delay_of_one_period_releases_in_sample_order() -> None:
    """tau = Ts with jitter: a release can fall after the next sample; the commands still apply in order."""
    clock = SampleClock(TS, delay=TS, jitter=0.006, seed=11)
    events = _drive(clock, stop=1.0)
    samples = _times(events, "sample")
    applied = [(t, c) for kind, t, c in events if kind == "apply"]
    assert [c for _, c in applied] == [(float(k), -float(k)) for k in range(len(applied))]
    assert [t for t, _ in applied] == pytest.approx([t + TS for t in samples[: len(applied)]], abs=TOL)
    overtaken = [k for k in range(len(applied) - 1) if samples[k + 1] < applied[k][0]]
    assert overtaken  # this seed has samples taken before the previous torque took effect


@pytest.mark.parametrize(("offset", "next_is"), [(0.0, 1), (0.5 * TOL, 1), (-0.5 * TOL, 1), (-2 * TOL, 0)])
def test_next_event_counts_an_end_within_the_tolerance_as_at_the_sample(offset: float, next_is: int) -> None:
    """A step that ends within 1e-9*Ts of t_0 takes that sample at the next start: its next event is t_1."""
    clock = SampleClock(TS, jitter=0.002, seed=1)  # t_0 = j_0 > 0: not at the start
    t0 = clock.sample_time(0)
    assert t0 > 0.0
    assert clock.next_event_after(t0 + offset) == clock.sample_time(next_is)
    assert not clock.sample_due(t0 - 2 * TOL)
    assert clock.sample_due(t0 - 0.5 * TOL)


def test_with_a_delay_the_next_event_after_a_sample_is_its_release() -> None:
    clock = SampleClock(TS, delay=0.004)
    assert clock.next_event_after(0.0) == 0.004  # sampled at 0 (the start of the next step), released at 0.004
    clock.sampled(0.0, (1.0, 2.0))
    assert clock.pending == ((0.004, 1.0, 2.0),)
    assert clock.next_event_after(0.001) == 0.004
    assert clock.next_event_after(0.004) == TS  # the release counts as due at 0.004: then the next sample
    assert clock.release(0.004 - 0.5 * TOL) == (1.0, 2.0)
    assert clock.pending == ()


def test_a_delay_within_the_tolerance_is_no_delay() -> None:
    clock = SampleClock(TS, delay=0.5 * TOL)
    assert clock.sampled(0.0, (1.0, 2.0)) == (1.0, 2.0)
    assert clock.pending == ()


def test_release_takes_every_command_due_and_returns_the_latest() -> None:
    clock = SampleClock(TS, delay=TS)
    clock.sampled(0.0, (1.0, 1.0))
    clock.sampled(0.001, (2.0, 2.0))  # a master that skipped a release: both are due by now
    assert clock.release(0.005) is None
    assert clock.release(0.02) == (2.0, 2.0)
    assert clock.pending == ()


# -- the onboard controller ---------------------------------------------------------------------------------


def _onboard(**changes: float) -> Onboard:
    return Onboard(parameter_defaults(CONTROLLER, **changes))


def test_the_outputs_are_the_controllers_each_set_once() -> None:
    names = INITIAL_OUTPUTS + SAMPLE_OUTPUTS + STEP_OUTPUTS
    assert len(set(names)) == len(names)
    assert set(names) == {v.name for v in CONTROLLER if v.causality == "output"}
    onboard = _onboard()
    starts = {v.name: v.start for v in CONTROLLER if v.name in SAMPLE_OUTPUTS}
    assert {name: getattr(onboard, name) for name in SAMPLE_OUTPUTS} == starts  # before any sample


def test_a_sample_applies_the_law_to_the_inputs_and_holds_the_torque() -> None:
    onboard = _onboard()
    measured = Measured(x=0.05, y=-0.02, theta=0.1, eta1=0.2, eta2=0.25)
    assert onboard.step(0.0, 0.01, measured) is None
    law = mk.ControlLaw(mk.coefficients(mk.PAPER_ROBOT), **mk.PAPER_CONTROLLER._asdict())
    (u1, u2), zeta = mk.control(law, 0.05, -0.02, 0.1, 0.2, 0.25, mk.circle(0.0))
    assert (onboard.u1_cmd, onboard.u2_cmd) == (u1, u2)
    assert (onboard.u1, onboard.u2) == (min(max(u1, -1.5), 1.5), min(max(u2, -1.5), 1.5))
    assert (onboard.zeta1, onboard.zeta2) == zeta
    assert (onboard.zeta1_d, onboard.zeta2_d) == mk.circle(0.0)[0]
    # t_next is the end of the next step: the one from Ts, which samples at its start, ends at 2 Ts
    assert (onboard.n_samples, onboard.t_next) == (1, 2 * TS)
    assert onboard.step(0.005, 0.005, Measured(x=3.0)) is None  # between samples: held, nothing sampled
    assert (onboard.u1_cmd, onboard.n_samples) == (u1, 1)


def test_saturation_and_the_dac_are_counted_and_on_their_levels() -> None:
    onboard = _onboard(u_max=0.2, dac_bits=4)
    onboard.step(0.0, TS, Measured())  # 1 m off the circle's start: the law asks for more than 0.2 N·m
    assert max(abs(onboard.u1_cmd), abs(onboard.u2_cmd)) > 0.2
    lsb = 0.2 / 7  # 4 bits: levels k*u_max/(2^3 - 1)
    for u in (onboard.u1, onboard.u2):
        assert abs(u) <= 0.2
        assert u / lsb == pytest.approx(round(u / lsb), abs=1e-9)
    assert onboard.n_saturated == 1


def test_a_delayed_torque_takes_effect_at_its_release() -> None:
    onboard = _onboard(delay=0.004)
    assert onboard.t_next == 0.004  # before the first step: sampled at 0, released at 0.004
    assert onboard.step(0.0, 0.004, Measured(eta1=0.3)) is None
    assert (onboard.u1, onboard.u2, onboard.t_next) == (0.0, 0.0, TS)  # the start value until the release
    assert onboard.step(0.004, 0.006, Measured(x=5.0)) is None
    expected = (min(max(onboard.u1_cmd, -1.5), 1.5), min(max(onboard.u2_cmd, -1.5), 1.5))
    assert (onboard.u1, onboard.u2) == expected
    assert onboard.t_next == pytest.approx(TS + 0.004, abs=TOL)  # the next step samples at Ts, releases at Ts + tau


def test_odometry_of_a_straight_drive_is_exact() -> None:
    """Driving straight at phi = 3 rad/s: x = R*phi, eta = R/2*phi'; odometry (11) and the backward rate are exact."""
    R, rate = 0.254, 3.0
    onboard = _onboard(feedback=1)
    for k in range(50):
        t = k * TS
        phi = rate * t
        measured = Measured(x=R * phi, eta1=R / 2 * rate, eta2=R / 2 * rate, phi1=phi, phi2=phi)
        assert onboard.step(t, TS, measured) is None
    # 49 midpoint updates, each a few roundings of ~1 m: 1e-13 m
    assert onboard.x_hat == pytest.approx(R * rate * 49 * TS, abs=1e-13)
    assert (onboard.y_hat, onboard.theta_hat) == (0.0, 0.0)
    assert onboard.eta1_hat == pytest.approx(R / 2 * rate, rel=1e-12)  # a difference quotient of exact ramps
    assert onboard.pose_error_max < 1e-13
    assert onboard.velocity_error < 1e-12  # (the first sample has no rate yet: 0, so not the maximum)


def test_ideal_feedback_uses_the_inputs_and_reports_no_estimate_error() -> None:
    onboard = _onboard()
    onboard.step(0.0, TS, Measured(x=0.3, y=0.1, theta=0.2, eta1=0.1, eta2=0.2, phi1=50.0, phi2=-50.0))
    assert (onboard.x_hat, onboard.y_hat, onboard.theta_hat, onboard.eta1_hat, onboard.eta2_hat) == (
        0.3,
        0.1,
        0.2,
        0.1,
        0.2,
    )
    assert onboard.pose_error_max == onboard.heading_error_max == onboard.velocity_error_max == 0.0


def test_a_non_finite_torque_fails_the_step_and_takes_no_sample() -> None:
    onboard = _onboard()
    failure = onboard.step(0.0, TS, Measured(theta=math.inf))
    assert failure == "control law gave non-finite torques (nan, nan) at t = 0.0 s"
    assert (onboard.n_samples, onboard.clock.k, onboard.u1_cmd) == (0, 0, 0.0)


def test_a_short_fixed_point_word_overflows_and_counts_it() -> None:
    onboard = _onboard(arithmetic=2, word_length=12, fraction_length=8)  # range +-8: the circle's start asks more
    onboard.step(0.0, TS, Measured())
    assert onboard.n_overflow == 1
    assert max(abs(onboard.u1_cmd), abs(onboard.u2_cmd)) <= 8.0


def test_the_execution_time_estimate_is_the_operations_at_the_clock() -> None:
    onboard = _onboard(clock_hz=1e6, cycles_add=3, cycles_mul=40, cycles_trig=200)
    assert (onboard.ops_add, onboard.ops_mul, onboard.ops_trig) == (32, 38, 2)  # tests/test_law.py, by hand
    assert onboard.exec_time == pytest.approx((32 * 3 + 38 * 40 + 2 * 200) / 1e6, rel=1e-15)


def test_unknown_settings_are_refused_by_name() -> None:
    with pytest.raises(KeyError, match="'Tss' is not a parameter; valid: R, d, "):
        Onboard({**parameter_defaults(CONTROLLER), "Tss": 0.01})
    with pytest.raises(KeyError, match="'gain' is not a parameter"):
        parameter_defaults(CONTROLLER, gain=3.0)


def test_the_plain_modules_import_without_pythonfmu() -> None:
    code = (
        "import sys\n"
        "import fmu_src.mk_onboard, fmu_src.mk_settings, fmu_src.mk_law, fmu_src.mk_arith\n"
        "assert 'pythonfmu' not in sys.modules, sorted(m for m in sys.modules if 'pythonfmu' in m)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_a_coarse_encoder_feeds_the_odometry_its_counts() -> None:
    """With 64 counts the estimate is the odometry (11) of floor(phi/q)*q, written out here."""
    counts, R, d = 64, 0.254, 0.225
    q = 2 * math.pi / counts
    onboard = _onboard(feedback=1, encoder_counts=counts)
    angles = [(0.11 * k, 0.13 * k) for k in range(6)]
    for k, (p1, p2) in enumerate(angles):
        onboard.step(k * TS, TS, Measured(phi1=p1, phi2=p2))
    read = [(math.floor(p1 / q) * q, math.floor(p2 / q) * q) for p1, p2 in angles]
    x = y = theta = 0.0
    for (a1, a2), (b1, b2) in itertools.pairwise(read):
        new_theta = R / (2 * d) * ((b2 - read[0][1]) - (b1 - read[0][0]))
        ds = R / 2 * ((b1 - a1) + (b2 - a2))
        x += ds * math.cos((theta + new_theta) / 2)
        y += ds * math.sin((theta + new_theta) / 2)
        theta = new_theta
    assert theta != 0.0  # the counts turned the estimate
    # the same formulas, possibly in another order: round-off of a few operations on values ~0.1
    assert (onboard.x_hat, onboard.y_hat, onboard.theta_hat) == pytest.approx((x, y, theta), rel=1e-12, abs=1e-15)
