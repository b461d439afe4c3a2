"""The configuration of one run: a frozen record that rejects what it cannot run.

Every error is a :class:`ConfigError` with one line that names the bad value and
what is allowed; the CLI prints it and exits with code 2.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from fmu_src.mk_arith import ARITHMETIC
from fmu_src.mk_model import TRAJECTORIES, TRAJECTORY_STOP_TIMES
from fmu_src.mk_sensors import FEEDBACK, JITTER_DISTRIBUTIONS, VELOCITY_ESTIMATORS

__all__ = [
    "EXCHANGES",
    "INSTANCES",
    "MAX_STEPS",
    "NAMED_CHOICES",
    "ConfigError",
    "RunConfig",
    "parse_assignment",
    "parse_number",
    "parse_value",
]

#: Instances of the system and the order in which Gauss-Seidel steps them.
INSTANCES = ("controller", "plant")
#: ``gauss-seidel``: instances step in ``INSTANCES`` order, each reading the newest outputs
#: (the controller's torque from samples at t_k acts on the plant over [t_k, t_k + Ts)).
#: ``jacobi``: all due instances read the outputs at t_k, then all step (one sample of delay).
EXCHANGES = ("gauss-seidel", "jacobi")

#: Integer FMU parameters whose values have names (``--set controller.feedback=odometry``).
NAMED_CHOICES: dict[tuple[str, str], dict[str, int]] = {
    ("controller", "trajectory"): TRAJECTORIES,
    ("controller", "feedback"): FEEDBACK,
    ("controller", "velocity_estimator"): VELOCITY_ESTIMATORS,
    ("controller", "jitter_distribution"): JITTER_DISTRIBUTIONS,
    ("controller", "arithmetic"): ARITHMETIC,
}

_REL_TOL = 1e-9  # how far, in units of dt, a step may be from an integer multiple of dt
#: Most base steps in one run (a guard against dt = 1e-300, which would never finish).
MAX_STEPS = 10_000_000


class ConfigError(ValueError):
    """Bad input: the message is one line naming the value and what is allowed."""


def _positive_finite(name: str, value: Any) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} = {value!r} is not a number; it must be a finite number > 0") from None
    if not (math.isfinite(number) and number > 0.0):
        raise ConfigError(f"{name} = {value!r} is not allowed: it must be a finite number > 0")
    return number


def _multiple(name: str, value: float, dt: float) -> int:
    ratio = value / dt
    if not ratio <= MAX_STEPS:  # also catches an overflow to inf
        raise ConfigError(f"{name} = {value!r} s is not allowed: it is more than {MAX_STEPS:,} steps of dt = {dt!r} s")
    n = round(ratio)
    # n·dt and value may differ by float round-off only: a fraction of dt and a few ulp of the value
    if n < 1 or abs(n * dt - value) > _REL_TOL * dt + 4 * math.ulp(value):
        raise ConfigError(
            f"{name} = {value!r} s is not allowed: it must be a positive integer multiple of dt = {dt!r} s"
        )
    return n


def _float(text: str) -> float | None:
    """``text`` as a float, or None: ASCII, no ``_`` (``float`` would take ``'١'``, ``'１'`` and ``'7_5'``)."""
    text = text.strip()
    if not text.isascii() or "_" in text:
        return None
    try:
        return float(text)
    except ValueError:
        return None


def parse_number(name: str, text: str) -> float:
    """The number in ``text`` (a CLI option called ``name``); its range is :class:`RunConfig`'s business."""
    number = _float(text)
    if number is None:
        raise ConfigError(f"{name} = {text!r} is not a number; it must be a finite number > 0")
    return number


def parse_value(instance: str, name: str, text: str) -> float | int:
    """The number in ``text`` for parameter ``instance.name``; named choices map to their codes."""
    table = NAMED_CHOICES.get((instance, name))
    if table is not None:
        key = text.strip()
        if key in table:
            return table[key]
        digits = key.lstrip("+")
        if key.isascii() and digits.isdigit() and len(digits) <= 9 and int(digits) in table.values():
            return int(key)
        allowed = ", ".join(table)
        what = "trajectory" if name == "trajectory" else f"{name} choice"
        raise ConfigError(f"{instance}.{name} = {text!r} is not a known {what}; choose one of: {allowed}")
    number = _float(text)
    if number is None:
        raise ConfigError(f"{instance}.{name} = {text!r} is not a number")
    return number


def parse_assignment(text: str) -> tuple[str, str, float | int]:
    """Split ``INSTANCE.PARAM=VALUE`` (the CLI's ``--set``) into its parts."""
    target, sep, value = text.partition("=")
    instance, dot, name = target.strip().partition(".")
    if not sep or not dot or not name:
        raise ConfigError(f"--set {text!r} is not of the form INSTANCE.PARAM=VALUE (e.g. plant.mc=7.5)")
    if instance not in INSTANCES:
        raise ConfigError(f"--set {text!r}: unknown instance {instance!r}; choose one of: {', '.join(INSTANCES)}")
    return instance, name, parse_value(instance, name, value.strip())


