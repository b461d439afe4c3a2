"""What each MK FMU accepts: one plain function per FMU, ``None`` or a :class:`Rejection`.

:func:`plant_settings_problem` and :func:`controller_settings_problem` take the FMU's
parameter values by name (``MKSlave.parameter_values``) and return ``None`` or the
first :class:`~mk_variables.Rejection` — the parameter blamed and a one-line message
naming the value and what is allowed.  Both FMU classes call theirs when
initialisation ends and refuse alike (``MKSlave.refuse``: the message logged with the
category ``"parameter:<name>"``).  Each checks, in this order:

1. every parameter within its declared limits (``mk_variables.limits_problem``);
2. the limits across parameters that the tables cannot state (``delay <= Ts``, ...);
3. the constants of the model, and of the control law, finite and nonsingular
   (``mk_model.model_problem``, which names the parameter to blame and its range);
4. what the FMU computes from them at initialisation: the plant's initial wheel
   angles and its number of internal steps, the controller's execution-time estimate.

Plain Python, standard library only.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping

from . import mk_full_model, mk_model
from .mk_variables import (
    ARITHMETIC,
    BODY_RATE,
    CONTROLLER,
    MAX_STEPS,
    MODELS,
    PLANT,
    Rejection,
    by_name,
    limits_problem,
    parameter_defaults,
)

__all__ = [
    "ALPHA_LIMIT",
    "MAX_INTERNAL_STEPS",
    "Rejection",
    "controller_settings_problem",
    "full_robot",
    "plant_settings_problem",
]

Values = Mapping[str, float | int]

#: Most internal RK4 steps for the time a plant integrates: the master's cap on base steps
#: (``mk_variables.MAX_STEPS``, which ``cosim.config`` uses too).
MAX_INTERNAL_STEPS = MAX_STEPS

#: The full model's state limit [rad]: a body at |alpha| >= pi/2 has swung up to the horizontal and no
#: longer hangs below the axle (``mk_plant``: the run fails there, "the body fell over").
ALPHA_LIMIT = math.pi / 2


def _robot(values: Values) -> mk_model.Robot:
    return mk_model.Robot(**{name: float(values[name]) for name in mk_model.Robot._fields})


def _gains(values: Values) -> mk_model.Controller:
    return mk_model.Controller(**{name: float(values[name]) for name in mk_model.Controller._fields})


# -- the plant -----------------------------------------------------------------------------------------


def plant_settings_problem(values: Values, start_time: float = 0.0, stop_time: float | None = None) -> Rejection | None:
    """Why ``MKRobotPlant`` refuses the parameter ``values`` (by name), or ``None``.

    Parameters
    ----------
    values : Mapping
        Every parameter of ``mk_variables.PLANT``, by name.
    start_time, stop_time : float
        The run's span [s] as the host gave it (``fmi2SetupExperiment``); without a stop
        time the bound on ``h_max`` is left to the per-step guard.
    """
    robot = _robot(values)
    found = limits_problem(PLANT, values) or mk_model.model_problem(robot) or _model_choice_problem(values)
    if found is not None:
        return found
    theta0 = values["theta0"]
    half = theta0 * robot.d / robot.R  # as mk_model.initial_state computes it
    if not math.isfinite(half):
        return Rejection(
            "theta0",
            f"theta0 = {theta0!r} is not allowed: the initial wheel angles -+theta0*d/R = -+{half!r} must be "
            f"finite; with d = {robot.d!r} and R = {robot.R!r}, |theta0| must be at most "
            f"{_largest_theta0(robot.d, robot.R)!r}",
        )
    return _h_max_problem(values["h_max"], start_time, stop_time)


def full_robot(values: Values) -> mk_full_model.FullRobot:
    """The full model's parameters from the plant's parameter ``values`` (by name)."""
    return mk_full_model.FullRobot(**{name: float(values[name]) for name in mk_full_model.FullRobot._fields})


def _model_choice_problem(values: Values) -> Rejection | None:
    """The parameters of the model not chosen must keep their defaults; the full model's body must hang."""
    full = values["model"] == MODELS["full"]
    if full and values["alpha"] != 0.0:
        return Rejection(
            "alpha",
            f"alpha = {values['alpha']!r} is not allowed with model = full: the full model's body angle is a "
            "state; give its initial value as alpha0",
        )
    if not full:
        for name in ("alpha0", "alpha_dot0"):
            if values[name] != 0.0:
                return Rejection(
                    name,
                    f"{name} = {values[name]!r} is not allowed with model = simplified: its body angle is frozen "
                    "(the parameter alpha); choose model = full for a swinging body",
                )
        return None
    alpha0 = values["alpha0"]
    if not abs(alpha0) < ALPHA_LIMIT:
        return Rejection(
            "alpha0",
            f"alpha0 = {alpha0!r} is not allowed: the body must start hanging below the axle, |alpha0| < pi/2",
        )
    return _full_mass_problem(values)


