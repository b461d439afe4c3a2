"""The simplified MK robot model and its feedback-linearising controller.

Plain functions on floats, standard library only, so that an FMU needs nothing
but a Python 3 interpreter.  Equation numbers refer to Muszyński & Wronka,
"MK mobile robot with simplified controller" (IFAC 2003); the mass matrix is the
symmetric ``[[a, b], [b, a]]`` (the extracted text prints its four entries in one column).

State (2): ``(x, y, phi1, phi2, eta1, eta2)`` in m, m, rad, rad, m/s, m/s.
"""

from __future__ import annotations

import math
import struct
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

from .mk_variables import GAINS as GAINS_VARIABLES
from .mk_variables import ROBOT as ROBOT_VARIABLES
from .mk_variables import TRAJECTORIES, Rejection, limits_problem, start_values

__all__ = [
    "MAX_CONDITION",
    "PAPER_CONTROLLER",
    "PAPER_ROBOT",
    "TRAJECTORIES",
    "TRAJECTORY_STOP_TIMES",
    "Coefficients",
    "ControlLaw",
    "Controller",
    "ParameterError",
    "Robot",
    "check_controller",
    "check_model",
    "check_robot",
    "circle",
    "coefficients",
    "control",
    "control_point",
    "control_problem",
    "decoupling_matrix",
    "derivatives",
    "explain",
    "gains_problem",
    "initial_state",
    "lissajous",
    "mass_matrix",
    "model_problem",
    "rk4_step",
    "robot_problem",
    "theta_of",
    "trajectory",
]

State = tuple[float, float, float, float, float, float]
Pair = tuple[float, float]


class Robot(NamedTuple):
    """Geometric and dynamic parameters of the simplified model (4), built by name.

    Lengths in m, masses in kg, ``k1`` in kg·m²/s, ``alpha`` in rad; the paper's
    values (:data:`PAPER_ROBOT`) are the start values of ``mk_variables.ROBOT``.
    """

    R: float
    d: float
    l: float  # noqa: E741 - the paper's name
    lc: float
    rc: float
    mc: float
    mo: float
    mk: float
    k1: float
    alpha: float


class Controller(NamedTuple):
    """Control point (5) and gains (10): ``e`` in m, ``delta`` in rad, ``K0`` in 1/s², ``K1`` in 1/s."""

    e: float
    delta: float
    K0_1: float
    K0_2: float
    K1_1: float
    K1_2: float


PAPER_ROBOT = Robot(**start_values(ROBOT_VARIABLES, Robot._fields))  # type: ignore[arg-type]
PAPER_CONTROLLER = Controller(**start_values(GAINS_VARIABLES, Controller._fields))  # type: ignore[arg-type]

#: The paper's simulated duration of each trajectory [s].
TRAJECTORY_STOP_TIMES = {"circle": 32.0, "lissajous": 256.0}


class ParameterError(ValueError):
    """A parameter value the model refuses: ``str(err)`` is the one-line message, ``rejection`` the data.

    ``rejection.parameter`` names the parameter blamed (the message's first word).
    """

    def __init__(self, rejection: Rejection) -> None:
        super().__init__(rejection.message)
        self.rejection = rejection

    @property
    def parameter(self) -> str | None:
        """The parameter blamed."""
        return self.rejection.parameter


def _raise(found: Rejection | None) -> None:
    if found is not None:
        raise ParameterError(found)


def check_robot(p: Robot) -> None:
    """Raise :class:`ParameterError` naming the first parameter of ``p`` out of its declared limits."""
    _raise(limits_problem(ROBOT_VARIABLES, p._asdict()))


def gains_problem(c: Controller) -> Rejection | None:
    """The first gain of ``c`` out of its limits, or the control point that makes H singular, or ``None``."""
    found = limits_problem(GAINS_VARIABLES, c._asdict())
    if found is not None:
        return found
    if c.e == 0.0:
        return Rejection(
            "e",
            "e = 0.0 is not allowed: the decoupling matrix H is singular (det H = 2(e/d)cos(delta)); choose e != 0",
        )
    if abs(math.cos(c.delta)) < 1e-9:
        return Rejection(
            "delta",
            f"delta = {c.delta!r} is not allowed: the decoupling matrix H is singular for "
            "delta = pi/2 + k*pi (det H = 2(e/d)cos(delta)); choose |cos(delta)| >= 1e-9",
        )
    return None


