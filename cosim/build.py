"""Build the two MK FMUs from ``fmu_src`` with pythonfmu, each with model code of its own.

pythonfmu imports an FMU's code by module name into the host's one
interpreter, so two FMUs that ship a module of the same name share whichever
was imported first (PythonFMU issue #228).  Every build therefore bundles the
sources as a package named after the FMU *and* a digest of the sources, with a
one-line entry script of the same name::

    resources/mkrobotplant_<digest>.py        from mkrobotplant_<digest>_pkg.mk_plant import MKRobotPlant
    resources/mkrobotplant_<digest>_pkg/...   the modules of fmu_src the FMUs import

What is shipped follows the imports (:func:`_sources`): the two FMU modules and,
recursively, every module of fmu_src a relative import in them names, subpackages
and their ``__init__.py`` included; an import of a module fmu_src does not have
fails the build in one line.  Two builds whose code differs never share a module,
and the plant never runs the controller's copy.  The digest covers the files
shipped and tells whether a built FMU is stale.

Before an FMU is used, :func:`ensure_fmus` checks it (:func:`fmu_status`): a
zip archive whose every member has its CRC, with every file pythonfmu writes,
and the right model identifier.  A damaged FMU is rebuilt, with one line on
stderr.  The check reads the whole archive (about 0.7 MB each); measured, it
costs about 1 ms per FMU, so its verdict is not cached.

The build runs in a process of its own (``python -m cosim.build``).  It stops
at the next step between files, removing what it had begun, on SIGINT,
SIGTERM or SIGHUP, and when its standard input ends (``--watch-stdin``: the
process that started it closed the pipe or is gone, even by SIGKILL); its exit
code is then 128 + the signal.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import errno
import functools
import hashlib
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import xml.etree.ElementTree as ET
import zipfile
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from .master import Interrupted  # numpy and fmpy: ~0.15 s more for the build process, once per source change

__all__ = [
    "FMUS",
    "FMU_DIR_VARIABLE",
    "BuildError",
    "BuildInterrupted",
    "FmuSpec",
    "FmuStatus",
    "build_fmus",
    "built_module",
    "default_fmu_dir",
    "ensure_fmus",
    "fmu_status",
    "main",
    "source_digest",
    "source_dir",
]

#: Environment variable naming the folder for the FMUs; it wins over every default.
FMU_DIR_VARIABLE = "MK_COSIM_FMU_DIR"

_PROG = "build_fmu.py"
_ERROR_PREFIX = f"{_PROG}: error: "
#: Signals that stop a build: the parent's (those ``cosim run`` turns into a stop request) and the build process's.
_PARENT_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM") if hasattr(signal, name))
_CHILD_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))
#: Seconds the build process has to stop once asked; its longest step (one pythonfmu build) takes ~0.1 s.
_STOP_GRACE = 10.0

#: Changes whenever this module changes what it writes into an FMU.
_LAYOUT_VERSION = "4"

# The entry module pythonfmu imports.  pythonfmu 0.7.0's findClass (PySlaveInstance.cpp)
# re-executes this file at every fmi2Instantiate (globals: the module's, locals: a new
# dict), keeps a reference to every class it finds there (a list it never frees), and
# calls Py_DECREF on the borrowed PyModule_GetDict result.  Measured: an entry module
# with only an import line lost one reference to its globals per instantiation and failed
# at the second one ("module has no attribute"), a segfault following; one that defined
# its class leaked a class object (~13 KB) per instantiation.  So the class is defined on
# the first import only (a re-execution just names it: what findClass still leaks is then
# one MRO list and its repr strings, about 1 KB), and each instantiation hands one
# reference to the globals back (_KEEP, 8 bytes each), so their count can only grow.
_ENTRY = '''"""Entry module of {spec.class_name} (written by cosim/build.py)."""

if "_CLASS" not in globals():  # the first import; see cosim/build.py for why
    from {package}.{spec.module} import {spec.class_name} as _Model

    _KEEP = [globals()] * 4

    class {spec.class_name}(_Model):
        def __init__(self, **kwargs):
            _KEEP.append(globals())
            super().__init__(**kwargs)

    _CLASS = {spec.class_name}
else:  # pythonfmu re-executing this file: name the existing class, define no new one
    {spec.class_name} = _CLASS
'''


@dataclass(frozen=True)
class FmuSpec:
    """One FMU: its model identifier (the class name) and the module defining the class."""

    class_name: str
    module: str

    @property
    def filename(self) -> str:
        return f"{self.class_name}.fmu"

    def stem(self, digest: str) -> str:
        """Name of the entry module inside the FMU (``resources/slavemodule.txt``)."""
        return f"{self.class_name.lower()}_{digest}"


def _fmus() -> dict[str, FmuSpec]:
    from .mk_system import MK  # the system says which FMUs it has

    return {c.name: FmuSpec(c.model, c.module) for c in MK.components}


#: Component name to the FMU built for it (from :data:`cosim.mk_system.MK`).
FMUS = _fmus()


class BuildError(Exception):
    """The FMUs could not be built or stored: one line, and no half-written file is left.

    Attributes
    ----------
    path : Path
        The folder or FMU concerned.
    environment : bool
        True when the machine is the cause, not the sources: the FMU folder cannot be
        created or written, the disk is full, there is no usable home folder.  ``cosim
        run`` exits with 2 for it, as for other bad input from outside; with 1 otherwise
        (pythonfmu failed on the sources, the build process died).
    """

    def __init__(self, message: str, path: Path, environment: bool = False) -> None:
        super().__init__(message)
        self.path = Path(path)
        self.environment = environment

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (str(self), self.path, self.environment))


class BuildInterrupted(Interrupted):
    """A stop request (SIGINT, SIGTERM) during the build; the build process removed its files.

    A :class:`cosim.master.Interrupted`: the run stopped before its first step.
    ``signum`` is the signal, or None when ``should_stop`` of :func:`build_fmus` asked.
    """

    def __init__(self, signum: int | None = None) -> None:
        super().__init__("during the FMU build")
        self.signum = signum

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.signum,))


@dataclass(frozen=True)
class FmuStatus:
    """What :func:`fmu_status` found in one FMU file.

    ``state`` is ``"ok"`` (intact, built from these sources), ``"missing"``,
    ``"stale"`` (intact as far as read, built from other sources) or
    ``"damaged"``; ``reason`` says in a few words what is damaged.
    """

    path: Path
    state: Literal["ok", "missing", "stale", "damaged"]
    reason: str = ""


def source_dir() -> Path:
    """The ``fmu_src`` package this installation was made from."""
    import fmu_src

    return Path(fmu_src.__file__).resolve().parent


@dataclass(frozen=True)
class _Place:
    """A folder for the FMUs and how an error names it."""

    path: Path
    what: str  # "the FMU folder X", "the FMU cache X"
    advice: str = ""  # appended to an error the environment causes
    base: Path | None = None  # the cache base folder, created with mode 0700 if missing (XDG)


def _given_place(out_dir: Path) -> _Place:
    return _Place(Path(out_dir), f"the FMU folder {out_dir}")


def _writable(folder: Path) -> bool:
    """Whether ``folder`` is, or could be created as, a folder this process can write."""
    while not os.path.lexists(folder) and folder.parent != folder:
        folder = folder.parent
    return folder.is_dir() and os.access(folder, os.W_OK | os.X_OK)


def _default_place() -> _Place:
    env = os.environ.get(FMU_DIR_VARIABLE, "")
    if env:
        path = Path(env).absolute()
        return _Place(path, f"the FMU folder {path} ({FMU_DIR_VARIABLE})")
    root = source_dir().parent
    checkout = root / "build" / "fmu"
    if (root / "pyproject.toml").is_file() and _writable(checkout):
        return _Place(checkout, f"the FMU folder {checkout}", f"; set {FMU_DIR_VARIABLE}")
    advice = f"; set XDG_CACHE_HOME or {FMU_DIR_VARIABLE}"
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    if os.path.isabs(xdg):  # the XDG base directory specification: ignore it if empty or relative
        base = Path(xdg)
    else:
        try:
            home = Path.home()
        except RuntimeError:  # HOME unset and no entry in the password database
            user = os.getuid() if hasattr(os, "getuid") else "?"
            raise BuildError(
                f"cannot find a folder for the FMU cache: HOME is not set and user {user} has no home directory"
                + advice,
                Path("~"),
                environment=True,
            ) from None
        given = os.environ.get("HOME")
        if given is not None and not os.path.isabs(given):  # Python would make "" the root folder
            shown = "is empty" if not given else f"{given} is not an absolute path"
            raise BuildError(f"cannot find a folder for the FMU cache: HOME {shown}{advice}", Path("~"), True)
        base = home / ".cache"
        if not home.is_dir():  # never create a home folder
            source = "HOME" if given is not None else "the home folder"
            raise BuildError(
                f"cannot write the FMU cache {base / 'mk-cosim' / 'fmu'}: {source} {home} is not a folder{advice}",
                base / "mk-cosim" / "fmu",
                environment=True,
            )
    path = base / "mk-cosim" / "fmu"
    return _Place(path, f"the FMU cache {path}", advice, base)


def default_fmu_dir() -> Path:
    """The folder for the FMUs when none is given, the first of:

    1. ``$MK_COSIM_FMU_DIR``, if set and not empty;
    2. ``build/fmu`` of the source checkout (an editable install), if it can be written;
    3. the user's cache: ``$XDG_CACHE_HOME/mk-cosim/fmu``, or ``~/.cache/mk-cosim/fmu`` when
       XDG_CACHE_HOME is unset, empty or relative (the XDG base directory specification
       says to ignore it then).

    Raises
    ------
    BuildError
        The cache is needed and there is no usable home folder: HOME names no folder, or
        HOME is unset and the user has no entry in the password database
        (``environment`` is True).
    """
    return _default_place().path


def _make_folder(place: _Place) -> None:
    """Create the FMU folder (and a missing cache base folder, mode 0700) and check that it can be written."""
    try:
        if place.base is not None and not place.base.is_dir():
            place.base.mkdir(mode=0o700, parents=True, exist_ok=True)
        place.path.mkdir(parents=True, exist_ok=True)
        if not os.access(place.path, os.W_OK | os.X_OK):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(place.path))
    except OSError as err:
        raise BuildError(
            f"cannot write {place.what}: {err.strerror or err}{place.advice}", place.path, environment=True
        ) from None


#: The name the FMU sources have in the host; inside an FMU they are a package of another name.
_PACKAGE = "fmu_src"


@dataclass(frozen=True)
class _Module:
    """A module of the FMU sources: its dotted name within them, its file (relative), whether it is a package."""

    parts: tuple[str, ...]
    file: Path | None  # None: a namespace package (a folder without __init__.py)
    package: bool


def _find(src: Path, parts: tuple[str, ...]) -> _Module | None:
    """The module ``parts`` of ``src`` as Python's path finder would find it, or None."""
    folder, rel = src.joinpath(*parts), Path(*parts)
    if (folder / "__init__.py").is_file():
        return _Module(parts, rel / "__init__.py", True)
    if parts and folder.with_name(f"{parts[-1]}.py").is_file():
        return _Module(parts, rel.with_name(f"{parts[-1]}.py"), False)
    if folder.is_dir():
        return _Module(parts, None, True)
    return None