def _full_mass_problem(values: Values) -> Rejection | None:
    """The full model's mass matrix must be positive definite where the body can be: a body that can hang.

    With every mass and size > 0 it is, physically (it is the kinetic energy's matrix), but its leading
    minors, computed as ``mk_full_model.derivatives`` computes them, cancel to <= 0 or overflow for
    extreme values that the simplified model still accepts (mo = 1e56: det M = 0).  Checked at alpha0
    and on a grid over (-pi/2, pi/2); ``mk_model.explain`` names the parameter and its range.
    """
    found = _full_mass_text(values)
    if found is None:
        return None
    defaults = {name: float(value) for name, value in parameter_defaults(PLANT).items()}
    return mk_model.explain(found, {k: float(v) for k, v in values.items()}, defaults, _full_mass_text)


_FULL_MASS = ("R", "d", "l", "lc", "rc", "mc", "mo", "mk")


def _full_mass_text(values: Values) -> tuple[str, tuple[str, ...]] | None:
    p = full_robot(values)
    for alpha in (values["alpha0"], *(ALPHA_LIMIT * k / 8.0 for k in range(-7, 8))):
        try:
            (m11, m12, m13), (_, m22, m23), (_, _, m33) = mk_full_model.mass_matrix(
                (0.0,) * 4 + (alpha,) + (0.0,) * 3, p
            )
            minor2 = m11 * m22 - m12 * m12
            det = m11 * (m22 * m33 - m23 * m23) + m12 * (m13 * m23 - m12 * m33) + m13 * (m12 * m23 - m13 * m22)
        except (ArithmeticError, ValueError):
            m11 = minor2 = det = math.nan
        if not (m11 > 0.0 and minor2 > 0.0 and det > 0.0 and math.isfinite(det) and math.isfinite(minor2)):
            return (
                "with model = full, the full model's mass matrix must be positive definite (a body that can hang), "
                f"but at alpha = {alpha!r} its leading minors are {m11!r}, {minor2!r}, {det!r}"
            ), _FULL_MASS
    return None


def _largest_theta0(d: float, R: float) -> float:
    """The largest theta0 with theta0*d/R finite: max/(d/R), moved to the last float that works."""
    theta0 = sys.float_info.max / (d / R)
    while theta0 > 0.0 and not math.isfinite(theta0 * d / R):
        theta0 = math.nextafter(theta0, 0.0)
    while math.isfinite(math.nextafter(theta0, math.inf) * d / R):
        theta0 = math.nextafter(theta0, math.inf)
    return theta0


def _h_max_problem(h_max: float, start: float, stop: float | None) -> Rejection | None:
    """The bound on h_max (``mk_plant``'s docstring), if the host gave a stop time."""
    if stop is None or not (math.isfinite(start) and math.isfinite(stop) and stop > start):
        return None
    span = stop - start
    if span / h_max <= MAX_INTERNAL_STEPS:
        return None
    least = span / MAX_INTERNAL_STEPS
    if span / least > MAX_INTERNAL_STEPS:  # round-off: the bound printed must itself be allowed
        least = math.nextafter(least, math.inf)
    return Rejection(
        "h_max",
        f"h_max = {h_max!r} is not allowed: the run from {start!r} to {stop!r} s would take "
        f"{span / h_max:.4g} internal RK4 steps, more than the cap of {MAX_INTERNAL_STEPS:,}; "
        f"h_max must be at least (stop - start)/{MAX_INTERNAL_STEPS:,} = {least!r} s",
    )


# -- the controller ----------------------------------------------------------------------------------------