def check_controller(c: Controller) -> None:
    """Raise :class:`ParameterError` if a gain is out of its limits or the control point makes H singular."""
    _raise(gains_problem(c))


def mass_matrix(p: Robot) -> Pair:
    """Entries ``(a, b)`` of the mass matrix ``M = [[a, b], [b, a]]`` of (4) [kg·m²]."""
    body = p.mc * (p.rc**2 / 2.0 + p.lc**2 / 3.0 + p.l**2 * math.sin(p.alpha) ** 2)
    a = (p.mc + 4.0 / 3.0 * p.mo + 8.0 * p.mk) * p.d**2 + p.mk * p.R**2 + body
    b = (p.mc + 2.0 / 3.0 * p.mo) * p.d**2 - p.mk * p.R**2 - body
    return a, b


class Coefficients(NamedTuple):
    """Constants of (3)-(4) computed once from :class:`Robot`."""

    a: float  # M11 = M22 [kg·m²]
    b: float  # M12 = M21 [kg·m²]
    det: float  # det M = a² - b²
    c_n: float  # 2·mc·l·sin(alpha), the Coriolis coefficient in N [kg·m]
    f_n: float  # 4·d²·k1/R², the friction term of N is f_n·eta [kg·m²/s]
    g_b: float  # 2·d²/R, the gain in B = g_b·I [m]
    R: float
    d: float


def _c_n(p: Robot) -> float:
    return 2.0 * p.mc * p.l * math.sin(p.alpha)


def _f_n(p: Robot) -> float:
    return 4.0 * p.d**2 * p.k1 / p.R**2


def _g_b(p: Robot) -> float:
    return 2.0 * p.d**2 / p.R


def coefficients(p: Robot) -> Coefficients:
    """Precompute the constants of the model (4) for parameters ``p`` (checked: :func:`robot_problem`)."""
    a, b = mass_matrix(p)
    return Coefficients(a=a, b=b, det=a * a - b * b, c_n=_c_n(p), f_n=_f_n(p), g_b=_g_b(p), R=p.R, d=p.d)


# -- constants that parameters make non-finite or singular ---------------------------------------------
#
# Every finite, positive parameter passes check_robot, but the constants computed from them
# can still overflow (R = 1e200: R**2 raises OverflowError), divide by an underflowed zero
# (R = 1e-300: R**2 == 0.0) or make a matrix singular to working precision (R = 1e8:
# det M = a*a - b*b cancels to 0).  robot_problem and control_problem find the first such
# constant; check_model names the parameter to blame and the range it must keep.

#: Largest condition number accepted for M and H.  The model computes det M = a² - b² (and the
#: control law det H = h11·h22 - h12·h21) by subtraction, with a relative rounding error of about
#: 2·eps·κ: κ <= 1/(16·eps) ≈ 2.8e14 keeps it below 1/8, so the inverse keeps its sign and first
#: digits; beyond 1/eps the matrix is singular to working precision.
MAX_CONDITION = 1.0 / (16.0 * sys.float_info.epsilon)
#: Largest finite single-precision value: the bound on the control law's constants in float32.
FLOAT32_MAX = 3.4028234663852886e38

Problem = tuple[str, tuple[str, ...]]  # (what must hold and what it is instead, the parameters it depends on)

_MASS = ("R", "d", "l", "lc", "rc", "mc", "mo", "mk", "alpha")
#: Constants of (3)-(4) besides M: what it is, its formula, the parameters it depends on, whether
#: it must be nonzero (B and the kinematic factors; N's coefficients are 0 for alpha = 0, k1 = 0).
_ROBOT_CONSTANTS: tuple[tuple[str, Callable[[Robot], float], tuple[str, ...], bool], ...] = (
    ("the Coriolis coefficient of N, 2*mc*l*sin(alpha),", _c_n, ("mc", "l", "alpha"), False),
    ("the friction coefficient of N, 4*d^2*k1/R^2,", _f_n, ("d", "k1", "R"), False),
    ("the input gain B = (2*d^2/R)*I", _g_b, ("d", "R"), True),
    ("the inverse of B, R/(2*d^2),", lambda p: 1.0 / _g_b(p), ("d", "R"), True),
    ("the wheel-rate factor 2/R", lambda p: 2.0 / p.R, ("R",), True),
    ("the heading factor R/(2*d)", lambda p: p.R / (2.0 * p.d), ("R", "d"), True),
)


