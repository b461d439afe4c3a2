"""Every variable of the two MK FMUs, declared once: name, causality, type, unit, start, description, choices, limits.

Everything else is derived from these tables: the FMUs' declarations (and so
their model descriptions), the check of a parameter against its limits
(:func:`limit_problem`, the same wording in both FMUs, a :class:`Rejection` that
names the parameter), the records of the model
built by name (:func:`start_values`, ``mk_model.PAPER_ROBOT``), the CLI's named
choices and connection list (``cosim.system``) and the README's tables.

Plain data, standard library only, importing nothing else of ``fmu_src``: the
modules that implement a choice (``mk_model``, ``mk_sensors``, ``mk_arith``)
import its codes from here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import NamedTuple

__all__ = [
    "ARITHMETIC",
    "CONTROLLER",
    "FEEDBACK",
    "GAINS",
    "JITTER_DISTRIBUTIONS",
    "MAX_STEPS",
    "PLANT",
    "ROBOT",
    "TRAJECTORIES",
    "VELOCITY_ESTIMATORS",
    "Rejection",
    "Variable",
    "by_name",
    "codes_text",
    "limit_problem",
    "limits_problem",
    "limits_text",
    "parameter_defaults",
    "start_values",
]

#: Most base steps of one run, and most internal steps a plant takes for one run: a guard
#: against dt = 1e-300, which would never finish (``cosim.config`` and ``mk_plant`` share it).
MAX_STEPS = 10_000_000

# -- named choices of integer parameters -------------------------------------------------------------

#: Reference trajectories (12) and (13): the controller's ``trajectory``.
TRAJECTORIES = {"circle": 1, "lissajous": 2}
#: What the control law is fed: the plant's true state, or odometry (11) from the encoders.
FEEDBACK = {"ideal": 0, "odometry": 1}
#: The sampling jitter j_k: uniform on [0, J), or half-normal with sigma = J/3 cut just below J.
JITTER_DISTRIBUTIONS = {"uniform": 0, "normal": 1}
#: The wheel-rate estimate from the encoders (``mk_sensors.wheel_rate``).
VELOCITY_ESTIMATORS = {"backward": 0, "least_squares": 1}
#: The number format of the control law (``mk_arith``).
ARITHMETIC = {"float64": 0, "float32": 1, "fixed": 2}


def codes_text(choices: Mapping[str, int]) -> str:
    """``"0 = ideal, 1 = odometry"``: the codes of a choice, as the FMUs describe them."""
    return ", ".join(f"{v} = {k}" for k, v in choices.items())


class Rejection(NamedTuple):
    """Why an FMU refuses its settings, as data: the parameter blamed and the one-line message.

    ``parameter`` is the FMU variable name the message blames (its first word), or
    ``None`` for a rejection tied to no single parameter.  The FMUs log ``message``
    with the category ``"parameter:<parameter>"`` (``MKSlave.reject``), so that a host
    knows which parameter was refused without reading the text.
    """

    parameter: str | None
    message: str


class Variable(NamedTuple):
    """One scalar variable of an FMU.

    ``causality`` is ``parameter``, ``input`` or ``output``; ``type`` is ``Real`` or
    ``Integer``.  A Real parameter must be finite; ``minimum``/``maximum`` bound it
    (``exclusive_minimum``: the minimum itself is not allowed).  ``rule`` says in
    words what a value out of the limits breaks (default: the limits themselves).
    ``discrete``: an output that changes only at communication points.  Limits that
    depend on other parameters (``delay <= Ts``) are checked by the FMU's own code.
    """

    name: str
    causality: str
    type: str
    unit: str | None
    start: float | int
    description: str
    choices: Mapping[str, int] | None = None
    minimum: float | None = None
    exclusive_minimum: bool = False
    maximum: float | None = None
    rule: str | None = None
    discrete: bool = False
    bounds: str | None = None  # in words, limits that the FMU's own code checks (``"[0, Ts]"``), for the docs


def _p(name: str, start: float, unit: str, text: str, **limits: object) -> Variable:
    return Variable(name, "parameter", "Real", unit, float(start), text, **limits)  # type: ignore[arg-type]


def _i(name: str, start: int, text: str, **limits: object) -> Variable:
    return Variable(name, "parameter", "Integer", None, int(start), text, **limits)  # type: ignore[arg-type]


def _choice(name: str, start: int, choices: Mapping[str, int], text: str) -> Variable:
    return Variable(name, "parameter", "Integer", None, start, f"{text}: {codes_text(choices)}", choices=choices)


_SIZE = {"minimum": 0.0, "exclusive_minimum": True, "rule": "masses, lengths and radii must be > 0"}
_POSITIVE = {"minimum": 0.0, "exclusive_minimum": True, "rule": "it must be a finite number > 0"}
_GAIN = {"minimum": 0.0, "exclusive_minimum": True, "rule": "the gains must be > 0"}

#: The robot's geometry and masses (the model (4)): the plant's, and the controller's own copy.
ROBOT = (
    _p("R", 0.254, "m", "wheel radius", **_SIZE),
    _p("d", 0.225, "m", "half the distance between the wheels", **_SIZE),
    _p("l", 0.12, "m", "distance of the body's centre of mass from the axle", **_SIZE),
    _p("lc", 0.165, "m", "half the length of the body cylinder", **_SIZE),
    _p("rc", 0.035, "m", "radius of the body cylinder", **_SIZE),
    _p("mc", 7.0, "kg", "mass of the body", **_SIZE),
    _p("mo", 0.5, "kg", "mass of the axle", **_SIZE),
    _p("mk", 2.0, "kg", "mass of one wheel", **_SIZE),
    _p(
        "k1",
        0.05,
        "kg.m2/s",
        "friction coefficient at the wheel hubs, eq. (4)",
        minimum=0.0,
        rule="the friction coefficient must be >= 0",
    ),
    _p("alpha", 0.0, "rad", "body deviation from the vertical, frozen in the simplified model"),
)

#: The control point (5) and the regulator's gains (10).
GAINS = (
    _p("e", 0.1, "m", "distance of the control point from the axle centre, eq. (5)", bounds="!= 0"),
    _p("delta", 0.0, "rad", "angle of the control point, eq. (5)", bounds="cos(delta) != 0"),
    _p("K0_1", 10.0, "1/s2", "position gain K0 of axis 1, eq. (10)", **_GAIN),
    _p("K0_2", 10.0, "1/s2", "position gain K0 of axis 2, eq. (10)", **_GAIN),
    _p("K1_1", 5.0, "1/s", "velocity gain K1 of axis 1, eq. (10)", **_GAIN),
    _p("K1_2", 5.0, "1/s", "velocity gain K1 of axis 2, eq. (10)", **_GAIN),
)


def _out(name: str, unit: str, text: str, *, discrete: bool = False) -> Variable:
    return Variable(name, "output", "Real", unit, 0.0, text, discrete=discrete)


def _in(name: str, unit: str, text: str) -> Variable:
    return Variable(name, "input", "Real", unit, 0.0, text)


_FINITE = {"rule": "it must be finite"}

#: ``MKRobotPlant``: the robot (3)-(4), in this order (the order of the model description).
PLANT = (
    *ROBOT,
    _p("u_max", 1.5, "N.m", "actuator torque limit: torques are clipped to [-u_max, u_max]", **_POSITIVE),
    _p("x0", 0.0, "m", "initial x", **_FINITE),
    _p("y0", 0.0, "m", "initial y", **_FINITE),
    _p("theta0", 0.0, "rad", "initial heading (wheels start at -+theta0 d/R)", **_FINITE),
    _p(
        "h_max",
        0.01,
        "s",
        "longest internal RK4 step; a communication step is split into ceil(h/h_max) equal steps",
        **_POSITIVE,
    ),
    _in("u1", "N.m", "torque on wheel 1, relative to the body"),
    _in("u2", "N.m", "torque on wheel 2, relative to the body"),
    _out("x", "m", "x of the axle centre, eq. (3)"),
    _out("y", "m", "y of the axle centre, eq. (3)"),
    _out("theta", "rad", "heading R/(2d)(phi2 - phi1)"),
    _out("phi1", "rad", "angle of wheel 1 relative to the body"),
    _out("phi2", "rad", "angle of wheel 2 relative to the body"),
    _out("eta1", "m/s", "auxiliary velocity of wheel 1, eq. (2)"),
    _out("eta2", "m/s", "auxiliary velocity of wheel 2, eq. (2)"),
    _out("dphi1", "rad/s", "wheel rate (2/R) eta1"),
    _out("dphi2", "rad/s", "wheel rate (2/R) eta2"),
    _out("effort", "N2.m2.s", "integral of u1^2 + u2^2 over time, of the torques applied (after the actuator limit)"),
)


def _d(name: str, unit: str, text: str) -> Variable:
    return _out(name, unit, text, discrete=True)


def _count(name: str, text: str) -> Variable:
    return Variable(name, "output", "Integer", None, 0, text, discrete=True)


_AT_LEAST_0 = {"minimum": 0}

#: ``MKRobotController``: the sampled controller (8)-(10) with its onboard effects, in this order.
CONTROLLER = (
    *(v._replace(description=f"controller's model: {v.description}") for v in ROBOT),
    *GAINS,
    _p("u_max", 1.5, "N.m", "torque limit of the commands", **_POSITIVE),
    _choice("trajectory", TRAJECTORIES["circle"], TRAJECTORIES, "reference"),
    _p(
        "Ts",
        0.01,
        "s",
        "sampling period; sampling instants t_k = k*Ts + j_k",
        minimum=0.0,
        exclusive_minimum=True,
        rule="the sampling period must be > 0",
    ),
    _p(
        "delay",
        0.0,
        "s",
        "computation delay tau: the torque from the samples at t_k acts from t_k + tau, 0 <= tau <= Ts",
        bounds="[0, Ts]",
    ),
    _p("jitter", 0.0, "s", "bound J of the sampling jitter j_k in [0, J), J < Ts (0: periodic)", bounds="[0, Ts)"),
    _p("x0", 0.0, "m", "initial x known to the odometry", **_FINITE),
    _p("y0", 0.0, "m", "initial y known to the odometry", **_FINITE),
    _p("theta0", 0.0, "rad", "initial heading known to the odometry", **_FINITE),
    _p(
        "clock_hz",
        16.78e6,
        "Hz",
        "CPU clock for the execution-time estimate (MC68332: 16.78 MHz)",
        minimum=0.0,
        exclusive_minimum=True,
        rule="it must be > 0",
    ),
    _choice("feedback", FEEDBACK["ideal"], FEEDBACK, "feedback"),
    _i(
        "encoder_counts",
        0,
        "encoder counts per wheel revolution (0: ideal encoder)",
        minimum=0,
        rule="it must be >= 0 (0: ideal)",
    ),
    _choice(
        "velocity_estimator",
        VELOCITY_ESTIMATORS["backward"],
        VELOCITY_ESTIMATORS,
        "wheel-rate estimate from the encoders",
    ),
    _i("velocity_window", 4, "samples in the least-squares wheel-rate estimate (>= 2)", minimum=2),
    _i("dac_bits", 0, "DAC resolution in bits over +-u_max, symmetric levels (0: ideal DAC)", bounds="0 or 2..32"),
    _choice("jitter_distribution", JITTER_DISTRIBUTIONS["uniform"], JITTER_DISTRIBUTIONS, "distribution of j_k"),
    _i("seed", 1, "seed of the jitter's random sequence"),
    _choice(
        "arithmetic",
        ARITHMETIC["float64"],
        ARITHMETIC,
        "number format of the control law (8)-(10); odometry stays float64",
    ),
    _i("word_length", 32, "fixed point: bits per word, sign included (3..64)", minimum=3, maximum=64),
    _i("fraction_length", 16, "fixed point: fraction bits (<= word_length - 3)", bounds="0..word_length-3"),
    _i("cycles_add", 2, "clock cycles per addition, for the execution-time estimate", **_AT_LEAST_0),
    _i("cycles_mul", 50, "clock cycles per multiplication (with the rescaling shift)", **_AT_LEAST_0),
    _i("cycles_trig", 300, "clock cycles per sine/cosine pair", **_AT_LEAST_0),
    _in("x", "m", "measured x of the axle centre (true state; odometry: only for diagnostics)"),
    _in("y", "m", "measured y of the axle centre (true state; odometry: only for diagnostics)"),
    _in("theta", "rad", "measured heading (true state; odometry: only for diagnostics)"),
    _in("eta1", "m/s", "measured auxiliary velocity of wheel 1 (odometry: only for diagnostics)"),
    _in("eta2", "m/s", "measured auxiliary velocity of wheel 2 (odometry: only for diagnostics)"),
    _in("phi1", "rad", "wheel 1 angle at the encoder (feedback = odometry)"),
    _in("phi2", "rad", "wheel 2 angle at the encoder (feedback = odometry)"),
    _d("u1", "N.m", "torque command to wheel 1 in effect: clipped to +-u_max, through the DAC"),
    _d("u2", "N.m", "torque command to wheel 2 in effect: clipped to +-u_max, through the DAC"),
    _d("u1_cmd", "N.m", "torque of the control law (8) for wheel 1 at the latest sample, before clipping"),
    _d("u2_cmd", "N.m", "torque of the control law (8) for wheel 2 at the latest sample, before clipping"),
    _d("zeta1", "m", "control point (5) from the feedback, axis 1"),
    _d("zeta2", "m", "control point (5) from the feedback, axis 2"),
    _d("zeta1_d", "m", "reference zeta_d at the sampling instant, axis 1"),
    _d("zeta2_d", "m", "reference zeta_d at the sampling instant, axis 2"),
    _d("x_hat", "m", "x the control law used (odometry estimate, or the input)"),
    _d("y_hat", "m", "y the control law used"),
    _d("theta_hat", "rad", "heading the control law used"),
    _d("eta1_hat", "m/s", "eta1 the control law used"),
    _d("eta2_hat", "m/s", "eta2 the control law used"),
    _d("pose_error", "m", "|(x_hat, y_hat) - (x, y)| at the latest sample"),
    _d("pose_error_max", "m", "largest pose_error so far"),
    _d("heading_error", "rad", "|theta_hat - theta| at the latest sample"),
    _d("heading_error_max", "rad", "largest heading_error so far"),
    _d("velocity_error", "m/s", "max_i |eta_i_hat - eta_i| at the latest sample"),
    _d("velocity_error_max", "m/s", "largest velocity_error so far"),
    _d("t_next", "s", "end of the step the controller needs next: its next sampling or release instant"),
    _d("exec_time", "s", "estimated execution time of one control step: operations x cycles / clock_hz"),
    _count("n_saturated", "number of samples with a command clipped"),
    _count("n_samples", "number of samples taken"),
    _count(
        "n_missed",
        "number of sampling instants the host stepped past without a sample at them (0 when stepped to t_next)",
    ),
    _count("n_overflow", "number of samples with a fixed-point overflow (saturated)"),
    *(_count(f"ops_{op}", f"{op} operations in one control step") for op in ("add", "mul", "trig")),
)


def by_name(table: Iterable[Variable]) -> dict[str, Variable]:
    """The variables of ``table`` by name."""
    return {v.name: v for v in table}


def start_values(table: Iterable[Variable], names: Iterable[str] | None = None) -> dict[str, float | int]:
    """``{name: start}`` of the variables of ``table`` (only ``names``, in their order, if given)."""
    found = by_name(table)
    return {n: found[n].start for n in (names if names is not None else found)}


def limits_text(v: Variable) -> str:
    """The limits of ``v`` in words (``"> 0"``, ``"3..64"``, ``"0 = ideal, 1 = odometry"``), or ``""``."""
    if v.choices is not None:
        return codes_text(v.choices)
    if v.bounds is not None:
        return v.bounds
    low, high = v.minimum, v.maximum
    if low is not None and high is not None:
        return f"{low:g}..{high:g}"
    if low is not None:
        return f"{'>' if v.exclusive_minimum else '>='} {low:g}"
    if high is not None:
        return f"<= {high:g}"
    return "finite" if v.type == "Real" and v.causality == "parameter" else ""


def limit_problem(v: Variable, value: float | int) -> Rejection | None:
    """Why ``value`` breaks the limits of parameter ``v`` (a :class:`Rejection` blaming ``v``), or ``None``.

    The FMUs call it for every parameter before their own checks across parameters, so
    both word a value out of its declared limits alike.
    """
    text = _limit_text(v, value)
    return None if text is None else Rejection(v.name, text)


def limits_problem(table: Iterable[Variable], values: Mapping[str, float | int]) -> Rejection | None:
    """The first parameter of ``table`` whose value in ``values`` breaks its declared limits, or ``None``."""
    for v in table:
        if v.causality == "parameter":
            found = limit_problem(v, values[v.name])
            if found is not None:
                return found
    return None


def parameter_defaults(table: Iterable[Variable], **changes: float | int) -> dict[str, float | int]:
    """``{name: value}`` of every parameter of ``table``: its start value, or the one in ``changes``.

    ``KeyError`` naming the valid parameters for a name in ``changes`` that is not one of them.
    """
    values = {v.name: v.start for v in table if v.causality == "parameter"}
    unknown = [name for name in changes if name not in values]
    if unknown:
        raise KeyError(f"{unknown[0]!r} is not a parameter; valid: {', '.join(values)}")
    values.update(changes)
    return values


def _limit_text(v: Variable, value: float | int) -> str | None:
    shown = f"{v.name} = {value!r} is not allowed"
    if v.choices is not None:
        if value not in v.choices.values():
            return f"{shown}: choose {codes_text(v.choices)}"
        return None
    if v.type == "Real" and not math.isfinite(value):
        finite = v.rule if v.rule is not None and "finite" in v.rule else "it must be a finite number"
        return f"{shown}: {finite}"
    low, high = v.minimum, v.maximum
    below = low is not None and (value <= low if v.exclusive_minimum else value < low)
    above = high is not None and value > high
    if not (below or above):
        return None
    if v.rule is not None:
        return f"{shown}: {v.rule}"
    if low is not None and high is not None:
        return f"{shown}: it must lie in {low!r}..{high!r}"
    return f"{shown}: it must be {limits_text(v)}"
