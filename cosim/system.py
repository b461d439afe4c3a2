"""A co-simulated system as data: components and their FMUs, connections, exchange order, parameter rules.

The records map one to one onto an SSP ``SystemStructure.ssd``:

========================  ==================================================
this module               SSP 1.0
========================  ==================================================
:class:`System`           ``ssd:SystemStructureDescription/ssd:System``
:class:`Component`        ``ssd:Component`` (``source`` = its FMU)
:meth:`Component.connectors`  ``ssd:Connectors/ssd:Connector`` (kind, type, unit)
:class:`Connection`       ``ssd:Connections/ssd:Connection``
``RunConfig.parameters``  ``ssd:ParameterBindings`` of each component
========================  ==================================================

plus what SSP cannot say, which an export writes as annotations: the Gauss–Seidel
order (:attr:`System.order`), the step sizes (``RunConfig.steps``) and the rule that
a parameter is its component's communication step (:class:`StepParameter`).
What is particular to one system — its default stop time, rules across settings,
its metrics — are functions it carries (:attr:`System.rules`).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from fmu_src.mk_variables import Variable

from .errors import ConfigError

if TYPE_CHECKING:
    from .config import RunConfig
    from .master import SimulationResult

__all__ = ["Component", "Connection", "Connector", "Rules", "StepParameter", "System", "Values"]

#: Component name to ``{parameter: value}``.
Values = Mapping[str, Mapping[str, float | int]]


@dataclass(frozen=True)
class Connection:
    """``source`` output feeds ``target`` input; both ``"instance.variable"``."""

    source: str
    target: str


@dataclass(frozen=True)
class Connector:
    """One variable of a component as SSP sees it: ``kind`` is input, output or parameter."""

    name: str
    kind: str
    type: str
    unit: str | None
    description: str


@dataclass(frozen=True, eq=False)
class Component:
    """One FMU instance of a system (compared by identity, like :class:`System`).

    Parameters
    ----------
    name : str
        Instance name (``"plant"``); result columns are ``name.variable``.
    model : str
        The FMU's model identifier, which is the pythonfmu class name (``"MKRobotPlant"``).
    module : str
        The ``fmu_src`` module that defines the class (``"mk_plant"``).
    variables : tuple of Variable
        The FMU's variables, declared in ``fmu_src.mk_variables``.
    """

    name: str
    model: str
    module: str
    variables: tuple[Variable, ...]

    def variable(self, name: str) -> Variable | None:
        """The variable called ``name``, or None."""
        return next((v for v in self.variables if v.name == name), None)

    def names(self, causality: str) -> tuple[str, ...]:
        """Names of the variables of ``causality`` (``"parameter"``, ``"input"``, ``"output"``), in order."""
        return tuple(v.name for v in self.variables if v.causality == causality)

    def defaults(self) -> dict[str, float | int]:
        """Every parameter's start value."""
        return {v.name: v.start for v in self.variables if v.causality == "parameter"}

    def connectors(self) -> tuple[Connector, ...]:
        """Every variable as an SSP connector."""
        return tuple(Connector(v.name, v.causality, v.type, v.unit, v.description) for v in self.variables)


@dataclass(frozen=True)
class StepParameter:
    """Parameter ``parameter`` of ``component`` is that component's communication step [s].

    The master sets it from the configuration's step; giving it as a parameter is an error.
    """

    component: str
    parameter: str


@dataclass(frozen=True)
class Rules:
    """What is particular to one system, as functions of its configuration.

    Parameters
    ----------
    stop_time : callable
        ``stop_time(values)``: the default stop time [s] for the resolved parameter values.
    check : callable
        ``check(config)``: raises :class:`cosim.errors.ConfigError` for settings the system
        cannot run together (each FMU checks its own parameters; this checks across them).
    metrics : callable
        ``metrics(simulation, values)``: the ``metrics.json`` of a run.
    summary : callable
        ``summary(values)``: what a reader needs to know of a run besides its steps
        (the MK system: the trajectory's name), for messages and ``metrics.json``.
    """

    stop_time: Callable[[Values], float]
    check: Callable[[RunConfig], None]
    metrics: Callable[[SimulationResult, Values], dict[str, Any]]
    summary: Callable[[Values], dict[str, Any]]