def _value(f: Callable[[], float]) -> float:
    """``f()``; inf where it overflows or divides by an underflowed 0 (``**`` and ``/`` raise), nan if undefined."""
    try:
        return float(f())
    except (OverflowError, ZeroDivisionError):
        return math.inf
    except (ArithmeticError, ValueError):
        return math.nan


def _m_condition(p: Robot) -> float:
    """Condition number of M = [[a, b], [b, a]]: the ratio of its eigenvalues a + b and a - b.

    Both from sums of positive terms (a - b and a + b of :func:`mass_matrix` cancel), so the
    number is accurate and grows steadily with R (wheel inertia) and as d shrinks.
    """
    body = p.mc * (p.rc**2 / 2.0 + p.lc**2 / 3.0 + p.l**2 * math.sin(p.alpha) ** 2)
    plus = _value(lambda: (2.0 * p.mc + 2.0 * p.mo + 8.0 * p.mk) * p.d**2)
    minus = _value(lambda: (2.0 / 3.0 * p.mo + 8.0 * p.mk) * p.d**2 + 2.0 * p.mk * p.R**2 + 2.0 * body)
    return _value(lambda: max(plus, minus) / min(plus, minus))


def robot_problem(p: Robot) -> Problem | None:
    """The first constant of (3)-(4) that ``p`` (checked by :func:`check_robot`) makes non-finite or singular."""
    try:
        a, b = mass_matrix(p)
    except (ArithmeticError, ValueError):
        a = b = math.inf  # the squares overflow
    if not (math.isfinite(a) and math.isfinite(b)):
        return f"the mass matrix M = [[a, b], [b, a]] of (4) must be finite, but a = {a!r}, b = {b!r}", _MASS
    det = a * a - b * b  # as coefficients() computes it
    if not math.isfinite(det):
        return f"det M = a^2 - b^2 must be finite, but it is {det!r} (a = {a!r}, b = {b!r})", _MASS
    cond = _m_condition(p)
    if not (cond <= MAX_CONDITION and det > 0.0):
        return (
            f"the mass matrix M must be well conditioned (condition number <= 1/(16 eps) = {MAX_CONDITION:.4g}), "
            f"but it is {cond:.4g} (det M = {det!r})"
        ), _MASS
    inverse = _value(lambda: max(abs(a), abs(b)) / det)
    if not math.isfinite(inverse):
        return f"the inverse of M must be finite, but max(|a|, |b|)/det M = {inverse!r}", _MASS
    for text, formula, deps, nonzero in _ROBOT_CONSTANTS:
        value = _value(lambda formula=formula: formula(p))  # type: ignore[misc]
        if not math.isfinite(value) or (nonzero and value == 0.0):
            return f"{text} must be finite{' and nonzero' if nonzero else ''}, but it is {value!r}", deps
    return None


def _h_condition(e_over_d: float, delta: float) -> float:
    """Condition number (2-norm) of H (7); it does not depend on theta.

    H = [u v]·[[1, 1], [1, -1]] with u = (cos θ, sin θ) and v = k·(sin(θ+δ), -cos(θ+δ)), k = e/d,
    so ``||H||_F² = 2(1 + k²)`` and ``det H = 2k cos δ``.  A 2×2 matrix has condition number
    ``(F + sqrt(F² - 4 det²)) / (2|det|)`` with ``F = ||H||_F²``, and here
    ``F² - 4 det² = 4((1 - k²)² + (2k sin δ)²)``: no cancellation.
    """
    k = e_over_d
    return _value(
        lambda: (1.0 + k * k + math.hypot(1.0 - k * k, 2.0 * k * math.sin(delta))) / abs(2.0 * k * math.cos(delta))
    )


