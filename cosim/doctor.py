"""``cosim doctor``: what a non-Python host (a C/C++ master) needs on this machine to run the MK FMUs, checked.

The FMUs carry Python source and PythonFMU 0.7.0's binary, which leaves
Python's C API unresolved (``nm -D``: ``Py_Initialize``, ``_Py_NoneStruct``, ...)
and starts an interpreter inside the host process (``Py_Initialize`` when none
runs).  A host that is not Python must therefore put a shared libpython into the
process (``LD_PRELOAD`` or linking with ``-lpython3.X``), of a Python that can
run the FMUs' code:

* **3.10 or later.**  PythonFMU's ``fmi2Instantiate`` imports the FMU's entry
  module with ``PyImport_ImportModule`` (``findClass`` in ``PySlaveInstance.cpp``)
  and returns NULL when that raises; the binary itself loads into every
  libpython tried here, 3.6 to 3.13.  The code it imports needs 3.10: measured
  with pyenv's shared builds (``cosim doctor --libpython``), 3.10, 3.11, 3.12 and
  3.13 instantiate both FMUs; 3.9 fails with ``TypeError: unsupported operand
  type(s) for |`` (``float | int`` evaluated at import, PEP 604), 3.8 with
  ``'type' object is not subscriptable`` (PEP 585), 3.7 in the bundled
  pythonfmu (``typing.Literal``), 3.6 with a ``SyntaxError`` (``from __future__
  import annotations``).  The reason is logged only to a host that instantiates
  with ``loggingOn``.
* **Its standard library.**  An embedded interpreter finds its prefix from the
  ``python3`` first on ``PATH``, then its build prefix: measured, pyenv's
  libpython 3.11.7 took Debian's ``/usr/lib/python3.11`` (3.11.2) when
  ``/usr/bin`` came first on ``PATH``.  ``PYTHONHOME`` pins it.
* **The packages the FMU code imports.**  Only the standard library: the
  model code and PythonFMU's Python part are bundled in each FMU's
  ``resources/`` (which PythonFMU puts first on ``sys.path``), so no
  ``PYTHONPATH`` and no virtual environment are needed; an embedded interpreter
  does not see a venv's site-packages unless told.

:func:`host_requirements` gives the values (the tests use them);
:func:`check` checks each, really where it is cheap: a 60-line C program,
compiled with the machine's compiler against the FMI headers FMPy ships, runs
the embedded interpreter under the reported ``LD_PRELOAD`` and instantiates
each FMU.  :func:`report` prints them; ``cosim doctor`` exits 0 when every
check passes, 1 when one fails.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import io
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from .errors import ConfigError

__all__ = [
    "MIN_PYTHON",
    "Check",
    "HostRequirements",
    "check",
    "fmi_headers",
    "fmu_imports",
    "host_requirements",
    "main",
    "report",
]

#: Oldest Python the FMUs' code runs in (see the module's docstring for what fails before).
MIN_PYTHON = (3, 10)

#: Seconds a check program may take (measured: instantiating the plant ~0.1 s, compiling ~0.2 s).
_TIMEOUT = 60.0

#: The check program: ``check CODE`` runs Python ``CODE`` in an embedded interpreter (the
#: libpython that LD_PRELOAD put into the process, found with dlsym); ``check BINARY GUID URI``
#: instantiates and frees an FMU as a C host does, releasing PythonFMU's state before dlclose.
_CHECK_C = r"""
#define _GNU_SOURCE /* RTLD_DEFAULT in glibc before 2.34 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env;
    fprintf(stderr, "%s [%s] status %d: %s\n", name, category ? category : "", (int)status, message);
}

