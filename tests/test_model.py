"""Tier (a): the model math of ``fmu_src.mk_model``, imported directly, against independent derivations."""

from __future__ import annotations

import math
import random

import pytest

from fmu_src import mk_model as mk

ROBOTS = [
    mk.PAPER_ROBOT,
    mk.PAPER_ROBOT._replace(alpha=0.3),
    mk.Robot(R=0.1, d=0.4, l=0.3, lc=0.2, rc=0.05, mc=3.0, mo=1.5, mk=0.7, k1=0.2, alpha=-0.8),
]


def _random_states(n: int, seed: int) -> list[tuple[float, ...]]:
    rng = random.Random(seed)
    return [tuple(rng.uniform(-1.0, 1.0) for _ in range(6)) for _ in range(n)]


def test_paper_mass_matrix_entries() -> None:
    # the project's hand check of the paper (shared/PAPER-NOTES.md, beside this repo): a ~ 1.395, b ~ 0.174 kg·m²
    a, b = mk.mass_matrix(mk.PAPER_ROBOT)
    assert a == pytest.approx(1.395, abs=5e-4)
    assert b == pytest.approx(0.174, abs=5e-4)


@pytest.mark.parametrize("robot", ROBOTS)
def test_mass_matrix_symmetric_positive_definite(robot: mk.Robot) -> None:
    a, b = mk.mass_matrix(robot)
    # M = [[a, b], [b, a]] is symmetric by construction; its eigenvalues are a + b and a - b.
    assert a + b > 0.0
    assert a - b > 0.0


def _kinetic_energy(robot: mk.Robot, eta1: float, eta2: float) -> float:
    """Kinetic energy [J] from the bodies one by one (rings, thin rod, body), independent of (4)."""
    p = robot
    v = eta1 + eta2  # axle-centre speed, (3)
    w = (eta2 - eta1) / p.d  # yaw rate
    v1, v2 = v - p.d * w, v + p.d * w  # wheel centres
    spin1, spin2 = 2.0 * eta1 / p.R, 2.0 * eta2 / p.R  # wheel rates, (3)
    wheels = 0.5 * p.mk * (v1**2 + v2**2) + 0.5 * p.mk * p.R**2 * (spin1**2 + spin2**2)
    wheels += 2 * 0.5 * (0.5 * p.mk * p.R**2) * w**2  # a ring's yaw inertia about a diameter
    axle = 0.5 * p.mo * v**2 + 0.5 * (p.mo * (2 * p.d) ** 2 / 12.0) * w**2
    body = 0.5 * p.mc * v**2 + 0.5 * p.mc * (p.rc**2 / 2 + p.lc**2 / 3 + p.l**2 * math.sin(p.alpha) ** 2) * w**2
    return wheels + axle + body


@pytest.mark.parametrize("robot", ROBOTS)
def test_mass_matrix_is_kinetic_energy(robot: mk.Robot) -> None:
    # M is d² times the kinetic energy's matrix in (eta1, eta2): the energy computed body by body below
    a, b = mk.mass_matrix(robot)
    rng = random.Random(1)
    for _ in range(20):
        e1, e2 = rng.uniform(-2, 2), rng.uniform(-2, 2)
        quadratic = 0.5 * (a * e1 * e1 + 2 * b * e1 * e2 + a * e2 * e2)
        # two computations of the same sum of squares: round-off only
        assert quadratic == pytest.approx(robot.d**2 * _kinetic_energy(robot, e1, e2), rel=1e-12)


@pytest.mark.parametrize("theta", [0.0, 0.7, -2.5, 4.0])
@pytest.mark.parametrize(("e", "delta"), [(0.1, 0.0), (0.3, 0.4), (-0.2, 2.0), (0.05, -1.2)])
def test_det_H(theta: float, e: float, delta: float) -> None:
    d = 0.225
    (h11, h12), (h21, h22) = mk.decoupling_matrix(theta, e, delta, d)
    assert h11 * h22 - h12 * h21 == pytest.approx(2 * e / d * math.cos(delta), abs=1e-14)


