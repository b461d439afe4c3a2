"""One FMI 2.0 co-simulation instance: the only module that touches fmpy's ``FMU2Slave``.

Value references are looked up by name once.  The per-step calls
(``fmi2SetReal``, ``fmi2DoStep``, ``fmi2GetReal``) go straight to the ctypes
functions fmpy loaded (``FMU2Slave._functions``, fmpy pinned at 0.3.32) with
preallocated arrays, and check the status here: fmpy's per-call wrapper (a
logging hook and the status check) costs about 3 µs a call, as much as the
call itself.
"""

from __future__ import annotations

import ctypes
import functools
import itertools
import re
import shutil
import stat
import sys
import tempfile
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Real,
    fmi2ValueReference,
)

from .errors import ConfigError

__all__ = ["ExtractedFmu", "FmuError", "FmuInstance", "RealPort", "Variable", "check_archive", "unsafe_member"]

_STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
_WARNING = 1  # fmi2Warning: statuses above it are failures

# fmpy's native logger proxy (needed to format the variadic FMI 2.0 logger) keeps ONE
# process-wide Python callback.  A callback per instance would route every instance's
# messages to the newest one, and crash once that one is freed.  So there is a single
# callback for the process, and each live instance is told apart by the
# componentEnvironment pointer it passes to fmi2Instantiate.
_LIVE: dict[int, _Log] = {}


class _Log(list[tuple[str, str]]):
    """An instance's messages as ``(status, text)``; and, apart, the parameters it rejected.

    An FMU that refuses a parameter says which in the log category ``parameter:<name>``
    (the MK FMUs do, ``fmu_src/fmi_support.py``): kept as ``(name, text)`` in :attr:`rejections`.
    """

    def __init__(self) -> None:
        super().__init__()
        self.rejections: list[tuple[str, str]] = []


_KEYS = itertools.count(1)


def _dispatch(env: int | None, instance: bytes, status: int, category: bytes, message: bytes) -> None:
    messages = _LIVE.get(env or 0)
    if messages is not None:
        text = message.decode("utf-8", "replace")
        messages.append((_STATUS[status], text))
        if status > _WARNING and category and category.startswith(b"parameter:"):
            messages.rejections.append((category[10:].decode("utf-8", "replace"), text))


_LOGGER = fmi2CallbackLoggerTYPE(_dispatch)

# Live instances per loaded FMU library (dlopen handle).  PythonFMU's binary keeps its
# interpreter state in a namespace-scope ``std::shared_ptr`` (PySlaveInstance.cpp:
# ``pyState``), created at the first fmi2Instantiate.  At process exit glibc runs the
# C++ destructors registered with ``__cxa_atexit`` first (the shared_ptr frees its
# control block) and the library's ELF destructor after them (``onLibraryUnload`` ->
# ``finalizePythonInterpreter()``, which assigns ``nullptr`` to the destroyed shared_ptr
# and so releases the freed block a second time).  Valgrind shows that invalid read on
# every run; with some memory layouts it corrupted the heap and the process aborted at
# exit (code 134) after a complete run.  The binary exports ``finalizePythonInterpreter``:
# calling it ourselves once the library's last instance is freed, and before unloading,
# releases the state while the shared_ptr is still alive, so the exit-time call finds
# an empty pointer and frees nothing.  It only joins a finished thread here: in a Python
# host PythonFMU does not own the interpreter (``PyState::Worker`` returns at once when
# ``Py_IsInitialized()``), and a later instantiation creates a fresh state.
_LIBRARY_USERS: dict[int, int] = {}


def _hold_library(fmu: FMU2Slave) -> None:
    handle = fmu.dll._handle
    _LIBRARY_USERS[handle] = _LIBRARY_USERS.get(handle, 0) + 1


def _release_library(fmu: FMU2Slave) -> None:
    """Unload ``fmu``'s library; the last user first releases PythonFMU's interpreter state."""
    handle = fmu.dll._handle
    users = _LIBRARY_USERS.pop(handle, 1) - 1
    if users > 0:
        _LIBRARY_USERS[handle] = users
    else:
        finalize = getattr(fmu.dll, "finalizePythonInterpreter", None)  # absent: not a PythonFMU binary
        if finalize is not None:
            finalize.argtypes, finalize.restype = [], None
            finalize()
    fmu.freeLibrary()