def control_problem(p: Robot, c: Controller, limit: float = math.inf) -> Problem | None:
    """The first constant of the control law (8)-(10) that ``p`` and ``c`` make non-finite or singular.

    ``limit``: the largest magnitude the number format holds (:data:`FLOAT32_MAX` in single precision).
    """
    found = robot_problem(p)
    if found is not None:
        return found
    e_over_d = _value(lambda: c.e / p.d)
    if not (math.isfinite(e_over_d) and e_over_d != 0.0):
        return f"e/d (of H, eq. 7) must be finite and nonzero, but it is {e_over_d!r}", ("e", "d")
    cos_delta = math.cos(c.delta)
    cond = _h_condition(e_over_d, c.delta)
    if not cond <= MAX_CONDITION:
        return (
            f"the decoupling matrix H (7) must be well conditioned (condition number <= 1/(16 eps) = "
            f"{MAX_CONDITION:.4g}), but e/d = {e_over_d!r} and cos(delta) = {cos_delta!r} give {cond:.4g}"
        ), ("e", "d", "delta")
    reciprocals: tuple[tuple[str, float, tuple[str, ...]], ...] = (
        ("1/d", _value(lambda: 1.0 / p.d), ("d",)),
        ("1/det H = 1/(2*(e/d)*cos(delta))", _value(lambda: 1.0 / (2.0 * e_over_d * cos_delta)), ("e", "d", "delta")),
    )
    for text, value, deps in reciprocals:
        if not math.isfinite(value):
            return f"{text} must be finite, but it is {value!r}", deps
    if limit < math.inf:  # every constant the law uses (mk_law.control_law) must fit the number format
        a, b = mass_matrix(p)
        constants = [
            ("M11 = a", a, _MASS),
            ("M12 = b", b, _MASS),
            ("c_n = 2*mc*l*sin(alpha)", _c_n(p), ("mc", "l", "alpha")),
            ("f_n = 4*d^2*k1/R^2", _f_n(p), ("d", "k1", "R")),
            ("1/g_b = R/(2*d^2)", 1.0 / _g_b(p), ("d", "R")),
            ("1/d", 1.0 / p.d, ("d",)),
            ("e/d", e_over_d, ("e", "d")),
            ("1/det H", 1.0 / (2.0 * e_over_d * cos_delta), ("e", "d", "delta")),
            *((name, float(getattr(c, name)), (name,)) for name in c._fields),
        ]
        for text, value, deps in constants:
            if not abs(value) <= limit:
                return f"the control law's constant {text} = {value!r} must not exceed {limit!r} in magnitude", deps
    return None


def _bits(x: float) -> int:
    """An integer that orders non-negative floats like their values (their IEEE 754 bit pattern)."""
    return int(struct.unpack("<q", struct.pack("<d", x))[0])


def _from_bits(n: int) -> float:
    return float(struct.unpack("<d", struct.pack("<q", n))[0])


def _last_good(good_at: Callable[[float], bool], good: float, bad: float) -> float:
    """The last float from ``good`` toward ``bad`` (same sign) where ``good_at`` still holds, by bisection."""
    sign = math.copysign(1.0, bad)
    lo, hi = _bits(abs(good)), _bits(abs(bad))
    while abs(hi - lo) > 1:
        mid = (lo + hi) // 2
        if good_at(sign * _from_bits(mid)):
            lo = mid
        else:
            hi = mid
    return sign * _from_bits(lo)


_PERIODIC = ("alpha", "delta")  # angles: their allowed values are no interval