int main(int argc, char **argv) {
    if (argc == 2) {
        void (*init)(void) = (void (*)(void))dlsym(RTLD_DEFAULT, "Py_Initialize");
        int (*run)(const char *) = (int (*)(const char *))dlsym(RTLD_DEFAULT, "PyRun_SimpleString");
        int (*fin)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_FinalizeEx");
        if (!init || !run || !fin) {
            fprintf(stderr, "no libpython in the process (Py_Initialize not found)\n");
            return 3;
        }
        init();
        int failed = run(argv[1]);
        fin();
        return failed ? 4 : 0;
    }
    if (argc != 4) {
        fprintf(stderr, "usage: %s PYTHON-CODE | %s BINARY GUID RESOURCE-URI\n", argv[0], argv[0]);
        return 2;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 5;
    }
    fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *)dlsym(lib, "fmi2Instantiate");
    fmi2FreeInstanceTYPE *free_instance = (fmi2FreeInstanceTYPE *)dlsym(lib, "fmi2FreeInstance");
    void (*finalize)(void) = (void (*)(void))dlsym(lib, "finalizePythonInterpreter");
    if (!instantiate || !free_instance) {
        fprintf(stderr, "dlsym: %s\n", dlerror());
        return 6;
    }
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("check", fmi2CoSimulation, argv[2], argv[3], &callbacks, fmi2False, fmi2True);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate returned NULL\n");
        return 7;
    }
    free_instance(c);
    if (finalize) finalize();
    dlclose(lib);
    return 0;
}
"""

#: Run in the embedded interpreter: its version and prefix, and which of the modules in argv fail to import.
_PROBE = """\
import importlib, json, sys
failed = {}
for name in %s:
    try:
        importlib.import_module(name)
    except Exception as err:
        failed[name] = f"{type(err).__name__}: {err}"