class FmuError(RuntimeError):
    """An FMI call failed; the message is what the FMU logged (or the call and status).

    Parameters
    ----------
    message : str
        What went wrong, without the instance's name.
    instance : str, optional
        Name of the instance it came from (``None``: not known where it was raised),
        so that a caller can phrase the error without parsing the message.
    """

    def __init__(self, message: str, *, instance: str | None = None) -> None:
        super().__init__(message)
        self.instance = instance

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # pickled (to another process) with its instance: the default keeps ``args`` only
        return functools.partial(FmuError, instance=self.instance), self.args


@dataclass(frozen=True)
class Variable:
    """What the master needs to know of one scalar variable."""

    name: str
    value_reference: int
    type: str  # "Real", "Integer", "Boolean", "String"
    causality: str
    variability: str
    unit: str | None
    start: str | None
    description: str | None


def _variables(md: Any) -> dict[str, Variable]:
    """The model description's variables by name."""
    variables = {}
    for v in md.modelVariables:
        unit = v.unit if v.unit is not None else (v.declaredType.unit if v.declaredType else None)
        variables[v.name] = Variable(
            v.name, v.valueReference, v.type, v.causality, v.variability, unit, v.start, v.description
        )
    return variables


_DRIVE = re.compile(r"^[A-Za-z]:")


def unsafe_member(info: zipfile.ZipInfo) -> str | None:
    """Why extracting the archive entry ``info`` would write outside its folder, or None if it would not.

    An absolute path (``/x``, ``\\x``), a drive letter (``C:x``), a ``..`` part, or a
    symbolic link (Unix mode bits in the entry's external attributes).  Python's
    ``zipfile`` would silently rewrite the first three and write the link as a file;
    an archive that has them was not made by an FMU or SSP exporter: refused.
    """
    name = info.filename
    parts = name.replace("\\", "/").split("/")
    if name.startswith(("/", "\\")):
        return "is an absolute path"
    if _DRIVE.match(name):
        return "names a drive"
    if ".." in parts:
        return "climbs out of the folder (..)"
    if stat.S_ISLNK(info.external_attr >> 16):
        return "is a symbolic link"
    return None


def check_archive(path: Path) -> None:
    """Refuse (:class:`ConfigError`) an FMU archive with an entry that would extract outside its folder, or encrypted.

    Checked before anything is read or extracted; an archive that is no zip at all is left
    to the reader (fmpy), which says so.
    """
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return
    for info in infos:
        problem = unsafe_member(info)
        if problem is None and info.flag_bits & 0x1:  # zipfile would raise RuntimeError when it reads it
            problem = "is encrypted (an FMU's entries are not)"
        if problem is not None:
            raise ConfigError(
                f"FMU {str(path)!r}: entry {info.filename!r} {problem}; refused, nothing extracted",
                parameter="fmu",
                value=str(path),
                reason=f"entry {info.filename!r} {problem}",
            )


def _extract(path: Path, folder: str) -> None:
    check_archive(path)
    try:
        extract(str(path), folder)
    except OSError as err:  # a full or unwritable temporary folder: say what was being done
        raise OSError(err.errno, f"cannot extract {path.name} into {folder} ({err.strerror or err})") from None