def explain(
    problem: Problem,
    values: Mapping[str, float],
    defaults: Mapping[str, float],
    problem_at: Callable[[Mapping[str, float]], Problem | None],
) -> Rejection:
    """The parameter to blame for ``problem``, and one line naming it, its value and the range it must keep.

    The parameter blamed is, of those the constant depends on, the one farthest from its
    default in orders of magnitude.  The range is found by bisection between the default and
    the value with the other parameters as given (if the default works with them).
    """

    def distance(name: str) -> float:
        v, d = abs(values[name]), abs(defaults[name])
        if v == d:
            return -1.0
        if v == 0.0 or d == 0.0:
            return 0.0
        return abs(math.log2(v) - math.log2(d))

    what, deps = problem
    name = max(deps, key=distance)
    value = values[name]
    text = f"{name} = {value!r} is not allowed: {what}"
    default = defaults[name]
    if name in _PERIODIC or value == 0.0 or default == 0.0:
        return Rejection(name, text)
    good = math.copysign(abs(default), value)

    def good_at(v: float) -> bool:
        return problem_at({**values, name: v}) is None

    if not good_at(good):
        return Rejection(name, text + "; choose the parameters so that it holds")
    bound = _last_good(good_at, good, value)
    which = "at most" if abs(value) > abs(good) else "at least"
    subject = name if value > 0.0 else f"|{name}|"
    return Rejection(name, f"{text}; with the other parameters as given, {subject} must be {which} {abs(bound)!r}")


def model_problem(p: Robot, c: Controller | None = None, limit: float = math.inf) -> Rejection | None:
    """The parameter to blame if ``p`` (and ``c``) make a constant non-finite or singular, or ``None``.

    Call it after :func:`check_robot` (and :func:`check_controller`): every parameter finite,
    in range.  ``limit``: as for :func:`control_problem`.  The message is :func:`explain`'s.
    """
    values = {**p._asdict(), **(c._asdict() if c is not None else {})}
    defaults = {**PAPER_ROBOT._asdict(), **PAPER_CONTROLLER._asdict()}

    def problem_at(v: Mapping[str, float]) -> Problem | None:
        robot = Robot(**{n: v[n] for n in Robot._fields})
        if c is None:
            return robot_problem(robot)
        return control_problem(robot, Controller(**{n: v[n] for n in Controller._fields}), limit)

    found = problem_at(values)
    return None if found is None else explain(found, values, defaults, problem_at)


def check_model(p: Robot, c: Controller | None = None, limit: float = math.inf) -> None:
    """Raise :class:`ParameterError` (one line, the parameter blamed) for :func:`model_problem`'s rejection."""
    _raise(model_problem(p, c, limit))


def theta_of(phi1: float, phi2: float, R: float, d: float) -> float:
    """Heading ``theta = R/(2d)·(phi2 - phi1)`` of (3) [rad]."""
    return R / (2.0 * d) * (phi2 - phi1)


def initial_state(x0: float, y0: float, theta0: float, R: float, d: float) -> State:
    """State at rest with pose ``(x0, y0, theta0)``; the wheel angles split ``theta0`` evenly."""
    half = theta0 * d / R
    return (x0, y0, -half, half, 0.0, 0.0)


def derivatives(s: Sequence[float], u1: float, u2: float, c: Coefficients) -> State:
    """Right-hand side of the kinematics (3) and dynamics (4) for torques ``u1, u2`` [N·m]."""
    _x, _y, phi1, phi2, eta1, eta2 = s
    theta = c.R / (2.0 * c.d) * (phi2 - phi1)
    v = eta1 + eta2
    deta = eta2 - eta1
    r1 = c.g_b * u1 - (-c.c_n * eta2 * deta + c.f_n * eta1)
    r2 = c.g_b * u2 - (c.c_n * eta1 * deta + c.f_n * eta2)
    return (
        v * math.cos(theta),
        v * math.sin(theta),
        2.0 / c.R * eta1,
        2.0 / c.R * eta2,
        (c.a * r1 - c.b * r2) / c.det,
        (c.a * r2 - c.b * r1) / c.det,
    )


def rk4_step(
    f: Callable[[Sequence[float], float, float, Coefficients], State],
    s: Sequence[float],
    u1: float,
    u2: float,
    c: Coefficients,
    h: float,
) -> State:
    """One classical Runge-Kutta step of length ``h`` [s] with the torques held."""
    k1 = f(s, u1, u2, c)
    s2 = [si + 0.5 * h * ki for si, ki in zip(s, k1, strict=False)]
    k2 = f(s2, u1, u2, c)
    s3 = [si + 0.5 * h * ki for si, ki in zip(s, k2, strict=False)]
    k3 = f(s3, u1, u2, c)
    s4 = [si + h * ki for si, ki in zip(s, k3, strict=False)]
    k4 = f(s4, u1, u2, c)
    h6 = h / 6.0
    return tuple(  # type: ignore[return-value]
        si + h6 * (a + 2.0 * b + 2.0 * cc + dd) for si, a, b, cc, dd in zip(s, k1, k2, k3, k4, strict=False)
    )


