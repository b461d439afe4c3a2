"""``cosim doctor``: what a C/C++ host needs to run the FMUs on this machine, and the checks that say so.

Nothing is mocked: a broken environment is a real one — a libpython path that
does not exist, an older Python's libpython where one is installed (pyenv's
shared builds here), a ``PATH`` whose first ``python3`` is another installation.
"""

from __future__ import annotations

import dataclasses
import glob
import io
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.doctor import MIN_PYTHON, check, compiler, fmu_imports, host_requirements, report

NEEDS_CC = pytest.mark.skipif(compiler() is None, reason="needs a C compiler (cc or gcc on PATH) for the real checks")


def _cosim(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True, timeout=600, env=env
    )


def _older_libpython() -> str | None:
    """A shared libpython of a Python older than 3.10 on this machine (pyenv's, Debian's), or None."""
    roots = [os.environ.get("PYENV_ROOT", os.path.expanduser("~/.pyenv")) + "/versions/*/lib", "/usr/lib/*-linux-gnu"]
    for root in roots:
        for path in sorted(glob.glob(f"{root}/libpython3.*.so.1.0")):
            match = re.search(r"libpython3\.(\d+)", path)
            if match and int(match[1]) in (8, 9):
                return path
    return None


@NEEDS_CC
def test_doctor_passes_here_and_prints_the_preload_that_exists(fmus: dict[str, Path]) -> None:
    proc = _cosim("doctor")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    checks = [line for line in lines if line.endswith(": ok") or ": FAILED: " in line]
    assert len(checks) >= 7  # Python, libpython, imports, embedded interpreter, two FMUs, the link flags
    assert all(line.endswith(": ok") for line in checks), proc.stdout
    # the last line is the command prefix to copy
    command = lines[-1].split()
    assert command[-1] == "./myhost"
    preload = next(word for word in command if word.startswith("LD_PRELOAD="))
    path = preload.removeprefix("LD_PRELOAD=")
    assert os.path.isfile(path)
    assert path == host_requirements(fmus).ld_preload
    assert re.fullmatch(r"libpython3\.\d+[a-z]*\.so(\.[0-9.]+)?", os.path.basename(path))
    for name in ("MKRobotPlant.fmu", "MKRobotController.fmu"):  # where the FMUs are
        assert any(line.strip().endswith(name) for line in lines)


def test_the_requirements_are_this_pythons(fmus: dict[str, Path]) -> None:
    req = host_requirements(fmus)
    assert req.version == tuple(sys.version_info[:3])
    assert req.base_prefix == sys.base_prefix
    assert req.libpython is not None
    assert os.path.realpath(req.libpython) in {os.path.realpath(p) for p in glob.glob(f"{req.libdir}/libpython*")}
    assert f"-l{req.library_name}" in req.link_flags
    assert req.library_name == f"python{sys.version_info.major}.{sys.version_info.minor}"
    assert "-Wl,--no-as-needed" in req.link_flags  # without it Debian's linker drops libpython (measured)


def test_the_fmus_import_only_the_standard_library_and_bundle_pythonfmu(fmus: dict[str, Path]) -> None:
    imports, bundled = fmu_imports(fmus)
    assert "math" in imports  # the model code
    assert "xml.etree.ElementTree" in imports  # pythonfmu's
    assert "pythonfmu" in bundled
    assert not [m for m in imports if m.split(".")[0] in bundled]  # what the FMUs ship is not asked of the host
    assert all(m.split(".")[0] in sys.stdlib_module_names for m in imports), imports


@NEEDS_CC
def test_a_libpython_that_does_not_exist_fails_with_exit_code_1(fmus: dict[str, Path], tmp_path: Path) -> None:
    missing = tmp_path / "lib" / "libpython3.11.so.1.0"  # a real path, with nothing there
    req = host_requirements(fmus, libpython=missing)
    out = io.StringIO()
    assert report(req, out) == 1
    lines = out.getvalue().splitlines()
    failed = [line for line in lines if ": FAILED: " in line]
    assert any(line.strip().startswith(f"shared libpython: {missing}: FAILED: no such file") for line in failed)
    assert lines[-2] == "run your host as (once the FAILED checks are fixed):"


def test_a_python_without_shared_libpython_is_told_what_to_do(fmus: dict[str, Path]) -> None:
    req = dataclasses.replace(host_requirements(fmus), libpython=None)  # as sysconfig says for --disable-shared
    checks = check(req)
    failed = [c for c in checks if not c.ok]
    assert len(failed) == 2  # the library, and the checks that need it
    assert failed[0].failure is not None
    assert "--enable-shared" in failed[0].failure


