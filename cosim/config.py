"""The configuration of one run: a frozen, hashable record that rejects what it cannot run.

Every error is a :class:`ConfigError` with one line that names the bad value and
what is allowed, and the instance, parameter and value as data; the CLI prints it
and exits with code 2.  The record is generic: what it may hold (components,
parameters, step rules, the default stop time, rules across settings) comes from
its :class:`cosim.system.System`, by default the MK system (:data:`cosim.mk_system.MK`).
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
import operator
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from fmu_src.mk_variables import MAX_STEPS

from .errors import ConfigError
from .mk_system import MK
from .system import System

__all__ = [
    "EXCHANGES",
    "MAX_STEPS",
    "ConfigError",
    "Frozen",
    "RunConfig",
    "check_value",
    "parse_assignment",
    "parse_number",
    "parse_value",
    "shown",
]

#: ``gauss-seidel``: instances step in the system's order, each reading the newest outputs
#: (the MK controller's torque from samples at t_k acts on the plant over [t_k, t_k + Ts)).
#: ``jacobi``: all due instances read the outputs at t_k, then all step (one sample of delay).
EXCHANGES = ("gauss-seidel", "jacobi")

_REL_TOL = 1e-9  # how far, in units of dt, a step may be from an integer multiple of dt


class Frozen(Mapping[str, Any]):
    """A read-only mapping that can be hashed (its items in insertion order, compared as a dict)."""

    __slots__ = ("_items",)
    _items: dict[str, Any]

    def __init__(self, items: Mapping[str, Any] | None = None) -> None:
        if hasattr(self, "_items"):  # Frozen.__init__(existing, ...) would change it
            raise TypeError("a Frozen mapping cannot be changed")
        object.__setattr__(self, "_items", dict(items or {}))

    def __setattr__(self, name: str, value: object) -> None:
        raise TypeError("a Frozen mapping cannot be changed")

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return Frozen, (self._items,)

    def __getitem__(self, key: str) -> Any:
        return self._items[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __hash__(self) -> int:
        return hash(frozenset(self._items.items()))

    def __eq__(self, other: object) -> bool:
        return dict(self._items) == dict(other) if isinstance(other, Mapping) else NotImplemented

    def __repr__(self) -> str:
        return f"Frozen({self._items!r})"


_NOT_NUMBERS = (str, bytes, bytearray, memoryview, bool)  # float() would take the first four; bool is an int


def _positive_finite(name: str, value: Any, *, instance: str | None = None, parameter: str | None = None) -> float:
    fields: dict[str, Any] = {"instance": instance, "parameter": parameter or name, "value": value}
    try:
        if isinstance(value, _NOT_NUMBERS):
            raise TypeError
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        reason = "it must be a finite number > 0"
        raise ConfigError(f"{name} = {shown(value)} is not a number; {reason}", reason=reason, **fields) from None
    if not (math.isfinite(number) and number > 0.0):
        reason = "it must be a finite number > 0"
        raise ConfigError(f"{name} = {shown(value)} is not allowed: {reason}", reason=reason, **fields)
    return number


def _multiple(name: str, value: float, dt: float, *, instance: str | None = None, parameter: str | None = None) -> int:
    fields: dict[str, Any] = {"instance": instance, "parameter": parameter or name, "value": value}
    ratio = value / dt
    if not ratio <= MAX_STEPS:  # also catches an overflow to inf
        reason = f"it is more than {MAX_STEPS:,} steps of dt = {dt!r} s"
        raise ConfigError(f"{name} = {value!r} s is not allowed: {reason}", reason=reason, **fields)
    n = round(ratio)
    # n·dt and value may differ by float round-off only: a fraction of dt and a few ulp of the value
    if n < 1 or abs(n * dt - value) > _REL_TOL * dt + 4 * math.ulp(value):
        reason = f"it must be a positive integer multiple of dt = {dt!r} s"
        raise ConfigError(f"{name} = {value!r} s is not allowed: {reason}", reason=reason, **fields)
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


def parse_value(instance: str, name: str, text: str, system: System = MK) -> float | int:
    """The number in ``text`` for parameter ``instance.name``; named choices map to their codes."""
    table = system.named_choices().get((instance, name))
    if table is not None:
        key = text.strip()
        if key in table:
            return table[key]
        digits = key.lstrip("+")
        if key.isascii() and digits.isdigit() and len(digits) <= 9 and int(digits) in table.values():
            return int(key)
        number = _float(key) if len(key) <= 32 else None  # "1.0": a code, as the library takes it
        if number is not None and number.is_integer() and int(number) in table.values():
            return int(number)
        raise ConfigError(
            f"{instance}.{name} = {text!r} is not a known {name} choice; choose one of: {', '.join(table)}",
            instance=instance,
            parameter=name,
            value=text,
            reason=f"choose one of: {', '.join(table)}",
        )
    var = system.component(instance).variable(name) if instance in system.names else None
    digits = text.strip().lstrip("+-")
    if var is not None and var.type == "Integer" and digits.isascii() and digits.isdigit():
        if len(digits) > 100:  # int() refuses beyond 4300 digits; none of these fits 32 bits anyway
            reason = "it must fit a 32-bit integer"
            shown_text = f"(an integer of {len(digits)} digits)"
            raise ConfigError(
                f"{instance}.{name} = {shown_text} is not allowed: {reason}",
                instance=instance,
                parameter=name,
                value=text,
                reason=reason,
            )
        return int(text.strip())
    number = _float(text)
    if number is None:
        raise ConfigError(
            f"{instance}.{_name(name)} = {text!r} is not a number",
            instance=instance,
            parameter=_name(name),
            value=text,
            reason="not a number",
        )
    return number


def parse_assignment(text: str, system: System = MK) -> tuple[str, str, float | int]:
    """Split ``INSTANCE.PARAM=VALUE`` (the CLI's ``--set``) into its parts."""
    target, sep, value = text.partition("=")
    instance, dot, name = target.strip().partition(".")
    if not sep or not dot or not name:
        raise ConfigError(f"--set {text!r} is not of the form INSTANCE.PARAM=VALUE (e.g. plant.mc=7.5)")
    if instance not in system.names:
        raise ConfigError(
            f"--set {text!r}: unknown instance {instance!r}; choose one of: {', '.join(system.names)}",
            instance=instance,
        )
    return instance, name, parse_value(instance, name, value.strip(), system)


def shown(value: object) -> str:
    """``repr(value)``, but a huge integer by its size (``repr(10**5000)`` raises ValueError)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value).bit_length() > 128:
        digits = int(abs(value).bit_length() * math.log10(2)) + 1
        return f"{'-' if value < 0 else ''}(an integer of about {digits} digits)"
    return repr(value)


def _name(text: object) -> str:
    """A name as given, or its ``repr`` if it is not printable text (a newline would break the one line)."""
    return text if isinstance(text, str) and text.isprintable() else shown(text)


def _as_integer(value: object) -> int | None:
    """``value`` as an int if it is an integer (``8``, ``8.0``, ``Fraction(8)``), else None (``8.5``, nan, text)."""
    if isinstance(value, _NOT_NUMBERS):
        return None
    if isinstance(value, numbers.Integral):
        return operator.index(value)
    if isinstance(value, numbers.Real):
        try:
            number = float(value)
        except (OverflowError, ValueError):
            return None
        return int(number) if number.is_integer() and value == int(number) else None
    try:
        return operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        return None


def check_value(instance: str, name: str, type_: str, value: object) -> float | int:
    """``value`` as the FMI type ``type_`` carries it (``Integer``: int, else float); ConfigError if it cannot.

    What the FMU then checks (ranges, rules across parameters) is its own.
    """
    if type_ == "Integer":
        number = _as_integer(value)
        if number is None:
            reason = "it must be an integer"
        elif not -(2**31) <= number < 2**31:
            reason = "it must fit a 32-bit integer"
        else:
            return number
    else:
        try:
            if isinstance(value, _NOT_NUMBERS):
                raise TypeError
            return float(value)  # type: ignore[arg-type]
        except (OverflowError, TypeError, ValueError):  # 10**400 has no float
            reason = "it must be a number in the float range"
    raise ConfigError(
        f"{instance}.{name} = {shown(value)} is not allowed: {reason}",
        instance=instance,
        parameter=name,
        value=value,
        reason=reason,
    )


def _mapping(what: str, value: object) -> dict[Any, Any]:
    """``value`` as a dict, or a ConfigError if it is no mapping (a list of pairs, None, text)."""
    if not isinstance(value, Mapping):
        reason = "it must be a mapping"
        raise ConfigError(f"{what} = {shown(value)} is not allowed: {reason}", parameter=what, reason=reason)
    return dict(value)


@dataclass(frozen=True, eq=False)
class RunConfig:
    """One co-simulation run of a system (default: the MK robot and its controller).

    Immutable all the way down and hashable.  Two configurations are equal when they
    run alike (:meth:`digest`): ``stop_time=None`` equals the default stop time, a
    parameter given at its default equals it left out, ``-0.0`` differs from ``0.0``.

    Parameters
    ----------
    dt : float
        Base step [s]; every instance steps at an integer multiple of it.
    stop_time : float, optional
        End of the run [s]; default: the system's (the MK system: the paper's duration of the trajectory).
    steps : mapping
        Instance name to communication step [s] (default ``dt``).
    parameters : mapping
        Instance name to ``{parameter name: value}``, set before initialisation.
    exchange : str
        One of :data:`EXCHANGES`.
    system : System
        The components, connections and rules (default :data:`cosim.mk_system.MK`).
    """

    dt: float = 0.01
    stop_time: float | None = None
    steps: Mapping[str, float] = field(default_factory=Frozen)
    parameters: Mapping[str, Mapping[str, float | int]] = field(default_factory=Frozen)
    exchange: str = "gauss-seidel"
    system: System = MK

    def __post_init__(self) -> None:
        system = self.system
        if not isinstance(system, System):
            raise ConfigError(f"system = {shown(system)} is not a cosim.system.System", parameter="system")
        names = system.names
        dt = _positive_finite("dt", self.dt)
        object.__setattr__(self, "dt", dt)
        if not (isinstance(self.exchange, str) and self.exchange in EXCHANGES):
            reason = f"choose one of: {', '.join(EXCHANGES)}"
            raise ConfigError(
                f"exchange = {shown(self.exchange)} is not allowed; {reason}",
                parameter="exchange",
                value=self.exchange,
                reason=reason,
            )

        def unknown(what: str, instance: object) -> ConfigError:
            reason = f"choose one of: {', '.join(names)}"
            return ConfigError(
                f"{what} for unknown instance {shown(instance)}; {reason}", instance=_name(instance), reason=reason
            )

        steps: dict[str, float] = {}
        for instance, step in _mapping("steps", self.steps).items():
            if instance not in names:
                raise unknown("step", instance)
            where = {"instance": instance, "parameter": "step"}
            steps[instance] = _positive_finite(f"{instance} step", step, **where)
            _multiple(f"{instance} step", steps[instance], dt, **where)
        object.__setattr__(self, "steps", Frozen(steps))
        parameters: dict[str, Frozen] = {}
        for instance, values in _mapping("parameters", self.parameters).items():
            if instance not in names:
                raise unknown("parameters", instance)
            component = system.component(instance)
            step_parameter = system.step_parameter(instance)
            checked = {}
            for name, value in _mapping(f"parameters of {instance}", values).items():
                var = component.variable(name) if isinstance(name, str) else None
                if var is None or var.causality != "parameter":
                    valid = ", ".join(component.names("parameter"))
                    raise ConfigError(
                        f"{instance}.{_name(name)} is not a parameter of {component.model}; valid: {valid}",
                        instance=instance,
                        parameter=_name(name),
                        value=value,
                        reason="not a parameter",
                    )
                if name == step_parameter:
                    raise ConfigError(
                        f"{instance}.{name} is the {instance}'s communication step: set that step, not the parameter",
                        instance=instance,
                        parameter=name,
                        value=value,
                        reason="it is the communication step",
                    )
                checked[name] = check_value(instance, name, var.type, value)
            parameters[instance] = Frozen(checked)
        object.__setattr__(self, "parameters", Frozen(parameters))
        system.rules.check(self)
        if self.stop_time is not None:
            object.__setattr__(self, "stop_time", _positive_finite("stop time", self.stop_time, parameter="stop_time"))
        stop = self.resolved_stop_time
        n_stop = _multiple("stop time", stop, dt, parameter="stop_time")
        for instance, n in self.step_counts.items():
            if n_stop % n:
                reason = f"it must be an integer multiple of the {instance} step {n * dt!r} s"
                raise ConfigError(
                    f"stop time = {stop!r} s is not allowed: {reason}", parameter="stop_time", value=stop, reason=reason
                )
        object.__setattr__(self, "_digest", self._compute_digest())

    def __eq__(self, other: object) -> bool:
        """Equal: the same run (:meth:`digest`), e.g. ``stop_time=None`` and the default stop time."""
        if not isinstance(other, RunConfig):
            return NotImplemented
        return self.digest() == other.digest()

    def __hash__(self) -> int:
        return hash(self.digest())

    @property
    def resolved_stop_time(self) -> float:
        """``stop_time``, or the system's default for these parameters."""
        return self.system.rules.stop_time(self.values()) if self.stop_time is None else self.stop_time

    @property
    def n_steps(self) -> int:
        """Number of base steps from 0 to the stop time."""
        return round(self.resolved_stop_time / self.dt)

    @property
    def step_counts(self) -> dict[str, int]:
        """Instance name to its step as a number of base steps, in the system's column order."""
        return {i: round(self.steps.get(i, self.dt) / self.dt) for i in self.system.names}

    def instance_parameters(self, instance: str) -> dict[str, float | int]:
        """What the master sets on ``instance``: the parameters given, and its step parameter [s] if it has one."""
        values = dict(self.parameters.get(instance, {}))
        step_parameter = self.system.step_parameter(instance)
        if step_parameter is not None:
            values[step_parameter] = self.step_counts[instance] * self.dt
        return values

    def values(self) -> dict[str, dict[str, float | int]]:
        """Every parameter of every instance as the run uses it: declared defaults, the given values, the steps."""
        return {c.name: {**c.defaults(), **self.instance_parameters(c.name)} for c in self.system.components}

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON-ready) that :meth:`from_dict` turns back into this record (with the same system)."""
        return {
            "dt": self.dt,
            "stop_time": self.stop_time,
            "steps": dict(self.steps),
            "parameters": {i: dict(v) for i, v in self.parameters.items()},
            "exchange": self.exchange,
        }

    def resolved(self) -> dict[str, Any]:
        """What the defaults resolve to: the system's summary (MK: trajectory), stop time, every step [s]."""
        return {
            **self.system.rules.summary(self.values()),
            "stop_time": self.resolved_stop_time,
            "steps": {i: n * self.dt for i, n in self.step_counts.items()},
        }

    def digest(self) -> str:
        """A SHA-256 hex digest of the run as resolved: equal exactly for configurations that run alike.

        It covers the system's structure (:meth:`cosim.system.System.fingerprint`), ``dt``,
        the number of base steps, every instance's step count, the exchange and every
        parameter's value (defaults included), so ``stop_time=None`` and the default stop
        time, or a parameter given at its default, digest alike.  The FMUs' own sources
        are not covered (``cosim.build`` digests those).
        """
        return self._digest  # type: ignore[attr-defined,no-any-return]

    def _compute_digest(self) -> str:
        document = {
            "system": self.system.fingerprint(),
            "dt": self.dt,
            "n_steps": self.n_steps,
            "step_counts": self.step_counts,
            "exchange": self.exchange,
            "values": self.values(),
        }
        text = json.dumps(document, sort_keys=True, separators=(",", ":"), allow_nan=True)  # nan: NaN, -0.0 kept
        return hashlib.sha256(text.encode()).hexdigest()

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], system: System = MK) -> RunConfig:
        """Build from plain data, rejecting unknown keys."""
        known = [f.name for f in fields(cls) if f.name != "system"]
        for key in _mapping("configuration", data):
            if key not in known:
                reason = f"valid keys: {', '.join(known)}"
                raise ConfigError(
                    f"unknown configuration key {shown(key)}; {reason}", parameter=_name(key), reason=reason
                )
        return cls(**data, system=system)