class ExtractedFmu:
    """An FMU extracted once and its model description read once, for many instances (:class:`FmuInstance`).

    Reading the model description and extracting the archive cost about 3.5 ms per
    FMU (measured, 0.7 MB each); a sweep worker that runs many points keeps one of
    these per FMU and passes it to :class:`FmuInstance` instead of the path.  The
    instances load the FMU's library from the one folder; :meth:`close` (after the
    last of them is closed) removes it.

    Parameters
    ----------
    path : Path
        The ``.fmu`` file.
    folder : Path, optional
        An empty or new folder to extract into (default: a new temporary folder).
    shown_path : str, optional
        The FMU's path as the runs report it (``metrics.json``'s ``fmus``); default: ``path``.
        A Dask worker extracts its own copy of a file that the client named.
    """

    def __init__(self, path: Path, folder: Path | None = None, shown_path: str | None = None) -> None:
        self.path = Path(path)
        self.shown_path = str(self.path) if shown_path is None else shown_path
        check_archive(self.path)
        md = read_model_description(str(self.path))
        self.guid: str = md.guid
        self.model_name: str = md.modelName
        self.model_identifier: str = md.coSimulation.modelIdentifier
        self.variables: dict[str, Variable] = _variables(md)
        if folder is None:
            self.folder = tempfile.mkdtemp(prefix=f"mk-{self.model_name}-")
        else:
            Path(folder).mkdir(parents=True, exist_ok=True)
            self.folder = str(folder)
        try:
            _extract(self.path, self.folder)
            module = Path(self.folder, "resources", "slavemodule.txt")
            #: the entry module recorded in the FMU (as :func:`cosim.build.built_module` reads it), or None
            self.module: str | None = module.read_text().strip() if module.is_file() else None
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Remove the extracted files (no instance of them may be alive)."""
        shutil.rmtree(self.folder, ignore_errors=True)

    def __enter__(self) -> ExtractedFmu:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class FmuInstance:
    """An instantiated co-simulation FMU, freed (with its extracted files) by :meth:`close`.

    Parameters
    ----------
    path : Path or ExtractedFmu
        The ``.fmu`` file (read and extracted into a temporary folder of this instance's,
        removed by :meth:`close`), or an FMU extracted already (its folder is left as it is).
    instance_name : str
        Name of the instance, used in messages.
    """

    def __init__(self, path: Path | ExtractedFmu, instance_name: str) -> None:
        self.name = instance_name
        self.messages = _Log()
        self._initialized = False
        self._fmu: FMU2Slave | None = None
        if isinstance(path, ExtractedFmu):
            self.path = path.path
            self.guid: str = path.guid
            self.model_name: str = path.model_name
            model_identifier = path.model_identifier
            self.variables: dict[str, Variable] = path.variables
            self._unzipdir, self._owns_folder = path.folder, False
        else:
            self.path = Path(path)
            check_archive(self.path)
            md = read_model_description(str(self.path))
            self.guid = md.guid
            self.model_name = md.modelName
            model_identifier = md.coSimulation.modelIdentifier
            self.variables = _variables(md)
            self._unzipdir, self._owns_folder = tempfile.mkdtemp(prefix=f"mk-{instance_name}-"), True
        try:
            if self._owns_folder:
                _extract(self.path, self._unzipdir)
            self._resources = str(Path(self._unzipdir, "resources"))
            self._key = next(_KEYS)
            _LIVE[self._key] = self.messages
            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = _LOGGER
            self._callbacks.componentEnvironment = self._key
            # The FMI 2.0 logger is variadic; fmpy's native proxy formats the message.
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(self._callbacks))
            fmu = FMU2Slave(
                guid=self.guid,
                unzipDirectory=self._unzipdir,
                modelIdentifier=model_identifier,
                instanceName=instance_name,
            )
            _hold_library(fmu)
            self._fmu = fmu
            try:
                fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
            except Exception as err:  # fmpy raises a bare Exception here
                raise FmuError(
                    self.error_message(f"fmi2Instantiate of {self.path} failed: {err}"), instance=self.name
                ) from None
        except BaseException:
            self.close()
            raise

    # -- life cycle ---------------------------------------------------------------------------------

    def error_message(self, default: str) -> str:
        """The FMU's first error-level message (pythonfmu adds a fatal one after it), else ``default``."""
        for status, text in self.messages:
            if status in ("DISCARD", "ERROR", "FATAL"):
                return text
        return default

    def rejection(self) -> tuple[str, str] | None:
        """``(parameter, message)`` of the first parameter the FMU said it rejected, if it did."""
        return self.messages.rejections[0] if self.messages.rejections else None

    def _checked(self, what: str, call: Any, *args: Any) -> Any:
        assert self._fmu is not None
        try:
            return call(*args)
        except FMICallException as err:
            raise FmuError(self.error_message(f"{what} failed: {err}"), instance=self.name) from None

    def initialize(self, parameters: Mapping[str, float | int], start_time: float, stop_time: float) -> None:
        """Set ``parameters`` by name, then set up the experiment and initialise.

        Raises
        ------
        KeyError
            A name that is not a parameter of this FMU (message lists the valid ones).
        FmuError
            The FMU rejected the values (message is the FMU's own).
        """
        fmu = self._fmu
        assert fmu is not None
        reals: list[tuple[int, float]] = []
        ints: list[tuple[int, int]] = []
        for name, value in parameters.items():
            var = self.variables.get(name)
            if var is None or var.causality != "parameter":
                raise KeyError(name)
            if var.type == "Real":
                reals.append((var.value_reference, float(value)))
            elif var.type == "Integer":
                ints.append((var.value_reference, int(value)))
            else:
                raise TypeError(f"{self.name}.{name} is of type {var.type}, which the master cannot set")
        self._checked("fmi2SetupExperiment", fmu.setupExperiment, None, start_time, stop_time)
        if reals:
            self._checked("fmi2SetReal", fmu.setReal, [r for r, _ in reals], [v for _, v in reals])
        if ints:
            self._checked("fmi2SetInteger", fmu.setInteger, [r for r, _ in ints], [v for _, v in ints])
        self._checked("fmi2EnterInitializationMode", fmu.enterInitializationMode)
        self._checked("fmi2ExitInitializationMode", fmu.exitInitializationMode)
        self._initialized = True
        # An FMU may also refuse its parameters by logging an error and returning fmi2OK
        # (the MK FMUs do: a Python exception would be fatal in pythonfmu).
        if any(status in ("ERROR", "FATAL") for status, _ in self.messages):
            raise FmuError(self.error_message("initialisation logged an error"), instance=self.name)

    def close(self) -> None:
        """Terminate, free the instance and unload the library; remove the extracted files (if its own).

        The last instance of a library also releases PythonFMU's interpreter state
        before the library is unloaded (see ``_release_library``).
        """
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            try:
                if self._initialized and fmu.component is not None:
                    fmu.terminate()
            except FMICallException:
                pass  # already failed; freeing is all that is left to do
            finally:
                if fmu.component is not None:
                    fmu.fmi2FreeInstance(fmu.component)
                    fmu.component = None
                _release_library(fmu)
        _LIVE.pop(getattr(self, "_key", 0), None)
        # pythonfmu prepends the resources folder to sys.path at each instantiation.
        while getattr(self, "_resources", None) in sys.path:
            sys.path.remove(self._resources)
        if self._owns_folder:
            shutil.rmtree(self._unzipdir, ignore_errors=True)

    def __enter__(self) -> FmuInstance:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- data exchange --------------------------------------------------------------------------------

    def names(self, causality: str, type_: str = "Real") -> list[str]:
        """Names of the variables of one causality and type, in value-reference order."""
        return [v.name for v in self.variables.values() if v.causality == causality and v.type == type_]

    def real_port(self, names: Sequence[str]) -> RealPort:
        """A fast reader/writer of the Real variables ``names``."""
        assert self._fmu is not None
        refs = []
        for name in names:
            var = self.variables.get(name)
            if var is None or var.type != "Real":
                raise KeyError(name)
            refs.append(var.value_reference)
        return RealPort(self._fmu, refs, instance=self.name)

    def get_integers(self, names: Sequence[str]) -> list[int]:
        """Current values of the Integer variables ``names``."""
        assert self._fmu is not None
        refs = [self.variables[n].value_reference for n in names]
        return list(self._checked("fmi2GetInteger", self._fmu.getInteger, refs))

    def stepper(self) -> Callable[[float, float], None]:
        """A fast ``do_step(t, h)``: advance from ``t`` by ``h`` [s], :class:`FmuError` if refused."""
        assert self._fmu is not None
        raw, component, name = self._fmu._functions["fmi2DoStep"], self._fmu.component, self.name

        def do_step(t: float, h: float) -> None:
            status = raw(component, t, h, 1)
            if status > _WARNING:
                raise FmuError(
                    self.error_message(f"fmi2DoStep at t = {t!r} s returned {_STATUS[status]}"), instance=name
                )

        return do_step

    def do_step(self, t: float, h: float) -> None:
        """Advance from communication point ``t`` by ``h`` [s]; :class:`FmuError` if the FMU refuses."""
        self.stepper()(t, h)


class RealPort:
    """Preallocated ``fmi2GetReal``/``fmi2SetReal`` for a fixed list of value references."""

    def __init__(self, fmu: FMU2Slave, refs: Sequence[int], *, instance: str | None = None) -> None:
        self._instance = instance  # named in its errors
        self._component = fmu.component
        self._get = fmu._functions["fmi2GetReal"]
        self._set = fmu._functions["fmi2SetReal"]
        self._n = len(refs)
        self._refs = (fmi2ValueReference * self._n)(*refs)
        self._values = (fmi2Real * self._n)()

    def get(self) -> list[float]:
        """Current values."""
        if self._n and self._get(self._component, self._refs, self._n, self._values) > _WARNING:
            raise FmuError("fmi2GetReal failed", instance=self._instance)
        return self._values[:]

    def set(self, values: Sequence[float]) -> None:
        """Set ``values`` (in the order of the references)."""
        if self._n:
            self._values[:] = values
            if self._set(self._component, self._refs, self._n, self._values) > _WARNING:
                raise FmuError("fmi2SetReal failed", instance=self._instance)
