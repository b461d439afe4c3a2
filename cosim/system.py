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

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from fmu_src.mk_variables import Variable

from .master import Connection

if TYPE_CHECKING:
    from .config import RunConfig
    from .master import SimulationResult

__all__ = ["Component", "Connection", "Connector", "Rules", "StepParameter", "System", "Values"]

#: Component name to ``{parameter: value}``.
Values = Mapping[str, Mapping[str, float | int]]


@dataclass(frozen=True)
class Connector:
    """One variable of a component as SSP sees it: ``kind`` is input, output or parameter."""

    name: str
    kind: str
    type: str
    unit: str | None
    description: str


@dataclass(frozen=True)
class Component:
    """One FMU instance of a system.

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
        names = [c.name for c in self.components]
        if len(set(names)) != len(names):
            raise ValueError(f"system {self.name}: component names repeat: {names}")
        if sorted(self.order) != sorted(names):
            raise ValueError(f"system {self.name}: order {self.order} is not a permutation of {names}")
        fed: set[str] = set()
        for c in self.connections:
            source, target = self.endpoint(c.source), self.endpoint(c.target)
            if source.causality != "output" or target.causality != "input":
                raise ValueError(f"system {self.name}: {c.source} -> {c.target} is not output -> input")
            if (source.type, source.unit) != (target.type, target.unit):
                raise ValueError(
                    f"system {self.name}: {c.source} ({source.type}, {source.unit}) -> "
                    f"{c.target} ({target.type}, {target.unit}) differ in type or unit"
                )
            if c.target in fed:
                raise ValueError(f"system {self.name}: {c.target} is fed twice")
            fed.add(c.target)
        for rule in self.step_parameters:
            found = self.component(rule.component).variable(rule.parameter)
            if found is None or found.causality != "parameter" or found.unit != "s":
                raise ValueError(f"system {self.name}: {rule.component}.{rule.parameter} is no parameter in s")

    @property
    def names(self) -> tuple[str, ...]:
        """The component names, in column order."""
        return tuple(c.name for c in self.components)

    def component(self, name: str) -> Component:
        """The component called ``name`` (``KeyError`` naming the valid ones)."""
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(f"{name!r} is no component of {self.name}; choose one of: {', '.join(self.names)}")

    def endpoint(self, qualified: str) -> Variable:
        """The variable of ``"component.variable"``."""
        instance, _, name = qualified.partition(".")
        found = self.component(instance).variable(name)
        if found is None:
            raise KeyError(f"{qualified} is no variable of {self.name}")
        return found

    def step_parameter(self, component: str) -> str | None:
        """The parameter of ``component`` that is its step, if it has one."""
        return next((r.parameter for r in self.step_parameters if r.component == component), None)

    def named_choices(self) -> dict[tuple[str, str], Mapping[str, int]]:
        """``(component, parameter)`` to the names of its codes, for every Integer parameter with choices."""
        return {(c.name, v.name): v.choices for c in self.components for v in c.variables if v.choices is not None}