def _xi(s: tuple[float, ...], p: mk.Robot, e: float, delta: float) -> tuple[float, float]:
    """xi = d(zeta)/dt written from (3) and (5), independently of mk_model.control."""
    _x, _y, phi1, phi2, eta1, eta2 = s
    theta = p.R / (2 * p.d) * (phi2 - phi1)
    dtheta = (eta2 - eta1) / p.d
    v = eta1 + eta2
    return (
        v * math.cos(theta) - e * dtheta * math.sin(theta + delta),
        v * math.sin(theta) + e * dtheta * math.cos(theta + delta),
    )


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("state", _random_states(4, seed=7))
def test_control_linearises(robot: mk.Robot, state: tuple[float, ...]) -> None:
    """On the model, u of (8) makes d²zeta/dt² = w: checked by a central difference of xi along the flow."""
    e, delta = 0.15, 0.3
    gains = mk.PAPER_CONTROLLER._replace(e=e, delta=delta)
    coef = mk.coefficients(robot)
    law = mk.ControlLaw(coef, **gains._asdict())
    ref = ((0.3, -0.2), (0.1, 0.4), (-0.5, 0.25))
    theta = mk.theta_of(state[2], state[3], robot.R, robot.d)
    (u1, u2), zeta = mk.control(law, state[0], state[1], theta, state[4], state[5], ref)
    xi = _xi(state, robot, e, delta)
    w = [ref[2][i] - gains[4 + i] * (xi[i] - ref[1][i]) - gains[2 + i] * (zeta[i] - ref[0][i]) for i in (0, 1)]
    h = 1e-4
    ahead = mk.rk4_step(mk.derivatives, state, u1, u2, coef, h)
    back = mk.rk4_step(mk.derivatives, state, u1, u2, coef, -h)
    xi_a, xi_b = _xi(ahead, robot, e, delta), _xi(back, robot, e, delta)
    for i in (0, 1):
        # central difference: O(h²) = 1e-8 times the third derivative (order 1-100 here)
        assert (xi_a[i] - xi_b[i]) / (2 * h) == pytest.approx(w[i], abs=1e-5)


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("state", _random_states(3, seed=11))
def test_control_inverts_dynamics_exactly(robot: mk.Robot, state: tuple[float, ...]) -> None:
    """(6) with deta from (4) under u of (8) equals w, to round-off."""
    e, delta = -0.12, 0.5
    gains = mk.PAPER_CONTROLLER._replace(e=e, delta=delta, K0_2=3.0, K1_1=7.0)
    coef = mk.coefficients(robot)
    theta = mk.theta_of(state[2], state[3], robot.R, robot.d)
    ref = ((1.0, 0.5), (-0.3, 0.2), (0.1, -0.7))
    (u1, u2), zeta = mk.control(
        mk.ControlLaw(coef, **gains._asdict()), state[0], state[1], theta, state[4], state[5], ref
    )
    deta1, deta2 = mk.derivatives(state, u1, u2, coef)[4:]
    eta1, eta2 = state[4], state[5]
    dth, ddth = (eta2 - eta1) / robot.d, (deta2 - deta1) / robot.d
    v, dv = eta1 + eta2, deta1 + deta2
    c, s, cp, sp = math.cos(theta), math.sin(theta), math.cos(theta + delta), math.sin(theta + delta)
    dxi = (
        dv * c - v * dth * s - e * ddth * sp - e * dth**2 * cp,
        dv * s + v * dth * c + e * ddth * cp - e * dth**2 * sp,
    )  # (6)
    xi = _xi(state, robot, e, delta)
    for i in (0, 1):
        w = ref[2][i] - gains[4 + i] * (xi[i] - ref[1][i]) - gains[2 + i] * (zeta[i] - ref[0][i])
        assert dxi[i] == pytest.approx(w, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("name", ["circle", "lissajous"])
@pytest.mark.parametrize("t", [0.0, 1.3, 7.9, 15.0, 23.5, 100.0, 191.0])
def test_trajectory_derivatives(name: str, t: float) -> None:
    f = mk.trajectory(mk.TRAJECTORIES[name])
    if name == "circle" and t > 23.0:
        t = min(t, 23.9)
    h = 1e-5
    (_z, xi, dxi) = f(t)
    for i in (0, 1):
        # central differences, O(h²)·|f'''| with |f'''| <= (pi/4)³ ~ 0.5: 1e-10 plus round-off 1e-11/h
        assert (f(t + h)[0][i] - f(t - h)[0][i]) / (2 * h) == pytest.approx(xi[i], abs=1e-8)
        assert (f(t + h)[1][i] - f(t - h)[1][i]) / (2 * h) == pytest.approx(dxi[i], abs=1e-8)


def test_trajectories_as_printed() -> None:
    assert mk.circle(0.0)[0] == (1.0, 0.0)
    assert mk.circle(2.0)[0] == pytest.approx((0.0, 1.0), abs=1e-15)
    assert mk.circle(24.0) == ((1.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    assert mk.circle(23.999)[1][1] == pytest.approx(math.pi / 4, rel=1e-4)  # the velocity steps at 24 s
    assert mk.lissajous(0.0)[0] == pytest.approx((0.1, 0.0), abs=1e-15)
    assert mk.lissajous(192.0) == ((0.1, 0.0), (0.0, 0.0), (0.0, 0.0))
    assert mk.lissajous(16.0)[0] == pytest.approx((math.cos(math.pi / 2) - 0.9, 0.0), abs=1e-15)


@pytest.mark.parametrize("robot", ROBOTS[1:])
def test_energy_conserved_without_friction_and_torque(robot: mk.Robot) -> None:
    """With k1 = 0 and u = 0 the Coriolis terms of N do no work: ½ηᵀMη is an invariant."""
    robot = robot._replace(k1=0.0)
    coef = mk.coefficients(robot)
    s = (0.0, 0.0, 0.0, 0.0, 0.4, -0.9)

    def energy(s: tuple[float, ...]) -> float:
        return 0.5 * (coef.a * s[4] ** 2 + 2 * coef.b * s[4] * s[5] + coef.a * s[5] ** 2)

    e0 = energy(s)
    for _ in range(2000):
        s = mk.rk4_step(mk.derivatives, s, 0.0, 0.0, coef, 0.005)
    # RK4 drift over 10 s at h = 5 ms on a system with rates ~ 10 rad/s: well under 1e-8 relative
    assert energy(s) == pytest.approx(e0, rel=1e-8)
    assert abs(s[4] - 0.4) > 1e-3  # and the velocities did change (sin(alpha) != 0)


def test_rk4_is_fourth_order() -> None:
    coef = mk.coefficients(mk.PAPER_ROBOT._replace(alpha=0.4))
    s0 = (0.0, 0.0, 0.0, 0.0, 0.3, 0.6)

    def integrate(n: int) -> tuple[float, ...]:
        s = s0
        for _ in range(n):
            s = mk.rk4_step(mk.derivatives, s, 0.7, -0.4, coef, 2.0 / n)
        return s

    fine = integrate(4096)
    errors = [math.dist(integrate(n)[:2], fine[:2]) for n in (16, 32, 64)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert orders == pytest.approx([4.0, 4.0], abs=0.3)  # asymptotic order 4, pre-asymptotic slack


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"mc": 0.0}, "mc = 0.0"),
        ({"R": -1.0}, "R = -1.0"),
        ({"l": -0.01}, "l = -0.01"),  # l = 0 is allowed: the body centred on the axle
        ({"k1": -0.1}, "k1 = -0.1"),
        ({"d": math.nan}, "d = nan"),
        ({"alpha": math.inf}, "alpha = inf"),
    ],
)
def test_check_robot_names_the_value(change: dict[str, float], words: str) -> None:
    with pytest.raises(ValueError, match=words):
        mk.check_robot(mk.PAPER_ROBOT._replace(**change))


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"e": 0.0}, "singular"),
        ({"delta": math.pi / 2}, "singular"),
        ({"delta": -3 * math.pi / 2}, "singular"),
        ({"K0_1": 0.0}, "K0_1"),
        ({"K1_2": -5.0}, "K1_2"),
    ],
)
def test_check_controller_rejects_singular_and_unstable(change: dict[str, float], words: str) -> None:
    with pytest.raises(ValueError, match=words):
        mk.check_controller(mk.PAPER_CONTROLLER._replace(**change))


def test_unknown_trajectory_code() -> None:
    with pytest.raises(ValueError, match="trajectory = 3"):
        mk.trajectory(3)