def controller_settings_problem(values: Values) -> Rejection | None:
    """Why ``MKRobotController`` refuses the parameter ``values`` (by name), or ``None``.

    ``values``: every parameter of ``mk_variables.CONTROLLER``, by name.  Values it
    accepts are what ``mk_onboard.Onboard`` is built from.
    """
    robot, gains = _robot(values), _gains(values)
    found = limits_problem(CONTROLLER, values) or mk_model.gains_problem(gains) or _onboard_problem(values)
    if found is not None:
        return found
    single = values["arithmetic"] == ARITHMETIC["float32"]
    found = mk_model.model_problem(robot, gains, mk_model.FLOAT32_MAX if single else math.inf)
    return found or _execution_time_problem(values)


def _onboard_problem(values: Values) -> Rejection | None:
    """The limits across the onboard parameters: delay and jitter against Ts, the DAC, the fixed-point format."""
    Ts, delay, jitter, u_max = values["Ts"], values["delay"], values["jitter"], values["u_max"]
    bits, word, fraction = values["dac_bits"], values["word_length"], values["fraction_length"]
    if not 0.0 <= delay <= Ts:
        return Rejection("delay", f"delay = {delay!r} is not allowed: it must lie in [0, Ts] = [0, {Ts!r}] s")
    if not 0.0 <= jitter < Ts:
        return Rejection("jitter", f"jitter = {jitter!r} is not allowed: it must lie in [0, Ts) = [0, {Ts!r}) s")
    if not (bits == 0 or 2 <= bits <= 32):
        return Rejection("dac_bits", f"dac_bits = {bits!r} is not allowed: it must be 0 (ideal) or lie in 2..32")
    if bits and not u_max / (2 ** (bits - 1) - 1) > 0.0:
        # u/LSB is computed at every sample: the LSB must not underflow to 0.  The smallest u_max
        # with u_max/(2^(bits-1) - 1) > 0 is 2^(bits-2) subnormal units (the quotient then exceeds half of one).
        least = math.ldexp(1.0, int(bits) - 2 - 1074)
        return Rejection(
            "u_max",
            f"u_max = {u_max!r} is not allowed with dac_bits = {bits}: the DAC step "
            f"LSB = u_max/(2^{bits - 1} - 1) underflows to 0; u_max must be at least {least!r}",
        )
    if values["body_rate"] != BODY_RATE["gyro"]:
        for name in ("gyro_bias", "gyro_noise", "gyro_lsb"):
            if values[name] != 0.0:
                chosen = next(k for k, v in BODY_RATE.items() if v == values["body_rate"])
                return Rejection(
                    name,
                    f"{name} = {values[name]!r} is not allowed with body_rate = {chosen}: the gyro's parameters "
                    "apply with body_rate = gyro",
                )
    default_fraction = by_name(CONTROLLER)["fraction_length"].start
    if fraction == default_fraction and fraction > word - 3:
        return Rejection(  # the word set too short for the default fraction: name the word
            "word_length",
            f"word_length = {word!r} is not allowed with fraction_length = {fraction!r}: "
            f"it must be at least fraction_length + 3 = {fraction + 3} (a sign bit and two integer "
            "bits, so that pi fits)",
        )
    if not 0 <= fraction <= word - 3:
        return Rejection(
            "fraction_length",
            f"fraction_length = {fraction!r} is not allowed: it must lie in 0..word_length-3 "
            f"(= {word - 3}: a sign bit and two integer bits, so that pi fits)",
        )
    return None


def _execution_time_problem(values: Values) -> Rejection | None:
    """The execution-time estimate must be finite: ``clock_hz`` must not make it overflow."""
    from . import mk_arith  # the controller's only: the plant FMU never compiles the law

    clock_hz = values["clock_hz"]
    costs = int(values["cycles_add"]), int(values["cycles_mul"]), int(values["cycles_trig"])
    counts = mk_arith.operation_counts()
    estimate = mk_arith.execution_time(counts, clock_hz, *costs)
    if math.isfinite(estimate):
        return None
    cycles = mk_arith.cycles(counts, *costs)
    least = cycles / sys.float_info.max
    if not math.isfinite(cycles / least):
        least = math.nextafter(least, math.inf)
    return Rejection(
        "clock_hz",
        f"clock_hz = {clock_hz!r} is not allowed: the execution-time estimate {cycles} cycles / clock_hz "
        f"= {estimate!r} s must be finite; clock_hz must be at least {least!r}",
    )