@NEEDS_CC
def test_the_cli_with_a_missing_libpython_is_bad_input(tmp_path: Path, fmus: dict[str, Path]) -> None:
    proc = _cosim("doctor", "--libpython", str(tmp_path / "libpython3.11.so.1.0"))
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.count("\n") == 1
    assert proc.stderr.startswith("cosim doctor: error: --libpython ")
    not_one = tmp_path / "libfoo.so"
    not_one.write_bytes(b"")
    proc = _cosim("doctor", "--libpython", str(not_one))
    assert proc.returncode == 2
    assert "is not named like a shared libpython" in proc.stderr
    assert proc.stderr.count("\n") == 1


@NEEDS_CC
def test_the_json_has_the_values_and_checks(fmus: dict[str, Path]) -> None:
    proc = _cosim("doctor", "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    values = json.loads(proc.stdout)
    req = host_requirements(fmus)
    assert values["ok"] is True
    assert values["ld_preload"] == req.ld_preload
    assert values["command_prefix"].endswith(f"LD_PRELOAD={req.ld_preload}")
    assert values["link_flags"] == req.link_flags
    assert all(c["ok"] for c in values["checks"])


@NEEDS_CC
def test_an_older_python_fails_at_instantiation(fmus: dict[str, Path]) -> None:
    """Python < 3.10: the binary loads, fmi2Instantiate imports the FMU code, which raises; doctor says so."""
    older = _older_libpython()
    if older is None:
        pytest.skip("needs a shared libpython of Python 3.8 or 3.9 (pyenv's shared builds) to run the FMUs in")
    req = host_requirements(fmus, libpython=older)
    assert req.version < MIN_PYTHON
    out = io.StringIO()
    assert report(req, out) == 1
    text = out.getvalue()
    assert f"Python {req.version[0]}.{req.version[1]} by its name: FAILED: the FMUs' code needs Python 3.10" in text
    # the real check: the C program instantiated the plant under that libpython and PythonFMU refused
    plant = next(line for line in text.splitlines() if line.strip().startswith("plant FMU instantiated"))
    assert "FAILED: exit code 7" in plant  # the check program's code for fmi2Instantiate returning NULL
    assert "TypeError" in plant  # PEP 604 (3.9) or PEP 585 (3.8) at import: the reason PythonFMU logged


@NEEDS_CC
def test_another_python3_first_on_path_makes_pythonhome_needed(fmus: dict[str, Path]) -> None:
    """An embedded interpreter takes its standard library from the python3 on PATH: doctor sees it and pins it."""
    other = shutil.which("python3", path="/usr/bin")
    if other is None or os.path.realpath(sys.base_prefix) == os.path.realpath("/usr"):
        pytest.skip("needs a /usr/bin/python3 of another installation than this Python's")
    req = host_requirements(fmus)
    checks = check(req, environ={"PATH": "/usr/bin:/bin"})
    assert all(c.ok for c in checks), [c.line() for c in checks if not c.ok]
    embedded = next(c for c in checks if c.what.startswith("embedded interpreter"))
    assert "alone it took the standard library of /usr" in embedded.what
    assert embedded.sets == (("PYTHONHOME", req.base_prefix),)
    out = io.StringIO()
    assert report(req, out, environ={"PATH": "/usr/bin:/bin"}) == 0
    assert (
        out.getvalue().splitlines()[-1].strip() == f"PYTHONHOME={req.base_prefix} LD_PRELOAD={req.ld_preload} ./myhost"
    )


@NEEDS_CC
def test_an_import_outside_the_standard_library_needs_pythonpath(
    fmus: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """FMU code that imported a package of this Python's path: the embedded interpreter misses it until told."""
    package = tmp_path / "mk_doctor_extra"
    package.mkdir()
    (package / "__init__.py").write_text("VALUE = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))  # found by this Python, as a venv's package is
    req = host_requirements(fmus)
    req = dataclasses.replace(req, imports=(*req.imports, "mk_doctor_extra"))
    checks = check(req)
    assert (
        checks[2].line().startswith("modules the FMU code imports from outside the standard library: mk_doctor_extra")
    )
    embedded = next(c for c in checks if c.what.startswith("embedded interpreter"))
    assert embedded.failure is not None
    assert "1 of the FMUs' imports fail, first mk_doctor_extra: ModuleNotFoundError" in embedded.failure
    assert embedded.failure.endswith(f"set PYTHONPATH={tmp_path} (where this Python finds it)")
    # the advice works
    told = check(req, environ={**os.environ, "PYTHONPATH": str(tmp_path)})
    assert all(c.ok for c in told), [c.line() for c in told if not c.ok]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (a stdout that is always full)")
def test_a_full_stdout_is_one_line_on_stderr(fmus: dict[str, Path]) -> None:
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [sys.executable, "-m", "cosim.cli", "doctor"], stdout=full, stderr=subprocess.PIPE, text=True, timeout=600
        )
    assert proc.returncode == 1
    assert proc.stderr.startswith("cosim doctor: error: cannot write the report: ")
    assert proc.stderr.count("\n") == 1