print(json.dumps({"version": list(sys.version_info[:3]), "prefix": sys.prefix, "failed": failed}))
"""


@dataclass(frozen=True)
class HostRequirements:
    """What a host that is not Python needs to run the FMUs in this interpreter's Python.

    Attributes
    ----------
    executable : str
        The interpreter running this (``sys.executable``).
    version : tuple of int
        The libpython's version: this interpreter's (major, minor, micro); of a
        libpython given to :func:`host_requirements`, (major, minor) from its name.
    base_prefix : str
        The libpython's installation, what ``PYTHONHOME`` pins: this interpreter's
        ``sys.base_prefix`` (a venv's Python, not the venv); of a given libpython, the
        folder above it with ``lib/python3.X/os.py`` ('' if there is none).
    libdir : str
        The folder of the shared libpython (this Python's ``sysconfig`` ``LIBDIR`` if it has none).
    libpython : str or None
        Full path of the shared libpython (this Python's: ``LIBDIR`` + ``INSTSONAME``),
        None when this Python has none (built without ``--enable-shared``).
    library_name : str
        For the link flag: ``python3.11`` in ``-lpython3.11``.
    on_loader_path : bool
        Whether the dynamic loader finds ``libpython`` by name without ``-Wl,-rpath``
        (its folder is on ``LD_LIBRARY_PATH`` or holds the copy ``ldconfig`` knows).
    fmus : dict
        Component name to its ``.fmu``.
    imports : tuple of str
        The modules the FMUs' code imports from outside the FMU (what is not bundled in ``resources/``).
    bundled : tuple of str
        The top-level modules and packages the FMUs bundle (pythonfmu, the model code).
    given : bool
        Whether the libpython was given (``cosim doctor --libpython``) rather than this Python's.
    """

    executable: str
    version: tuple[int, ...]
    base_prefix: str
    libdir: str
    libpython: str | None
    library_name: str
    on_loader_path: bool
    fmus: Mapping[str, Path] = field(default_factory=dict)
    imports: tuple[str, ...] = ()
    bundled: tuple[str, ...] = ()
    given: bool = False

    @property
    def ld_preload(self) -> str:
        """The ``LD_PRELOAD`` value: the shared libpython's full path ('' if there is none)."""
        return self.libpython or ""

    @property
    def link_flags(self) -> str:
        """The alternative to ``LD_PRELOAD``: link the host with libpython (``-Wl,-rpath`` where needed).

        ``-Wl,--no-as-needed``: a host calls no Python function itself, and a linker
        that defaults to ``--as-needed`` (Debian's, Ubuntu's gcc) drops the library
        then; measured here, the FMU's ``dlopen`` failed with ``undefined symbol:
        _Py_NoneStruct`` without it.
        """
        flags = f"-L{self.libdir} -Wl,--no-as-needed -l{self.library_name}"
        return flags if self.on_loader_path else f"{flags} -Wl,-rpath,{self.libdir}"


@dataclass(frozen=True)
class Check:
    """One checked requirement: ``what`` was looked at, and ``failure``: None (ok), or why it fails and what to do."""

    what: str
    failure: str | None = None
    #: Environment variables the host needs that this check found (PYTHONHOME), as ``(name, value)``.
    sets: tuple[tuple[str, str], ...] = ()

    @property
    def ok(self) -> bool:
        return self.failure is None

    def line(self) -> str:
        """``what: ok`` or ``what: FAILED: why, and what to do``."""
        return f"{self.what}: ok" if self.failure is None else f"{self.what}: FAILED: {self.failure}"


def _find_libpython(libdir: str) -> str | None:
    """The shared libpython of this interpreter: ``LIBDIR/INSTSONAME`` (or under ``LIBDIR/MULTIARCH``)."""
    names = [sysconfig.get_config_var(v) for v in ("INSTSONAME", "LDLIBRARY")]
    folders = [Path(libdir)]
    multiarch = sysconfig.get_config_var("MULTIARCH")
    if multiarch:
        folders.append(Path(libdir) / multiarch)
    for name in names:
        if isinstance(name, str) and ".so" in name:
            for folder in folders:
                if (folder / name).is_file():
                    return str(folder / name)
    return None


#: ELF identification: ``e_ident[EI_CLASS]`` (1: 32-bit, 2: 64-bit) and ``e_type`` ET_DYN (a shared object).
_ELF_BITS = {1: 32, 2: 64}
_ET_DYN = 3


def _elf(path: str) -> tuple[int, int, int] | None:
    """The ELF class, type and machine of the file ``path``, or None if it is no ELF file."""
    try:
        with open(path, "rb") as f:
            head = f.read(20)
    except OSError:
        return None
    if len(head) < 20 or head[:4] != b"\x7fELF" or head[4] not in _ELF_BITS or head[5] not in (1, 2):
        return None
    order = "little" if head[5] == 1 else "big"
    return head[4], int.from_bytes(head[16:18], order), int.from_bytes(head[18:20], order)  # type: ignore[arg-type]


def _not_loadable(libpython: str) -> str | None:
    """Why a host on this machine cannot load ``libpython`` (None: it is an ELF shared object like this Python's).

    Compared with this interpreter's own executable: the same ELF class (32/64-bit) and machine.
    """
    found, mine = _elf(libpython), _elf(os.path.realpath(sys.executable))
    if found is None:
        return "not an ELF shared library; give the path of a libpython3.X.so.1.0 (cosim doctor prints its own)"
    elf_class, kind, machine = found
    if kind != _ET_DYN:
        return f"not a shared library (ELF type {kind}); give the path of a libpython3.X.so.1.0"
    if mine is not None and elf_class != mine[0]:
        return (
            f"a {_ELF_BITS[elf_class]}-bit library; this machine's Python is {_ELF_BITS[mine[0]]}-bit, and so are "
            "the FMUs' binaries: a host here cannot load it"
        )
    if mine is not None and machine != mine[2]:
        return f"for another machine (ELF machine {machine}, this one's is {mine[2]}): a host here cannot load it"
    return None


def _on_loader_path(libpython: str | None) -> bool:
    """Whether ``-lpython3.X`` alone finds ``libpython`` at run time (no ``-Wl,-rpath``)."""
    if libpython is None:
        return False
    folder = os.path.realpath(os.path.dirname(libpython))
    for entry in os.environ.get("LD_LIBRARY_PATH", "").split(":"):
        if entry and os.path.realpath(entry) == folder:
            return True
    ldconfig = shutil.which("ldconfig") or ("/sbin/ldconfig" if os.path.exists("/sbin/ldconfig") else None)
    if ldconfig is None:
        return False
    try:
        listing = subprocess.run([ldconfig, "-p"], capture_output=True, text=True, timeout=_TIMEOUT).stdout
    except (OSError, subprocess.SubprocessError):
        return False
    name = os.path.basename(libpython)
    for line in listing.splitlines():
        # "	libpython3.11.so.1.0 (libc6,x86-64) => /lib/x86_64-linux-gnu/libpython3.11.so.1.0"
        if line.strip().startswith(name + " ") and "=>" in line:
            known = line.split("=>", 1)[1].strip()
            if os.path.realpath(known) == os.path.realpath(libpython):
                return True
    return False


def fmu_imports(fmus: Mapping[str, Path]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The modules the FMUs' Python code imports from outside the FMUs, and what they bundle.

    Reads every ``resources/**.py`` of each FMU (with ``ast``, nothing is run): the
    absolute imports, minus the top-level names the FMUs ship themselves.  Returns
    ``(imports, bundled)``, both sorted.
    """
    imported: set[str] = set()
    bundled: set[str] = set()
    for path in fmus.values():
        with zipfile.ZipFile(path) as archive:
            for name in archive.namelist():
                parts = name.split("/")
                if parts[0] != "resources" or len(parts) < 2 or not name.endswith(".py"):
                    continue
                bundled.add(parts[1].removesuffix(".py"))
                tree = ast.parse(archive.read(name), filename=name)
                for node in ast.walk(tree):
                    if isinstance(node, ast.Import):
                        imported.update(alias.name for alias in node.names)
                    elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                        imported.add(node.module)
    outside = {m for m in imported if m.split(".")[0] not in bundled and m != "__future__"}
    return tuple(sorted(outside)), tuple(sorted(bundled))


def host_requirements(
    fmus: Mapping[str, Path] | None = None, libpython: str | os.PathLike[str] | None = None
) -> HostRequirements:
    """What a C/C++ host on this machine needs to run ``fmus`` (default: this installation's, built if needed).

    Parameters
    ----------
    fmus : mapping, optional
        Component name to its ``.fmu``.
    libpython : path, optional
        A shared libpython to check instead of this Python's (one a host already
        uses); its version comes from its name (``libpython3.9.so.1.0``), and it
        need not exist (:func:`check` then says so).

    Raises
    ------
    ConfigError
        ``libpython`` is not named like a libpython (``libpython3.X.so...``).
    cosim.build.BuildError
        The FMUs had to be built and could not be.
    """
    if fmus is None:
        from .build import ensure_fmus

        fmus = ensure_fmus()
    imports, bundled = fmu_imports(fmus)
    if libpython is None:
        libdir = str(sysconfig.get_config_var("LIBDIR") or "")
        found = _find_libpython(libdir)
        version: tuple[int, ...] = tuple(sys.version_info[:3])
        base_prefix, name = sys.base_prefix, f"python{sys.version_info.major}.{sys.version_info.minor}"
    else:
        found = os.path.abspath(os.fspath(libpython))
        match = re.fullmatch(r"lib(python(\d+)\.(\d+)[a-z]*)\.so(\.[0-9.]+)?", os.path.basename(found))
        if match is None:
            reason = "is not named like a shared libpython (libpython3.X.so, libpython3.X.so.1.0)"
            raise ConfigError(f"libpython {found!r} {reason}", parameter="libpython", value=found, reason=reason)
        name, version = match[1], (int(match[2]), int(match[3]))
        base_prefix = _installation(found, f"python{version[0]}.{version[1]}")
    return HostRequirements(
        executable=sys.executable,
        version=version,
        base_prefix=base_prefix,
        libdir=libdir if found is None else os.path.dirname(found),
        libpython=found,
        library_name=name,
        on_loader_path=_on_loader_path(found),
        fmus=dict(fmus),
        imports=imports,
        bundled=bundled,
        given=libpython is not None,
    )


def _installation(libpython: str, stdlib: str) -> str:
    """The folder above ``libpython`` whose ``lib/<stdlib>/os.py`` exists (its PYTHONHOME), or ''."""
    folder = Path(libpython).parent
    for candidate in (folder, *folder.parents):
        if (candidate / "lib" / stdlib / "os.py").is_file():
            return str(candidate)
    return ""


def fmi_headers() -> Path:
    """The folder of the FMI headers FMPy ships (``fmpy/c-code``: ``fmi2Functions.h`` and its includes)."""
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


def compiler() -> str | None:
    """The machine's C compiler (``cc``, else ``gcc``), or None."""
    return shutil.which("cc") or shutil.which("gcc")


def _version(version: Sequence[int]) -> str:
    return ".".join(str(v) for v in version)


def _too_old(version: Sequence[int]) -> str | None:
    """Why Python ``version`` cannot run the FMUs (None: it can); see the module's docstring."""
    if tuple(version[:2]) >= MIN_PYTHON:
        return None
    need = _version(MIN_PYTHON)
    return (
        f"the FMUs' code needs Python {need} or later: PythonFMU's fmi2Instantiate imports it and returns NULL "
        "(3.9: float | int at import, 3.8: list[...], 3.7: typing.Literal in pythonfmu, 3.6: a SyntaxError); "
        f"use the libpython of a Python >= {need} (cosim doctor run by it prints the path)"
    )


def _found_in(module: str) -> str | None:
    """The ``sys.path`` entry this interpreter imports ``module`` from, or None."""
    import importlib.util

    try:
        spec = importlib.util.find_spec(module.split(".")[0])
    except (ImportError, ValueError):
        return None
    origin = None if spec is None else spec.origin
    if origin is None:
        return None
    for entry in sys.path:
        if entry and os.path.realpath(origin).startswith(os.path.realpath(entry) + os.sep):
            return entry
    return None


def _same(a: str, b: str) -> bool:
    """Whether paths ``a`` and ``b`` name the same folder."""
    return os.path.realpath(a) == os.path.realpath(b)


def _last_lines(text: str, n: int = 2) -> str:
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    return " / ".join(lines[-n:]) if lines else "no message"


def _run(args: Sequence[str], env: Mapping[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(args), env=dict(env), capture_output=True, text=True, timeout=_TIMEOUT)


@dataclass(frozen=True)
class _Embedded:
    """What the embedded interpreter reported: its version, ``sys.prefix`` and the imports that failed (with why)."""

    version: tuple[int, ...]
    prefix: str
    failed: dict[str, str]


def _probe(program: Path, req: HostRequirements, env: Mapping[str, str]) -> _Embedded | str:
    """The embedded interpreter's version, prefix and failed imports, or why it could not run."""
    try:
        done = _run([str(program), _PROBE % (list(req.imports),)], env)
    except (OSError, subprocess.SubprocessError) as err:
        return f"the check program did not run: {err}"
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or not lines:
        return f"exit code {done.returncode}: {_last_lines(done.stderr)}"
    try:
        found = json.loads(lines[-1])
        return _Embedded(tuple(found["version"]), str(found["prefix"]), dict(found["failed"]))
    except (ValueError, TypeError, KeyError):
        return f"unexpected output {lines[-1]!r:.120}"


def _instantiate(program: Path, fmu: Path, env: Mapping[str, str], scratch: Path) -> str | None:
    """Instantiate and free ``fmu`` with the check program under ``env``; None, or why it failed."""
    from fmpy import extract, read_model_description

    try:
        folder = Path(extract(str(fmu), unzipdir=str(scratch / fmu.stem)))
    except OSError as err:  # a full temporary folder
        return f"cannot extract {fmu.name} into {scratch}: {err.strerror or err}"
    description = read_model_description(str(folder))
    model = description.coSimulation.modelIdentifier if description.coSimulation else fmu.stem
    binary = folder / "binaries" / "linux64" / f"{model}.so"
    try:
        done = _run([str(program), str(binary), description.guid, (folder / "resources").as_uri()], env)
    except (OSError, subprocess.SubprocessError) as err:
        return f"the check program did not run: {err}"
    if done.returncode == 0:
        return None
    # what the FMU logged comes before the program's own last line (an interpreter may print more at exit)
    text = done.stderr.partition("fmi2Instantiate returned NULL")[0] or done.stderr
    return f"exit code {done.returncode}: {_last_lines(text)}"


def check(req: HostRequirements, environ: Mapping[str, str] | None = None) -> list[Check]:
    """Check each requirement of ``req``; the real checks run in ``environ`` (default: this one) + LD_PRELOAD.

    The checks: this Python's version; the shared libpython exists; the FMUs
    import only modules outside them that are the standard library; and, with a C
    compiler, a compiled check program under the reported ``LD_PRELOAD``: the
    embedded interpreter is this Python (version and prefix, else ``PYTHONHOME``
    is needed), imports those modules, and instantiates each FMU.
    """
    environ = dict(os.environ if environ is None else environ)
    checks = []
    if req.given:
        python = f"Python the FMUs run in: the libpython given, Python {_version(req.version)} by its name"
    else:
        python = f"Python the FMUs run in: {req.executable} ({_version(req.version)})"
        if req.base_prefix != os.path.dirname(os.path.dirname(req.executable)):
            python += f", installed in {req.base_prefix}"
    checks.append(Check(python, _too_old(req.version)))
    lib_what = f"shared libpython: {req.libpython or '(none)'}"
    if req.libpython is None:
        checks.append(
            Check(
                lib_what,
                f"this Python has no shared libpython in {req.libdir or 'its LIBDIR'} (built without "
                "--enable-shared): install one built with it (pyenv: PYTHON_CONFIGURE_OPTS=--enable-shared "
                "pyenv install ...; Debian: apt-get install libpython3.X) and run cosim doctor with it",
            )
        )
    elif not os.path.isfile(req.libpython):
        checks.append(
            Check(
                lib_what, "no such file: give the path of an existing libpython3.X.so.1.0 (cosim doctor prints its own)"
            )
        )
    else:
        checks.append(Check(lib_what, _not_loadable(req.libpython)))
    loadable = checks[-1].ok
    stdlib = set(getattr(sys, "stdlib_module_names", ()))
    foreign = [m for m in req.imports if m.split(".")[0] not in stdlib]
    imports_what = (
        f"modules the FMU code imports: {len(req.imports)}, all from the standard library "
        f"(pythonfmu and the model code are bundled in resources/: {len(req.bundled)} packages and modules)"
    )
    if foreign:  # whether the embedded interpreter finds them is checked below
        imports_what = f"modules the FMU code imports from outside the standard library: {', '.join(foreign)}"
    checks.append(Check(imports_what))
    if req.libpython is None or not os.path.isfile(req.libpython):
        checks.append(Check("embedded interpreter and FMU instantiation", "not checked: no shared libpython"))
        return checks
    if not loadable:
        checks.append(Check("embedded interpreter and FMU instantiation", "not checked: the libpython is unusable"))
        return checks
    cc = compiler()
    if cc is None:
        checks.append(
            Check(
                "embedded interpreter and FMU instantiation",
                "not checked: no C compiler (cc, gcc) on PATH to build the check program; apt-get install gcc",
            )
        )
        return checks
    try:
        with tempfile.TemporaryDirectory(prefix="cosim-doctor-") as tmp:
            checks.extend(_compiled_checks(req, environ, cc, Path(tmp)))
    except OSError as err:  # no temporary folder can be made
        what = "embedded interpreter and FMU instantiation"
        checks.append(Check(what, f"not checked: no temporary folder for the check program: {err.strerror or err}"))
    return checks


def _compiled_checks(req: HostRequirements, environ: dict[str, str], cc: str, scratch: Path) -> list[Check]:
    """The checks that run the compiled check program (see :func:`check`)."""
    source, program = scratch / "check.c", scratch / "check"
    try:
        source.write_text(_CHECK_C)
    except OSError as err:  # a full temporary folder
        return [Check(f"writing the check program into {scratch}", err.strerror or str(err))]
    try:
        built = _run([cc, "-O1", "-I", str(fmi_headers()), str(source), "-o", str(program), "-ldl"], environ)
    except (OSError, subprocess.SubprocessError) as err:
        return [Check(f"compiling the check program with {cc}", str(err))]
    if built.returncode != 0:
        return [Check(f"compiling the check program with {cc}", _last_lines(built.stderr))]
    checks = []
    env = {**environ, "LD_PRELOAD": req.ld_preload}
    what = "embedded interpreter under LD_PRELOAD, in this environment"
    found = _probe(program, req, env)
    sets: tuple[tuple[str, str], ...] = ()
    if isinstance(found, _Embedded) and req.base_prefix and not _same(found.prefix, req.base_prefix):
        what += f" (alone it took the standard library of {found.prefix}: PYTHONHOME={req.base_prefix} is needed)"
        sets = (("PYTHONHOME", req.base_prefix),)
        env["PYTHONHOME"] = req.base_prefix
        found = _probe(program, req, env)
    if isinstance(found, str):
        checks.append(Check(what, found))
        return checks
    what += f": Python {_version(found.version)}, prefix {found.prefix}"
    if found.version[: len(req.version)] != tuple(req.version):
        checks.append(Check(what, f"not the Python {_version(req.version)} expected: preload {req.libpython}"))
    elif _too_old(found.version) is not None:
        checks.append(Check(what, f"Python {_version(found.version)} cannot run the FMUs' code (see above)"))
    elif req.base_prefix and not _same(found.prefix, req.base_prefix):
        checks.append(Check(what, f"its standard library is not {req.base_prefix}'s: set PYTHONHOME"))
    elif found.failed:
        name, why = next(iter(found.failed.items()))
        where = _found_in(name)
        advice = f"set PYTHONPATH={where} (where this Python finds it)" if where else "install it for that Python"
        checks.append(Check(what, f"{len(found.failed)} of the FMUs' imports fail, first {name}: {why}; {advice}"))
    else:
        checks.append(Check(what + f", imports all {len(req.imports)} modules", sets=sets))
    for name, fmu in req.fmus.items():
        failure = _instantiate(program, fmu, env, scratch / "preload")
        if failure is not None:
            failure += "; check the LD_PRELOAD path and the Python version above"
        checks.append(Check(f"{name} FMU instantiated and freed by a C program under LD_PRELOAD", failure))
    # the alternative: the same program linked with libpython, run without LD_PRELOAD
    linked = scratch / "check-linked"
    what = f"the check program linked with {req.link_flags} (no LD_PRELOAD) instantiates the plant"
    command = [cc, "-O1", "-I", str(fmi_headers()), str(source), "-o", str(linked), *req.link_flags.split(), "-ldl"]
    try:
        built = _run(command, environ)
    except (OSError, subprocess.SubprocessError) as err:
        checks.append(Check(what, str(err)))
        return checks
    if built.returncode != 0:
        checks.append(Check(what, f"linking failed: {_last_lines(built.stderr)}"))
        return checks
    plain = {k: v for k, v in env.items() if k != "LD_PRELOAD"}
    plant = req.fmus.get("plant") or next(iter(req.fmus.values()), None)
    if plant is not None:
        checks.append(Check(what, _instantiate(linked, plant, plain, scratch / "linked")))
    return checks


def command_prefix(req: HostRequirements, checks: Sequence[Check]) -> str:
    """What goes before the host's command: ``LD_PRELOAD=...``, after what the checks found needed (PYTHONHOME)."""
    needed = [f"{name}={shlex.quote(value)}" for c in checks for name, value in c.sets]
    return " ".join([*needed, f"LD_PRELOAD={shlex.quote(req.ld_preload)}"])


def report(
    req: HostRequirements,
    out: TextIO | None = None,
    environ: Mapping[str, str] | None = None,
    *,
    as_json: bool = False,
) -> int:
    """Check ``req`` (:func:`check`) and print it all on ``out`` (default stdout); 0 if every check passed, else 1.

    The text ends with the command prefix to copy (``LD_PRELOAD=... ./myhost``);
    ``as_json`` prints one JSON object instead: the values, the checks and the prefix.
    """
    out = sys.stdout if out is None else out
    checks = check(req, environ)
    ok = all(c.ok for c in checks)
    prefix = command_prefix(req, checks)
    if as_json:
        values = {
            "ok": ok,
            "python": {"executable": req.executable, "version": _version(req.version), "home": req.base_prefix},
            "libpython": req.libpython,
            "ld_preload": req.ld_preload,
            "link_flags": req.link_flags,
            "command_prefix": prefix,
            "fmus": {name: str(path) for name, path in req.fmus.items()},
            "imports": list(req.imports),
            "bundled": list(req.bundled),
            "checks": [{"what": c.what, "ok": c.ok, "failure": c.failure} for c in checks],
        }
        print(json.dumps(values, indent=2), file=out)
        return 0 if ok else 1
    print("FMUs:", file=out)
    for name, path in req.fmus.items():
        print(f"  {name}: {path}", file=out)
    print("checks:", file=out)
    for c in checks:
        print(f"  {c.line()}", file=out)
    if not prefix.startswith("PYTHONHOME=") and req.base_prefix:
        print(
            f"PYTHONHOME: not needed here; set it to {req.base_prefix} if the host has another python3 on PATH",
            file=out,
        )
    print(f"or link the host with: {req.link_flags}", file=out)
    print("run your host as:" if ok else "run your host as (once the FAILED checks are fixed):", file=out)
    print(f"  {prefix} ./myhost", file=out)
    return 0 if ok else 1


def main(options: argparse.Namespace | None = None) -> int:
    """``cosim doctor [--libpython PATH] [--json]``: 0 every check passed, 1 one failed, 2 bad input.

    ``options`` are the parsed command-line options (``libpython``, ``json``); None: the defaults.
    """
    from .build import BuildError

    libpython = getattr(options, "libpython", None)
    as_json = bool(getattr(options, "json", False))
    if libpython is not None and not os.path.isfile(libpython):
        print(f"cosim doctor: error: --libpython {libpython!r} is not a file", file=sys.stderr)
        return 2
    try:
        req = host_requirements(libpython=libpython)
    except ConfigError as err:
        print(f"cosim doctor: error: --libpython {err.value!r} {err.reason}", file=sys.stderr)
        return 2
    except BuildError as err:
        print(f"FMUs: FAILED: they could not be built: {err}", file=sys.stdout)
        return 1
    text = io.StringIO()
    code = report(req, text, as_json=as_json)
    if sys.stdout is None:  # the process started with descriptor 1 closed
        print("cosim doctor: error: cannot write the report: stdout is closed", file=sys.stderr)
        return 1
    try:
        sys.stdout.write(text.getvalue())
        sys.stdout.flush()
    except (OSError, ValueError) as err:  # a full disk, a closed pipe: say so once, and not again at exit
        with contextlib.suppress(OSError, ValueError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        print(f"cosim doctor: error: cannot write the report: {err}", file=sys.stderr)
        return 1
    return code
