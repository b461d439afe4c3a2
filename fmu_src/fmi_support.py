"""What both MK FMU classes share: variable declaration with units, and a complete model description.

A default pythonfmu build writes no units, no output dependencies and no
``InitialUnknowns``; ``fmpy validate`` rejects it, and tools such as OMSimulator
then assume every output depends on every input (an algebraic loop between the
plant and the controller).  :meth:`MKSlave.to_xml` adds all three.
"""

from __future__ import annotations

from operator import attrgetter
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

__all__ = ["UNITS", "MKSlave"]

#: Every unit the FMUs use, with its SI base-unit exponents (FMI 2.0 ``BaseUnit``).
UNITS: dict[str, dict[str, int]] = {
    "m": {"m": 1},
    "rad": {"rad": 1},
    "s": {"s": 1},
    "kg": {"kg": 1},
    "m/s": {"m": 1, "s": -1},
    "rad/s": {"rad": 1, "s": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "kg.m2/s": {"kg": 1, "m": 2, "s": -1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
    "Hz": {"s": -1},
    "N2.m2.s": {"kg": 2, "m": 4, "s": -3},
}

_CAUSALITY = {
    "parameter": (Fmi2Causality.parameter, Fmi2Variability.fixed),
    "input": (Fmi2Causality.input, Fmi2Variability.continuous),
    "output": (Fmi2Causality.output, Fmi2Variability.continuous),
    "discrete_output": (Fmi2Causality.output, Fmi2Variability.discrete),
}


def _single(names: list[str]) -> Any:
    """Like ``attrgetter(*names)`` but always a tuple (``attrgetter`` of one name is not)."""
    if not names:
        return lambda obj: ()
    name = names[0]
    return lambda obj: (getattr(obj, name),)


class MKSlave(Fmi2Slave):
    """Base of the MK FMUs: declares variables with units and completes the XML."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._units: dict[str, str] = {}
        self.rejection: str | None = None  # why the parameters were refused, if they were
        self._names: dict[tuple[int, ...], list[str]] = {}
        self._getters: dict[tuple[int, ...], Any] = {}

    def declare(self, name: str, value: float, kind: str, unit: str | None, description: str) -> None:
        """Set attribute ``name`` to ``value`` and register it as a Real of ``kind`` (see ``_CAUSALITY``)."""
        causality, variability = _CAUSALITY[kind]
        setattr(self, name, float(value))
        self.register_variable(Real(name, causality=causality, variability=variability, description=description))
        if unit is not None:
            self._units[name] = unit

    def declare_integer(self, name: str, value: int, kind: str, description: str) -> None:
        """Set attribute ``name`` to ``value`` and register it as an Integer of ``kind``."""
        causality, variability = _CAUSALITY[kind]
        if variability is Fmi2Variability.continuous:
            variability = Fmi2Variability.discrete
        setattr(self, name, int(value))
        self.register_variable(Integer(name, causality=causality, variability=variability, description=description))

    def reject(self, message: str) -> None:
        """Refuse the parameters: log ``message`` with error status; every later step is refused.

        Not an exception: pythonfmu turns any Python exception into fmi2Fatal and
        then frees its objects twice (seen: a later instantiation in the same
        process crashed), so the error travels as a logged message plus a
        refused step (fmi2Discard).
        """
        self.log(message, Fmi2Status.error)
        self.rejection = message

    def refuse_step(self, current_time: float) -> bool:
        """Log why a rejected instance cannot step; returns ``False`` for ``do_step``."""
        self.log_error(f"cannot step at t = {current_time!r} s: {self.rejection}")
        return False

    # pythonfmu's get_real/set_real check every variable's type and call a lambda per value;
    # the master calls them twice per instance and step, so the names are looked up once per list.
    def get_real(self, vrs: list[int]) -> list[float]:
        """Values of the Real variables ``vrs`` (``TypeError`` for any other type)."""
        key = tuple(vrs)
        getter = self._getters.get(key)
        if getter is None:
            names = self._real_names(vrs)
            getter = self._getters[key] = attrgetter(*names) if len(names) > 1 else _single(names)
        return list(getter(self))

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        """Set the Real variables ``vrs`` (``TypeError`` for any other type)."""
        for name, value in zip(self._real_names(vrs), values, strict=False):
            setattr(self, name, value)

    def _real_names(self, vrs: list[int]) -> list[str]:
        key = tuple(vrs)
        names = self._names.get(key)
        if names is None:
            names = []
            for vr in vrs:
                var = self.vars[vr]
                if not isinstance(var, Real):
                    raise TypeError(f"Variable with valueReference={vr} is not of type Real!")
                names.append(var.local_name)
            self._names[key] = names
        return names

    def log_error(self, message: str) -> None:
        """Log ``message`` with error status (the step then returns ``False``: fmi2Discard)."""
        self.log(message, Fmi2Status.error)

    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """The pythonfmu model description plus units, output dependencies and InitialUnknowns."""
        root = super().to_xml(model_options or {})
        used = sorted(set(self._units.values()))
        unit_defs = Element("UnitDefinitions")
        for unit in used:
            SubElement(
                SubElement(unit_defs, "Unit", name=unit),
                "BaseUnit",
                {k: str(v) for k, v in UNITS[unit].items()},
            )
        position = list(root).index(root.find("CoSimulation")) + 1  # schema order
        root.insert(position, unit_defs)

        outputs: list[int] = []
        for index, node in enumerate(root.find("ModelVariables"), start=1):
            name = node.get("name")
            if name in self._units:
                node[0].set("unit", self._units[name])
            if node.get("causality") == "output":
                outputs.append(index)

        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        # Outputs change only in doStep: in co-simulation no output depends directly on an input.
        outs = SubElement(structure, "Outputs")
        for index in outputs:
            SubElement(outs, "Unknown", index=str(index), dependencies="")
        # Outputs are calculated in exitInitializationMode from the parameters (no
        # ``dependencies`` attribute: may depend on every known, the conservative statement).
        init = SubElement(structure, "InitialUnknowns")
        for index in outputs:
            SubElement(init, "Unknown", index=str(index))
        return root
