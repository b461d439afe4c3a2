"""What both MK FMU classes share: variable declaration with units, a complete model description,
and callbacks that never raise.

A default pythonfmu build writes no units, no output dependencies and no
``InitialUnknowns``; ``fmpy validate`` rejects it, and tools such as OMSimulator
then assume every output depends on every input (an algebraic loop between the
plant and the controller).  :meth:`MKSlave.to_xml` adds all three.

**No exception ever reaches pythonfmu.**  PythonFMU 0.7.0's C++
(``PySlaveInstance.cpp``) turns a Python exception escaping any method it calls
into ``fmi2Fatal`` and then frees the instance's Python objects twice: the
process crashes then or at a later garbage collection (measured: ``plant.R =
1e200`` segfaulted at exit).  So :class:`MKSlave` defines every method that C++
calls (:data:`CALLBACKS`) as a guard around a hook of the subclass: an
unexpected exception becomes an error-level log message, and the instance then
refuses every step (``fmi2Discard``) with that reason.  Expected failures have
their own paths: a rejected parameter (:meth:`MKSlave.reject`, at
initialisation) and a failed step (``do_step`` returns ``False``).
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable, Iterable
from operator import attrgetter
from typing import Any, TypeVar
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from .mk_variables import Rejection, Variable

__all__ = ["CALLBACKS", "PARAMETER_CATEGORY", "UNITS", "MKSlave", "attribute_copier", "one_line"]

#: The log category of a rejection that blames one parameter: ``"parameter:<name>"``, ``<name>`` the FMU variable.
PARAMETER_CATEGORY = "parameter:"

#: The methods of the slave object that PythonFMU 0.7.0's C++ calls (``PySlaveInstance.cpp``):
#: the constructor (at fmi2Instantiate and fmi2Reset), the FMI functions, the log queue and the
#: FMU-state functions (``_fmu_state_to_bytes``/``_from_bytes`` on the class).  Each is guarded here.
CALLBACKS = (
    "__init__",
    "_get_log_queue",
    "setup_experiment",
    "enter_initialization_mode",
    "exit_initialization_mode",
    "do_step",
    "terminate",
    "get_real",
    "get_integer",
    "get_boolean",
    "get_string",
    "set_real",
    "set_integer",
    "set_boolean",
    "set_string",
    "_get_fmu_state",
    "_set_fmu_state",
    "_fmu_state_to_bytes",
    "_fmu_state_from_bytes",
)

_INT32 = (-(2**31), 2**31 - 1)
F = TypeVar("F", bound=Callable[..., Any])


def one_line(text: str) -> str:
    """``text`` on one line (newlines and runs of spaces become one space), encodable as UTF-8.

    PythonFMU's C++ encodes each message strictly: a lone surrogate would fail there.
    """
    return " ".join(text.split()).encode("utf-8", "replace").decode("utf-8")


def attribute_copier(names: Iterable[str]) -> Callable[[Any, Any], None]:
    """A function ``copy(dst, src)`` that sets ``dst.<name> = src.<name>`` for each of ``names``.

    Compiled to one assignment per name, since the controller copies its outputs at every
    step: about 35 ns a name, where ``setattr``/``getattr`` in a loop take 90.
    """
    names = list(names)
    bad = [name for name in names if not name.isidentifier()]
    if bad:
        raise ValueError(f"{bad[0]!r} is not an attribute name")
    lines = [f"    dst.{name} = src.{name}" for name in names] or ["    pass"]
    namespace: dict[str, Any] = {}
    exec("def copy(dst, src):\n" + "\n".join(lines) + "\n", namespace)
    copy: Callable[[Any, Any], None] = namespace["copy"]
    return copy


def _guard(fallback: Callable[..., Any]) -> Callable[[F], F]:
    """Run the callback; on any exception log it, refuse later steps and return ``fallback(self, *args)``."""

    def wrap(method: F) -> F:
        @functools.wraps(method)
        def guarded(self: MKSlave, *args: Any, **kwargs: Any) -> Any:
            try:
                return method(self, *args, **kwargs)
            except BaseException as err:  # nothing may reach pythonfmu (module docstring); Ctrl-C too
                # (cosim's CLI turns signals into a flag checked between steps, see cosim/cli.py)
                self.internal_error(method.__name__, err)
                try:
                    return fallback(self, *args)
                except BaseException:  # e.g. vrs that has no len()
                    return None

        return guarded  # type: ignore[return-value]

    return wrap


def _nans(self: MKSlave, vrs: Any, *rest: Any) -> list[float]:
    return [math.nan] * len(vrs)


def _zeros(self: MKSlave, vrs: Any, *rest: Any) -> list[int]:
    return [0] * len(vrs)


def _falses(self: MKSlave, vrs: Any, *rest: Any) -> list[bool]:
    return [False] * len(vrs)


def _empties(self: MKSlave, vrs: Any, *rest: Any) -> list[str]:
    return [""] * len(vrs)


def _none(self: MKSlave, *args: Any) -> None:
    return None


def _false(self: MKSlave, *args: Any) -> bool:
    return False


def _empty_dict(self: MKSlave, *args: Any) -> dict[str, Any]:
    return {}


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
    "m/s2": {"m": 1, "s": -2},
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
    """Base of the MK FMUs: declares variables with units, completes the XML, guards every callback.

    A subclass implements hooks, never the callbacks themselves (checked when it is defined):
    ``_declare`` (register the variables, from ``__init__``), ``_initialize`` (check the
    parameters and start, from ``exit_initialization_mode``; :meth:`reject` bad ones) and
    ``_step`` (``do_step`` of an instance whose parameters were accepted).
    """

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        # __init__ is allowed: the build's entry module wraps the class (cosim/build.py) and calls ours.
        own = [name for name in CALLBACKS if name != "__init__" and name in vars(cls)]
        if own:
            raise TypeError(f"{cls.__name__} overrides {own}: implement the hooks, MKSlave guards these")

    def __init__(self, **kwargs: Any) -> None:
        # First, so that they exist whatever fails below: pythonfmu reads the log queue next.
        self.log_queue: list[Any] = []
        self.rejection: str | None = None  # why the instance refuses to step, if it does
        self._init_error: str | None = None
        self._units: dict[str, str] = {}
        self._names: dict[tuple[int, ...], list[str]] = {}
        self._getters: dict[tuple[int, ...], Any] = {}
        self._start_time = 0.0
        self._stop_time: float | None = None  # from setup_experiment, if the host gives one
        try:
            super().__init__(**kwargs)
            self._declare()
        except BaseException as err:  # see the module docstring
            self.internal_error("__init__", err)
            self._init_error = self.rejection

    # -- hooks of the subclasses ---------------------------------------------------------------------

    def _declare(self) -> None:
        """Register the variables with their start values."""
        raise NotImplementedError

    def _initialize(self) -> None:
        """Check the parameters (:meth:`reject` bad ones) and set the initial state."""
        raise NotImplementedError

    def _step(self, current_time: float, step_size: float) -> bool:
        """Advance from ``current_time`` by ``step_size`` [s]; ``False`` (logged) if the step fails."""
        raise NotImplementedError

    # -- declaring --------------------------------------------------------------------------------------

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

    def declare_all(self, table: Iterable[Variable]) -> None:
        """Declare every variable of ``table`` (``mk_variables``), with its start value, unit and description."""
        for v in table:
            kind = v.causality
            if kind == "output" and v.discrete:
                kind = "discrete_output"
            if v.type == "Integer":
                self.declare_integer(v.name, int(v.start), kind, v.description)
            else:
                self.declare(v.name, float(v.start), kind, v.unit, v.description)

    def parameter_values(self, table: Iterable[Variable]) -> dict[str, float | int]:
        """``{name: value}`` of every parameter of ``table``: what the plain checks and records are built from."""
        return {v.name: getattr(self, v.name) for v in table if v.causality == "parameter"}

    # -- errors -----------------------------------------------------------------------------------------

    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None, debug: Any = None) -> None:
        """pythonfmu's ``log``, the message on one line (pythonfmu hands it to the host's C logger)."""
        super().log(one_line(str(msg)), status, category)

    def reject(self, message: str, parameter: str | None = None) -> None:
        """Refuse the parameters: log ``message`` with error status; every later step is refused.

        ``parameter``: the FMU variable the message blames.  The message is then logged with
        the category ``"parameter:<parameter>"`` (the ``category`` argument of FMI 2.0's
        ``fmi2CallbackLogger``), so that a host learns which parameter was refused without
        parsing the text; a rejection tied to no single parameter has pythonfmu's default
        category for its status (``logStatusError``).

        Not an exception: pythonfmu turns any Python exception into fmi2Fatal and
        then frees its objects twice (seen: a later instantiation in the same
        process crashed), so the error travels as a logged message plus a
        refused step (fmi2Discard).
        """
        message = one_line(message)
        category = None if parameter is None else PARAMETER_CATEGORY + parameter
        self.log(message, Fmi2Status.error, category)
        self.rejection = message

    def refuse(self, rejection: Rejection | None) -> bool:
        """:meth:`reject` ``rejection`` (a ``Rejection`` of ``mk_variables``) if there is one; ``True`` if refused."""
        if rejection is None:
            return False
        self.reject(rejection.message, parameter=rejection.parameter)
        return True

    def internal_error(self, where: str, err: BaseException) -> None:
        """Log an unexpected exception of callback ``where``; the instance then refuses every step."""
        try:
            message = one_line(f"internal error in {where}: {type(err).__name__}: {err}")
        except BaseException:  # an exception whose str() fails
            message = f"internal error in {where}: {type(err).__name__}"
        if getattr(self, "rejection", None) is None:
            self.rejection = message
        try:
            self.log(message, Fmi2Status.error)
        except BaseException:  # nothing left to report it with (a log queue that is no list)
            pass

    def refuse_step(self, current_time: float) -> bool:
        """Log why a rejected instance cannot step; returns ``False`` for ``do_step``."""
        self.log_error(f"cannot step at t = {current_time!r} s: {self.rejection}")
        return False

    def log_error(self, message: str) -> None:
        """Log ``message`` with error status (the step then returns ``False``: fmi2Discard)."""
        self.log(message, Fmi2Status.error)

    # -- the callbacks pythonfmu's C++ calls (CALLBACKS), each guarded -----------------------------------

    @_guard(lambda self: self.log_queue)
    def _get_log_queue(self) -> list[Any]:
        return self.log_queue

    @_guard(_none)
    def setup_experiment(self, start_time: float, stop_time: float | None, tolerance: float | None) -> None:
        """Keep the start and stop time [s] (the plant bounds its internal steps with them)."""
        self._start_time = float(start_time)
        self._stop_time = None if stop_time is None else float(stop_time)

    @_guard(_none)
    def enter_initialization_mode(self) -> None:
        """Nothing to do: parameters are checked when initialisation ends."""

    @_guard(_none)
    def exit_initialization_mode(self) -> None:
        """Check the parameters and start; an instance already refused keeps its first reason."""
        if self.rejection is None:
            self._initialize()

    # do_step, get_real and set_real run at every step: guarded inline (a decorator's frame costs 0.1 us).
    def do_step(self, current_time: float, step_size: float) -> bool:
        """Advance by ``step_size`` [s]; ``False`` (fmi2Discard, reason logged) if refused or failed."""
        try:
            if self.rejection is not None:
                return self.refuse_step(current_time)
            return bool(self._step(current_time, step_size))
        except BaseException as err:  # see _guard
            self.internal_error("do_step", err)
            return False

    @_guard(_none)
    def terminate(self) -> None:
        """Nothing to free."""

    # pythonfmu's get_real/set_real check every variable's type and call a lambda per value;
    # the master calls them twice per instance and step, so the names are looked up once per list.
    def get_real(self, vrs: list[int]) -> list[float]:
        """Values of the Real variables ``vrs`` (nan for each, and an error logged, if one is not a Real)."""
        try:
            key = tuple(vrs)
            getter = self._getters.get(key)
            if getter is None:
                names = self._real_names(vrs)
                getter = self._getters[key] = attrgetter(*names) if len(names) > 1 else _single(names)
            return list(getter(self))
        except BaseException as err:  # see _guard
            self.internal_error("get_real", err)
            try:
                return _nans(self, vrs)
            except BaseException:  # vrs has no len(): pythonfmu always passes a list
                return []

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        """Set the Real variables ``vrs`` (an error logged, and every later step refused, if one is not)."""
        try:
            for name, value in zip(self._real_names(vrs), values, strict=True):
                setattr(self, name, value)
        except BaseException as err:  # see _guard
            self.internal_error("set_real", err)

    @_guard(_zeros)
    def get_integer(self, vrs: list[int]) -> list[int]:
        """Values of the Integer variables ``vrs``, kept in the int32 range pythonfmu casts them to."""
        lo, hi = _INT32
        return [min(max(int(v), lo), hi) for v in super().get_integer(vrs)]

    @_guard(_none)
    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        """Set the Integer variables ``vrs``."""
        self._check_type(vrs, Integer)
        super().set_integer(vrs, values)

    @_guard(_falses)
    def get_boolean(self, vrs: list[int]) -> list[bool]:
        """The MK FMUs have no Boolean variable: an error for any ``vrs``."""
        return super().get_boolean(vrs)

    @_guard(_none)
    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        """The MK FMUs have no Boolean variable: an error for any ``vrs``."""
        self._check_type(vrs, Boolean)
        super().set_boolean(vrs, values)

    @_guard(_empties)
    def get_string(self, vrs: list[int]) -> list[str]:
        """The MK FMUs have no String variable: an error for any ``vrs``."""
        return super().get_string(vrs)

    @_guard(_none)
    def set_string(self, vrs: list[int], values: list[str]) -> None:
        """The MK FMUs have no String variable: an error for any ``vrs``."""
        self._check_type(vrs, String)
        super().set_string(vrs, values)

    @_guard(_empty_dict)
    def _get_fmu_state(self) -> dict[str, Any]:
        """Not supported (``canGetAndSetFMUstate = false``): logged as an error, an empty state returned."""
        self.log_error("fmi2GetFMUstate is not supported by this FMU (canGetAndSetFMUstate = false)")
        return {}

    @_guard(_none)
    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        """Not supported: the instance cannot return to a saved state, so it refuses every later step."""
        self.reject("fmi2SetFMUstate is not supported by this FMU (canGetAndSetFMUstate = false)")

    @staticmethod
    def _fmu_state_to_bytes(state: Any) -> bytes:
        """pythonfmu's serialisation (called on the class), never raising."""
        try:
            return json.dumps(state).encode("utf-8")
        except BaseException:  # see the module docstring
            return b"{}"

    @staticmethod
    def _fmu_state_from_bytes(state: Any) -> dict[str, Any]:
        """pythonfmu's deserialisation (called on the class), never raising."""
        try:
            value = json.loads(bytes(state).decode("utf-8"))
        except BaseException:  # see the module docstring
            return {}
        return value if isinstance(value, dict) else {}

    def _check_type(self, vrs: list[int], kind: type) -> None:
        """``TypeError`` unless every one of ``vrs`` is a variable of ``kind`` (before setting any)."""
        for vr in vrs:
            if not isinstance(self.vars[vr], kind):
                raise TypeError(f"variable with valueReference={vr} is not of type {kind.__name__}")

    def _real_names(self, vrs: list[int]) -> list[str]:
        key = tuple(vrs)
        names = self._names.get(key)
        if names is None:
            names = []
            for vr in vrs:
                var = self.vars[vr]
                if not isinstance(var, Real):
                    raise TypeError(f"variable with valueReference={vr} is not of type Real")
                names.append(var.local_name)
            self._names[key] = names
        return names

    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """The pythonfmu model description plus units, output dependencies and InitialUnknowns.

        Called by the builder only (never by pythonfmu's C++), so it raises: a class whose
        ``__init__`` failed must not become an FMU.
        """
        if self._init_error is not None:
            raise RuntimeError(self._init_error)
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