def control_point(x: float, y: float, theta: float, e: float, delta: float) -> Pair:
    """The linearising output zeta of (5) [m]."""
    return x + e * math.cos(theta + delta), y + e * math.sin(theta + delta)


def decoupling_matrix(theta: float, e: float, delta: float, d: float) -> tuple[Pair, Pair]:
    """The matrix H of (7), rows ``((H11, H12), (H21, H22))``."""
    s = e / d * math.sin(theta + delta)
    co = e / d * math.cos(theta + delta)
    ct, st = math.cos(theta), math.sin(theta)
    return (ct + s, ct - s), (st - co, st + co)


def circle(t: float) -> tuple[Pair, Pair, Pair]:
    """Circle (12): ``(zeta_d, xi_d, dxi_d)`` at time ``t`` [s]; held at (1, 0) from 24 s."""
    if t >= 24.0:
        return (1.0, 0.0), (0.0, 0.0), (0.0, 0.0)
    w = math.pi / 4.0
    c, s = math.cos(w * t), math.sin(w * t)
    return (c, s), (-w * s, w * c), (-w * w * c, -w * w * s)


def lissajous(t: float) -> tuple[Pair, Pair, Pair]:
    """Lissajous figure (13): ``(zeta_d, xi_d, dxi_d)`` at ``t`` [s]; held at (0.1, 0) from 192 s."""
    if t >= 192.0:
        return (0.1, 0.0), (0.0, 0.0), (0.0, 0.0)
    w1, w2 = math.pi / 32.0, math.pi / 16.0
    c1, s1 = math.cos(w1 * t), math.sin(w1 * t)
    c2, s2 = math.cos(w2 * t), math.sin(w2 * t)
    return (c1 - 0.9, s2), (-w1 * s1, w2 * c2), (-w1 * w1 * c1, -w2 * w2 * s2)


_BY_CODE = {TRAJECTORIES["circle"]: circle, TRAJECTORIES["lissajous"]: lissajous}


def trajectory(code: int) -> Callable[[float], tuple[Pair, Pair, Pair]]:
    """The reference function for a code of :data:`TRAJECTORIES`."""
    try:
        return _BY_CODE[code]
    except KeyError:
        allowed = ", ".join(f"{v} ({k})" for k, v in TRAJECTORIES.items())
        raise ValueError(f"trajectory = {code!r} is not allowed: choose one of {allowed}") from None


class ControlLaw(NamedTuple):
    """Everything the linearising control (8)-(10) needs, computed once."""

    m: Coefficients  # the controller's own copy of the model
    e: float
    delta: float
    K0_1: float
    K0_2: float
    K1_1: float
    K1_2: float


#: The law of the latest call of :func:`control`, its constants and the float64 law (the law is
#: immutable: ``is`` suffices).  ``mk_law`` is imported at the first call: the plant FMU, which
#: imports this module for its model, then never compiles the control law.
_LAST_LAW: tuple[object, Any, Any] = (None, None, None)


def control(
    law: ControlLaw,
    x: float,
    y: float,
    theta: float,
    eta1: float,
    eta2: float,
    ref: tuple[Pair, Pair, Pair],
) -> tuple[Pair, Pair]:
    """The linearising torques (8) with the regulator (10), unsaturated, in float64.

    Returns ``((u1, u2), (zeta1, zeta2))``: torques in N·m and the control point
    (5) in m.  The law is written once, ``mk_law.control_law``; this is its float64
    form ``mk_law.control_float64`` with the constants of ``law``
    (``mk_law.law_constants``, kept for the next call with the same law).
    """
    global _LAST_LAW
    last, k, float64 = _LAST_LAW
    if last is not law or k is None:
        from .mk_law import control_float64, law_constants

        k, float64 = law_constants(law), control_float64
        _LAST_LAW = (law, k, float64)
    return float64(k, x, y, theta, eta1, eta2, ref)  # type: ignore[no-any-return]