#: What every relative import (``from .x``, ``from . import``, ``from..x``, a backslash continuation) or
#: import of fmu_src by name contains: a file without it is not parsed (parsing all the sources takes ~20 ms).
_MAY_IMPORT = re.compile(rb"\bfrom[\s\\]*\.+[\s\\]*(?:\w|[\x80-\xff]|import)|\b" + _PACKAGE.encode() + rb"\b")


def _statements(body: list[ast.stmt]) -> Iterator[ast.stmt]:
    """Every statement in ``body``, nested ones too (a function's, a branch's): the only places of an import."""
    for node in body:
        yield node
        for _, value in ast.iter_fields(node):
            for item in value if isinstance(value, list) else ():
                if isinstance(item, ast.stmt):
                    yield from _statements([item])
                elif isinstance(item, (ast.ExceptHandler, ast.match_case)):
                    yield from _statements(item.body)


@functools.lru_cache(maxsize=64)
def _imports(data: bytes) -> tuple[tuple[int, int, str, tuple[str, ...]], ...]:
    """The imports of a source file, a function's too: ``(line, level, module, names)``, ``names`` empty for
    ``import a.b``; cached by content, as every :func:`ensure_fmus` reads the sources.

    A file that does not parse imports nothing here: pythonfmu's import then says what is wrong with it.
    """
    if not _MAY_IMPORT.search(data):
        return ()
    try:
        tree = ast.parse(data)
    except (SyntaxError, ValueError):  # ValueError: a null byte
        return ()
    found: list[tuple[int, int, str, tuple[str, ...]]] = []
    for node in _statements(tree.body):
        if isinstance(node, ast.Import):
            found += [(node.lineno, 0, alias.name, ()) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            found.append((node.lineno, node.level, node.module or "", tuple(alias.name for alias in node.names)))
    return tuple(found)


@functools.lru_cache(maxsize=64)
def _defines(data: bytes, name: str) -> bool:
    """Whether a module may define ``name``: assigns, defines or imports it, star-imports, or does not parse."""
    try:
        tree = ast.parse(data)
    except (SyntaxError, ValueError):
        return True
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            bound = {node.id}
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            bound = {node.name}
        elif isinstance(node, ast.Import):
            bound = {alias.asname or alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            bound = {alias.asname or alias.name for alias in node.names}
        else:
            continue
        if bound & {name, "*", "__getattr__"}:
            return True
    return False


def _import_error(path: Path, line: int, what: str) -> BuildError:
    return BuildError(f"{path}:{line} imports {what}", path)


def _sources(src: Path) -> list[Path]:
    """The files the FMUs ship, relative to ``src``: their modules and what these import of ``src``, recursively.

    The entry module imports ``<package>.<module>`` of each FMU (:data:`FMUS`).  Every
    relative import in a file shipped (anywhere in it: a function's too) adds the module it
    names and the ``__init__.py`` of each package on the way, subpackages included; a
    module no shipped file imports is not shipped.  A file that does not parse is
    shipped unread: pythonfmu's import says what is wrong.

    Raises
    ------
    BuildError
        A file shipped imports a module ``src`` does not have, or reaches above ``src``, or
        imports ``fmu_src`` by its absolute name (inside an FMU it has another); one line
        naming the file, the line and the module.
    """
    modules: dict[tuple[str, ...], _Module] = {}
    queue: list[_Module] = []

    def add(parts: tuple[str, ...]) -> _Module | None:
        """Add module ``parts`` and the packages it is in; None if one of them is missing."""
        found = None
        for end in range(len(parts) + 1):
            found = modules.get(parts[:end]) or _find(src, parts[:end])
            if found is None:
                return None
            if found.parts not in modules:
                modules[found.parts] = found
                if found.file is not None:
                    queue.append(found)
        return found

    add(())
    for spec in FMUS.values():
        if add(tuple(spec.module.split("."))) is None:
            raise BuildError(f"{src} has no module {spec.module} (the module of {spec.class_name})", src)
    while queue:
        module = queue.pop()
        assert module.file is not None
        path = src / module.file
        here = module.parts if module.package else module.parts[:-1]  # the package relative imports start from
        for line, level, name, names in _imports(path.read_bytes()):
            if level == 0:
                if name.split(".")[0] == _PACKAGE:
                    raise _import_error(
                        path,
                        line,
                        f"{name} by its absolute name: import it relatively"
                        f" (each FMU ships {_PACKAGE} under a name of its own)",
                    )
                continue
            written = "." * level + name
            if level - 1 > len(here):
                raise _import_error(path, line, f"{written}, which is above {src}")
            base = here[: len(here) - level + 1] + tuple(filter(None, name.split(".")))
            target = add(base)
            if target is None:
                raise _import_error(path, line, f"{written}, which is not a module of {src}")
            for alias in names if target.package else ():
                if alias == "*" or add((*base, alias)) is not None:
                    continue  # a module of the package
                if target.file is None or not _defines((src / target.file).read_bytes(), alias):
                    shown = f"{written}.{alias}" if name else f"{written}{alias}"
                    raise _import_error(path, line, f"{shown}, which is not a module of {src}")
    return sorted(m.file for m in modules.values() if m.file is not None)


def _digest(src: Path, sources: list[Path]) -> str:
    import pythonfmu

    h = hashlib.sha256(f"layout {_LAYOUT_VERSION}; pythonfmu {pythonfmu.__version__}\n{_ENTRY}".encode())
    for rel in sources:  # a top-level file's relative path is its name, as before subpackages were shipped
        h.update(rel.as_posix().encode() + b"\0" + (src / rel).read_bytes() + b"\0")
    return h.hexdigest()[:16]


def source_digest(src: Path | None = None) -> str:
    """A 16-hex-digit digest of the sources the FMUs ship, the entry module, the pythonfmu version and the layout.

    Raises
    ------
    BuildError
        The sources import a module they do not have (see :func:`_sources`).
    """
    src = source_dir() if src is None else Path(src)
    return _digest(src, _sources(src))


def built_module(fmu: Path) -> str | None:
    """The entry module recorded in an FMU (``resources/slavemodule.txt``), or None if unreadable."""
    try:
        with zipfile.ZipFile(fmu) as zf:
            return zf.read("resources/slavemodule.txt").decode().strip()
    except (OSError, KeyError, zipfile.BadZipFile):
        return None


def _members(spec: FmuSpec, digest: str, sources: list[Path]) -> set[str]:
    """Every file pythonfmu 0.7.0's ``FmuBuilder.build_FMU`` writes for this build (as its builder.py does)."""
    import pythonfmu

    here = Path(pythonfmu.__file__).parent
    binaries = here / "resources" / "binaries"
    stem = spec.stem(digest)
    return {
        "modelDescription.xml",
        "resources/slavemodule.txt",
        f"resources/{stem}.py",
        *(f"resources/{stem}_pkg/{rel.as_posix()}" for rel in sources),
        *(f"resources/pythonfmu/{path.name}" for path in here.glob("*.py")),
        *(
            f"binaries/{path.parent.relative_to(binaries).as_posix()}/{spec.class_name}{path.suffix}"
            for path in binaries.rglob("*")
            if path.suffix in (".dll", ".so", ".dylib")
        ),
    }


class _Damage(Exception):
    """What is wrong with an FMU, in a few words."""


#: What zipfile raises on damaged data (a bad CRC is a BadZipFile), besides OSError.
_ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, ValueError, NotImplementedError, RuntimeError)


def _read(zf: zipfile.ZipFile, name: str) -> bytes:
    """The whole member ``name``; zipfile checks its CRC at the end."""
    try:
        with zf.open(name) as f:
            return b"".join(iter(lambda: f.read(1 << 20), b""))
    except KeyError:
        raise _Damage(f"{name} is missing") from None
    except zipfile.BadZipFile as err:
        raise _Damage(f"bad CRC in {name}" if "CRC" in str(err) else f"{name} is unreadable ({err})") from None
    except _ZIP_ERRORS as err:
        raise _Damage(f"{name} is unreadable ({err})") from None


def _check_members(zf: zipfile.ZipFile, spec: FmuSpec, digest: str, sources: list[Path]) -> bool:
    """Raise :class:`_Damage` if ``zf`` is not a sound FMU of ``spec``; return whether it is stale."""
    try:
        root = ET.fromstring(_read(zf, "modelDescription.xml"))
    except ET.ParseError:
        raise _Damage("modelDescription.xml is not XML") from None
    cs = root.find("CoSimulation")
    if root.tag != "fmiModelDescription" or root.get("fmiVersion") != "2.0" or cs is None:
        raise _Damage("modelDescription.xml does not describe an FMI 2.0 co-simulation FMU")
    if cs.get("modelIdentifier") != spec.class_name:
        raise _Damage(f"its model identifier is {cs.get('modelIdentifier')}, not {spec.class_name}")
    if _read(zf, "resources/slavemodule.txt").decode(errors="replace").strip() != spec.stem(digest):
        return True  # built from other sources: rebuilt anyway, no need to read the rest
    missing = sorted(_members(spec, digest, sources) - set(zf.namelist()))
    if missing:
        more = f" (and {len(missing) - 1} more files)" if len(missing) > 1 else ""
        raise _Damage(f"{missing[0]} is missing{more}")
    for info in zf.infolist():
        if info.filename not in ("modelDescription.xml", "resources/slavemodule.txt"):
            _read(zf, info.filename)
    return False


def _status(fmu: Path, spec: FmuSpec, digest: str, sources: list[Path]) -> FmuStatus:
    if not os.path.lexists(fmu):
        return FmuStatus(fmu, "missing")
    if fmu.is_dir():
        return FmuStatus(fmu, "damaged", "a folder, not a file")
    if not fmu.is_file():  # a FIFO would block the reader forever, a device is no archive
        return FmuStatus(fmu, "damaged", "not a regular file")
    try:
        with zipfile.ZipFile(fmu) as zf:
            stale = _check_members(zf, spec, digest, sources)
    except _Damage as err:
        return FmuStatus(fmu, "damaged", str(err))
    except OSError as err:
        return FmuStatus(fmu, "damaged", f"unreadable: {err.strerror or err}")
    except _ZIP_ERRORS:
        return FmuStatus(fmu, "damaged", "not a zip archive")
    return FmuStatus(fmu, "stale" if stale else "ok")


def fmu_status(fmu: Path, spec: FmuSpec, src: Path | None = None) -> FmuStatus:
    """Check the FMU file ``fmu`` of ``spec`` against the sources ``src`` (default: this installation's).

    Reads the whole archive: every member's CRC, every file pythonfmu writes
    (the binaries, ``modelDescription.xml``, the bundled sources and pythonfmu), the
    model identifier, and the entry module that tells the sources it was built from.

    Raises
    ------
    BuildError
        The sources import a module they do not have (the build would fail the same way).
    """
    src = source_dir() if src is None else Path(src)
    sources = _sources(src)
    return _status(Path(fmu), spec, _digest(src, sources), sources)


def _statuses(out_dir: Path, src: Path) -> dict[str, FmuStatus]:
    sources = _sources(src)
    digest = _digest(src, sources)
    return {key: _status(out_dir / spec.filename, spec, digest, sources) for key, spec in FMUS.items()}


def _os_reason(err: OSError) -> str:
    return f"{err.filename}: {err.strerror}" if err.filename and err.strerror else str(err)


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _build_one(spec: FmuSpec, src: Path, digest: str, out_dir: Path, stop: Callable[[], None]) -> None:
    """Build ``spec`` into ``out_dir`` atomically; whatever happens, no staging file or temporary folder is left."""
    from pythonfmu import FmuBuilder

    target = out_dir / spec.filename
    staged = out_dir / f".{spec.filename}.{os.getpid()}.tmp"
    stem = spec.stem(digest)
    try:
        with tempfile.TemporaryDirectory(prefix="mk-fmu-") as tmp:
            work = Path(tmp)
            package = work / f"{stem}_pkg"
            package.mkdir()
            sources = _sources(src)
            for rel in sources:
                (package / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src / rel, package / rel)
            script = work / f"{stem}.py"
            script.write_text(_ENTRY.format(package=f"{stem}_pkg", spec=spec))
            stop()
            try:
                built = FmuBuilder.build_FMU(script, dest=work / "out", project_files=[package])
            except OSError:
                raise
            except Exception as err:  # pythonfmu imports the sources: any error of theirs
                raise BuildError(
                    f"pythonfmu could not build {spec.filename}: {type(err).__name__}: {_one_line(str(err))}", target
                ) from err
            stop()
            shutil.copyfile(built, staged)
        status = _status(staged, spec, digest, sources)
        if status.state != "ok":
            raise BuildError(f"pythonfmu built a damaged {spec.filename} ({status.reason or status.state})", target)
        stop()
        if target.is_dir() and not target.is_symlink():  # a folder in the FMU's place
            shutil.rmtree(target)
        # Atomic: a concurrent reader sees the old FMU or the new one, never half of one.
        os.replace(staged, target)
    except OSError as err:
        raise BuildError(f"cannot build {spec.filename}: {_os_reason(err)}", target, environment=True) from err
    finally:
        with contextlib.suppress(FileNotFoundError):
            staged.unlink()


def build_fmus(
    out_dir: Path,
    src: Path | None = None,
    *,
    force: bool = False,
    should_stop: Callable[[], bool] | None = None,
) -> dict[str, Path]:
    """Build the FMUs of ``FMUS`` into ``out_dir``, skipping those intact and built from these sources.

    In this process: pythonfmu's builder imports the model modules and edits
    ``sys.path``; :func:`ensure_fmus` runs it in a process of its own.

    Parameters
    ----------
    out_dir : Path
        Folder for ``MKRobotPlant.fmu`` and ``MKRobotController.fmu``.
    src : Path, optional
        A copy of ``fmu_src`` to build from (default: this installation's).
    force : bool
        Rebuild even if the FMU is up to date.
    should_stop : callable, optional
        Asked between the steps of the build; ``True`` stops it, removing the files
        of the FMU under way, and raises :class:`BuildInterrupted`.

    Returns
    -------
    dict
        Instance name (``plant``, ``controller``) to FMU path.

    Raises
    ------
    BuildError
        An FMU could not be built (one line); those built before it are in place.
    BuildInterrupted
        ``should_stop`` returned True.
    """
    return _build_fmus(_given_place(Path(out_dir)), src, force, should_stop)


def _build_fmus(
    place: _Place, src: Path | None, force: bool, should_stop: Callable[[], bool] | None
) -> dict[str, Path]:
    src = source_dir() if src is None else Path(src)

    def stop() -> None:
        if should_stop is not None and should_stop():
            raise BuildInterrupted()

    digest = source_digest(src)
    statuses = _statuses(place.path, src)
    todo = [key for key in FMUS if force or statuses[key].state != "ok"]
    if todo:  # an up-to-date folder that cannot be written is fine
        _make_folder(place)
    for key in todo:
        stop()
        _build_one(FMUS[key], src, digest, place.path, stop)
    return {key: place.path / spec.filename for key, spec in FMUS.items()}


@contextlib.contextmanager
def _signals_to(handler: Callable[[int, Any], None], signals: tuple[int, ...]) -> Iterator[None]:
    """While inside, ``signals`` go to ``handler`` (main thread only; an ignored signal stays ignored)."""
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in signals:
            old = signal.getsignal(signum)
            if old is not signal.SIG_IGN and old is not None:
                previous[signum] = signal.signal(signum, handler)
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


@contextlib.contextmanager
def _blocked(signals: tuple[int, ...]) -> Iterator[None]:
    """Block ``signals`` in this thread; a process started inside inherits the mask (POSIX)."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, signals)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _echo(data: bytes) -> None:
    text = data.decode(errors="replace")
    if text.strip():
        sys.stderr.write(text if text.endswith("\n") else text + "\n")


def _build_in_subprocess(place: _Place, src: Path | None) -> None:
    """``python -m cosim.build`` into ``place``, stopped cleanly when this process gets SIGINT or SIGTERM.

    During the build those signals (unless ignored) are passed on to the build
    process, which stops; once it has exited they are handed to the
    handlers that were in place before (a default SIGTERM then ends this process,
    a default SIGINT raises KeyboardInterrupt), and if those return,
    :class:`BuildInterrupted` is raised.  They are blocked while the build
    process starts, so one that comes before it handles them waits for it.
    """
    cmd = [sys.executable, "-m", "cosim.build", "--out", str(place.path.absolute()), "--watch-stdin"]
    if src is not None:
        cmd += ["--src", str(Path(src).absolute())]
    received: list[int] = []
    started: list[subprocess.Popen[bytes]] = []

    def on_signal(signum: int, frame: Any) -> None:
        received.append(signum)
        for proc in started:
            proc.send_signal(signum)  # acted on at once; the closed stdin tells it too
            if proc.stdin is not None:
                proc.stdin.close()

    errors: list[bytes] = []
    with _signals_to(on_signal, _PARENT_SIGNALS):
        with _blocked(_PARENT_SIGNALS):
            try:
                proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            except OSError as err:
                raise BuildError(f"cannot start the FMU build: {_os_reason(err)}", place.path, True) from err
            started.append(proc)
        stdin, stderr = proc.stdin, proc.stderr
        assert stdin is not None
        assert stderr is not None
        reader = threading.Thread(target=lambda: errors.append(stderr.read()), daemon=True)
        reader.start()
        try:
            if received:  # one may have come before the build process existed
                proc.send_signal(received[0])
                stdin.close()
            asked = None
            while proc.poll() is None:
                try:
                    proc.wait(timeout=0.1)
                except subprocess.TimeoutExpired:
                    if received:
                        asked = asked or time.monotonic()
                        if time.monotonic() - asked > _STOP_GRACE:
                            proc.kill()
        finally:
            if proc.poll() is None:  # this process is being stopped by an exception: stop the build first
                stdin.close()
                try:
                    proc.wait(timeout=_STOP_GRACE)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            stdin.close()
            reader.join(timeout=_STOP_GRACE)
            stderr.close()
    output = b"".join(errors)
    if received:
        _echo(output)
        for signum in received:
            signal.raise_signal(signum)  # to the handler that was in place before
        raise BuildInterrupted(received[0])
    if proc.returncode == 0:
        _echo(output)
        return
    lines = output.decode(errors="replace").splitlines()
    reported = [line.removeprefix(_ERROR_PREFIX) for line in lines if line.startswith(_ERROR_PREFIX)]
    _echo("\n".join(line for line in lines if not line.startswith(_ERROR_PREFIX)).encode())
    if reported and proc.returncode in (1, 2):
        environment = proc.returncode == 2
        raise BuildError(reported[-1] + (place.advice if environment else ""), place.path, environment)
    how = f"was killed by signal {-proc.returncode}" if proc.returncode < 0 else f"exited with {proc.returncode}"
    raise BuildError(f"the FMU build process {how}", place.path)


def ensure_fmus(out_dir: Path | None = None, src: Path | None = None) -> dict[str, Path]:
    """Paths of intact, up-to-date FMUs in ``out_dir``, building them in a subprocess if needed.

    An FMU is built when it is missing, stale (built from other sources) or
    damaged (see :func:`fmu_status`); a damaged one is named on stderr, one line
    each.  The build runs in a separate interpreter because pythonfmu's builder
    imports the model modules and edits ``sys.path`` of the process it runs in.

    Parameters
    ----------
    out_dir : Path, optional
        Folder of the FMUs; default: :func:`default_fmu_dir`.
    src : Path, optional
        A copy of ``fmu_src`` to build from (default: this installation's).

    Raises
    ------
    BuildError
        No FMU folder, or the build failed; one line, no half-written file left.
        ``environment`` is True when the folder cannot be created or written (or
        the disk is full, or there is no home folder for the cache): ``cosim run``
        exits with 2 then, with 1 for other build failures.
    BuildInterrupted
        SIGINT or SIGTERM arrived during the build and the handler in place before
        returned (as ``cosim run``'s does: it records the signal); the build
        process has stopped and removed its files.
    """
    place = _default_place() if out_dir is None else _given_place(Path(out_dir))
    src_dir = source_dir() if src is None else Path(src)
    todo = [status for status in _statuses(place.path, src_dir).values() if status.state != "ok"]
    if todo:
        damaged = [status for status in todo if status.state == "damaged"]
        try:
            _make_folder(place)  # first: a folder that cannot be written is one line, the damage in it
        except BuildError as err:
            if not damaged:
                raise
            what = "; ".join(f"{status.path} is damaged ({status.reason})" for status in damaged)
            raise BuildError(f"{what} and cannot be rebuilt: {err}", err.path, environment=True) from None
        for status in damaged:
            print(f"cosim: {status.path} is damaged ({status.reason}); rebuilding", file=sys.stderr)
        _build_in_subprocess(place, src)
        for status in _statuses(place.path, src_dir).values():
            if status.state != "ok":
                detail = f" ({status.reason})" if status.reason else ""
                raise BuildError(f"{status.path} is {status.state} after the build{detail}", status.path)
    return {key: place.path / spec.filename for key, spec in FMUS.items()}


@contextlib.contextmanager
def _stop_requests(watch_stdin: bool) -> Iterator[list[int]]:
    """SIGINT, SIGTERM, SIGHUP (and the end of stdin, as SIGTERM) append to a list the build checks between steps.

    Raising from the handler could cut a clean-up short; the flag is read only
    where stopping leaves nothing behind.  The signals are unblocked: ``cosim
    run`` starts this process with them blocked, so that one sent early waits here.
    """
    caught: list[int] = []
    with _signals_to(lambda signum, frame: caught.append(signum), _CHILD_SIGNALS):
        if hasattr(signal, "pthread_sigmask"):
            signal.pthread_sigmask(signal.SIG_UNBLOCK, _CHILD_SIGNALS)
        if watch_stdin:
            threading.Thread(target=_watch_stdin, args=(caught,), daemon=True).start()
        yield caught


def _watch_stdin(caught: list[int]) -> None:
    """Read standard input to its end: the process that started this one closed it, or is gone."""
    with contextlib.suppress(OSError):
        while os.read(0, 1 << 16):
            pass
    caught.append(signal.SIGTERM)


def main(argv: list[str] | None = None) -> int:
    """``python build_fmu.py [--out DIR] [--force]``.

    Exit codes: 0 built or up to date; 1 the build failed; 2 the folder cannot be
    written (or bad arguments); 128 + the signal when stopped (nothing half-written left).
    """
    parser = argparse.ArgumentParser(prog=_PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: build/fmu/)")
    parser.add_argument("--force", action="store_true", help="rebuild even if up to date")
    parser.add_argument("--src", type=Path, default=None, help="a copy of fmu_src to build from")
    parser.add_argument(
        "--watch-stdin", action="store_true", help="stop when standard input ends (how cosim run's build stops)"
    )
    args = parser.parse_args(argv)
    with _stop_requests(args.watch_stdin) as caught:
        try:
            place = _default_place() if args.out is None else _given_place(args.out)
            src = source_dir() if args.src is None else args.src
            before = {key for key, status in _statuses(place.path, src).items() if status.state != "ok"}
            paths = _build_fmus(place, src, args.force, lambda: bool(caught))
        except BuildInterrupted:
            return 128 + caught[0]
        except BuildError as err:
            print(f"{_ERROR_PREFIX}{err}", file=sys.stderr)
            return 2 if err.environment else 1
    for key, path in paths.items():
        state = "built" if args.force or key in before else "up to date"
        print(f"{path}  ({state})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