@dataclass(frozen=True, eq=False)
class System:
    """Components, connections, the Gauss–Seidel order and the rules of a co-simulated system.

    Compared and hashed by identity (a configuration holds its system; two systems are
    the same only if they are one object), and named by :attr:`name` in digests.

    The connections are checked when the record is made: every source is an output,
    every target an input, of the same type and unit, and no input is fed twice.
    """

    name: str
    description: str
    components: tuple[Component, ...]  # also the column order of the results
    connections: tuple[Connection, ...]
    order: tuple[str, ...]  # Gauss–Seidel: due components step in this order, each reading the newest outputs
    step_parameters: tuple[StepParameter, ...]
    rules: Rules

    def __post_init__(self) -> None:
        def refuse(what: str) -> ConfigError:
            return ConfigError(f"system {self.name!r}: {what}", reason=what)

        for field_name, kind in (
            ("components", Component),
            ("connections", Connection),
            ("step_parameters", StepParameter),
            ("order", str),
        ):
            items = getattr(self, field_name)
            if not isinstance(items, tuple) or not all(isinstance(i, kind) for i in items):
                raise refuse(f"{field_name} must be a tuple of {kind.__name__}, not {items!r}")
        if not isinstance(self.rules, Rules):
            raise refuse(f"rules must be a Rules record, not {self.rules!r}")
        names = [c.name for c in self.components]
        if len(set(names)) != len(names):
            raise refuse(f"component names repeat: {names}")
        if sorted(self.order) != sorted(names):
            raise refuse(f"order {self.order} is not a permutation of {names}")
        fed: set[str] = set()
        for c in self.connections:
            try:
                source, target = self.endpoint(c.source), self.endpoint(c.target)
            except ConfigError as err:
                raise refuse(f"connection {c.source} -> {c.target}: {err.reason}") from None
            if source.causality != "output" or target.causality != "input":
                raise refuse(f"{c.source} -> {c.target} is not output -> input")
            if (source.type, source.unit) != (target.type, target.unit):
                raise refuse(
                    f"{c.source} ({source.type}, {source.unit}) -> "
                    f"{c.target} ({target.type}, {target.unit}) differ in type or unit"
                )
            if c.target in fed:
                raise refuse(f"{c.target} is fed twice")
            fed.add(c.target)
        seen: set[str] = set()
        for rule in self.step_parameters:
            if rule.component in seen:
                raise refuse(f"{rule.component} has two step parameters")
            seen.add(rule.component)
            found = self.component(rule.component).variable(rule.parameter) if rule.component in names else None
            if found is None or found.causality != "parameter" or found.unit != "s":
                raise refuse(f"{rule.component}.{rule.parameter} is no parameter in s")

    def fingerprint(self) -> str:
        """A SHA-256 hex digest of the structure: components, their variables, connections, order, rules.

        Two systems of one name that are wired or ordered differently run differently:
        :meth:`cosim.config.RunConfig.digest` covers this, not only the name.  The rules
        are functions: they count by their qualified names.
        """
        rules = {k: f"{f.__module__}.{f.__qualname__}" for k, f in vars(self.rules).items()}
        document = {
            "name": self.name,
            "components": [
                [c.name, c.model, c.module, [[*v[:5], dict(v.choices or {})] for v in c.variables]]
                for c in self.components
            ],
            "connections": [[c.source, c.target] for c in self.connections],
            "order": list(self.order),
            "step_parameters": [[r.component, r.parameter] for r in self.step_parameters],
            "rules": rules,
        }
        text = json.dumps(document, sort_keys=True, separators=(",", ":"), allow_nan=True)
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def names(self) -> tuple[str, ...]:
        """The component names, in column order."""
        return tuple(c.name for c in self.components)

    def component(self, name: str) -> Component:
        """The component called ``name`` (:class:`ConfigError` naming the valid ones)."""
        for c in self.components:
            if c.name == name:
                return c
        reason = f"{name!r} is no component of {self.name}; choose one of: {', '.join(self.names)}"
        raise ConfigError(reason, instance=str(name), reason=reason)

    def endpoint(self, qualified: str) -> Variable:
        """The variable of ``"component.variable"`` (:class:`ConfigError` if there is none)."""
        instance, _, name = str(qualified).partition(".")
        found = self.component(instance).variable(name)
        if found is None:
            reason = f"{qualified} is no variable of {self.name}"
            raise ConfigError(reason, instance=instance, parameter=name, reason=reason)
        return found

    def step_parameter(self, component: str) -> str | None:
        """The parameter of ``component`` that is its step, if it has one."""
        return next((r.parameter for r in self.step_parameters if r.component == component), None)

    def named_choices(self) -> dict[tuple[str, str], Mapping[str, int]]:
        """``(component, parameter)`` to the names of its codes, for every Integer parameter with choices."""
        return {(c.name, v.name): v.choices for c in self.components for v in c.variables if v.choices is not None}