@dataclass(frozen=True)
class RunConfig:
    """One co-simulation run of the MK system.

    Parameters
    ----------
    dt : float
        Base step [s]; every instance steps at an integer multiple of it.
    stop_time : float, optional
        End of the run [s]; default: the paper's duration of the chosen trajectory.
    steps : dict
        Instance name to communication step [s] (default ``dt``).
    parameters : dict
        Instance name to ``{parameter name: value}``, set before initialisation.
    exchange : str
        One of :data:`EXCHANGES`.
    """

    dt: float = 0.01
    stop_time: float | None = None
    steps: Mapping[str, float] = field(default_factory=dict)
    parameters: Mapping[str, Mapping[str, float | int]] = field(default_factory=dict)
    exchange: str = "gauss-seidel"

    def __post_init__(self) -> None:
        dt = _positive_finite("dt", self.dt)
        object.__setattr__(self, "dt", dt)
        if self.exchange not in EXCHANGES:
            raise ConfigError(f"exchange = {self.exchange!r} is not allowed; choose one of: {', '.join(EXCHANGES)}")
        steps: dict[str, float] = {}
        for instance, step in dict(self.steps).items():
            if instance not in INSTANCES:
                raise ConfigError(f"step for unknown instance {instance!r}; choose one of: {', '.join(INSTANCES)}")
            steps[instance] = _positive_finite(f"{instance} step", step)
            _multiple(f"{instance} step", steps[instance], dt)
        object.__setattr__(self, "steps", steps)
        parameters: dict[str, dict[str, float | int]] = {}
        for instance, values in dict(self.parameters).items():
            if instance not in INSTANCES:
                raise ConfigError(
                    f"parameters for unknown instance {instance!r}; choose one of: {', '.join(INSTANCES)}"
                )
            parameters[instance] = dict(values)
        object.__setattr__(self, "parameters", parameters)
        code = parameters.get("controller", {}).get("trajectory", TRAJECTORIES["circle"])
        if code not in TRAJECTORIES.values():
            raise ConfigError(
                f"controller.trajectory = {code!r} is not a known trajectory code; choose one of: "
                + ", ".join(f"{v} ({k})" for k, v in TRAJECTORIES.items())
            )
        delay = parameters.get("controller", {}).get("delay", 0.0)
        if self.exchange == "jacobi" and delay != 0.0:
            raise ConfigError(
                f"controller.delay = {delay!r} is not allowed with exchange = 'jacobi': a Jacobi exchange already "
                "delays the torque by a whole controller step; model a delay with gauss-seidel"
            )
        if self.stop_time is not None:
            object.__setattr__(self, "stop_time", _positive_finite("stop time", self.stop_time))
        stop = self.resolved_stop_time
        n_stop = _multiple("stop time", stop, dt)
        for instance, n in self.step_counts.items():
            if n_stop % n:
                raise ConfigError(
                    f"stop time = {stop!r} s is not allowed: it must be an integer multiple of "
                    f"the {instance} step {n * dt!r} s"
                )

    @property
    def trajectory(self) -> str:
        """Name of the controller's reference trajectory."""
        code = self.parameters.get("controller", {}).get("trajectory", TRAJECTORIES["circle"])
        return next(name for name, c in TRAJECTORIES.items() if c == code)

    @property
    def resolved_stop_time(self) -> float:
        """``stop_time``, or the paper's duration of the trajectory."""
        return TRAJECTORY_STOP_TIMES[self.trajectory] if self.stop_time is None else self.stop_time

    @property
    def n_steps(self) -> int:
        """Number of base steps from 0 to the stop time."""
        return round(self.resolved_stop_time / self.dt)

    @property
    def step_counts(self) -> dict[str, int]:
        """Instance name to its step as a number of base steps."""
        return {i: round(self.steps.get(i, self.dt) / self.dt) for i in INSTANCES}

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON-ready) that :meth:`from_dict` turns back into this record."""
        return asdict(self)

    def resolved(self) -> dict[str, Any]:
        """What the defaults resolve to: trajectory, stop time, every instance's step [s]."""
        return {
            "trajectory": self.trajectory,
            "stop_time": self.resolved_stop_time,
            "steps": {i: n * self.dt for i, n in self.step_counts.items()},
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunConfig:
        """Build from plain data, rejecting unknown keys."""
        known = [f.name for f in fields(cls)]
        for key in data:
            if key not in known:
                raise ConfigError(f"unknown configuration key {key!r}; valid keys: {', '.join(known)}")
        return cls(**data)
