"""Tier (c): the FMU build as a user meets it: damaged FMUs, signals during the build, the cache folder.

Everything here is real: pythonfmu builds (in a subprocess, as ``cosim run``
does), zip archives damaged byte by byte, signals sent to real processes.  An
"installed" copy (``_installed``) is what ``pip install .`` puts into
site-packages, the packages ``cosim`` and ``fmu_src`` without ``pyproject.toml``
next to them, so its FMUs go to the user's cache folder instead of the checkout.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

from cosim.build import FMUS, ensure_fmus, source_digest, source_dir

PLANT = FMUS["plant"]
STEM = PLANT.stem(source_digest())
ENV_VARS = ("HOME", "XDG_CACHE_HOME", "MK_COSIM_FMU_DIR", "TMPDIR", "PYTHONPATH")
T = TypeVar("T")
needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds processes in /proc (Linux)")


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with both FMUs, built once for this module; tests damage copies of it."""
    out = tmp_path_factory.mktemp("built") / "fmu"
    ensure_fmus(out)
    return out


def _copy(built: Path, tmp_path: Path) -> Path:
    fmus = tmp_path / "fmu"
    shutil.copytree(built, fmus)
    return fmus


def _intact(fmu: Path, identifier: str) -> None:
    """Checked independently of cosim.build: every CRC, the binary, the model identifier."""
    with zipfile.ZipFile(fmu) as zf:
        assert zf.testzip() is None
        names = zf.namelist()
        root = ET.fromstring(zf.read("modelDescription.xml"))
    assert f"binaries/linux64/{identifier}.so" in names
    cs = root.find("CoSimulation")
    assert cs is not None
    assert cs.get("modelIdentifier") == identifier


# --- ways to damage an FMU -------------------------------------------------------------------


def _flip(member: str) -> Callable[[Path], None]:
    """Invert one byte in the middle of ``member``'s compressed data (pythonfmu stores: raw bytes)."""

    def damage(fmu: Path) -> None:
        with zipfile.ZipFile(fmu) as zf:
            info = zf.getinfo(member)
        data = bytearray(fmu.read_bytes())
        header = info.header_offset
        assert data[header : header + 4] == b"PK\x03\x04"
        start = header + 30 + int.from_bytes(data[header + 26 : header + 28], "little")
        start += int.from_bytes(data[header + 28 : header + 30], "little")
        data[start + info.compress_size // 2] ^= 0xFF
        fmu.write_bytes(bytes(data))

    return damage


def _without(member: str) -> Callable[[Path], None]:
    def damage(fmu: Path) -> None:
        with zipfile.ZipFile(fmu) as zf:
            kept = [(info, zf.read(info)) for info in zf.infolist() if info.filename != member]
        assert len(kept) == len(zipfile.ZipFile(fmu).namelist()) - 1
        with zipfile.ZipFile(fmu, "w") as zf:
            for info, data in kept:
                zf.writestr(info, data)

    return damage


def _truncate(fmu: Path) -> None:
    data = fmu.read_bytes()
    fmu.write_bytes(data[: len(data) // 2])


def _empty(fmu: Path) -> None:
    fmu.write_bytes(b"")


def _folder(fmu: Path) -> None:
    with zipfile.ZipFile(fmu) as zf:
        md = zf.read("modelDescription.xml")
    fmu.unlink()
    fmu.mkdir()
    (fmu / "modelDescription.xml").write_bytes(md)


def _other_model(fmu: Path) -> None:
    shutil.copyfile(fmu.with_name(FMUS["controller"].filename), fmu)


DAMAGES = {
    "bad CRC in the linux binary": (
        _flip("binaries/linux64/MKRobotPlant.so"),
        "bad CRC in binaries/linux64/MKRobotPlant.so",
    ),
    "bad CRC in the windows binary": (
        _flip("binaries/win64/MKRobotPlant.dll"),
        "bad CRC in binaries/win64/MKRobotPlant.dll",
    ),
    "bad CRC in the model code": (
        _flip(f"resources/{STEM}_pkg/mk_model.py"),
        f"bad CRC in resources/{STEM}_pkg/mk_model.py",
    ),
    "bad CRC in modelDescription.xml": (_flip("modelDescription.xml"), "bad CRC in modelDescription.xml"),
    "truncated": (_truncate, "not a zip archive"),
    "empty": (_empty, "not a zip archive"),
    "binary missing": (_without("binaries/linux64/MKRobotPlant.so"), "binaries/linux64/MKRobotPlant.so is missing"),
    "modelDescription.xml missing": (_without("modelDescription.xml"), "modelDescription.xml is missing"),
    "model code missing": (
        _without(f"resources/{STEM}_pkg/mk_model.py"),
        f"resources/{STEM}_pkg/mk_model.py is missing",
    ),
    "slavemodule.txt missing": (_without("resources/slavemodule.txt"), "resources/slavemodule.txt is missing"),
    "pythonfmu missing a file": (
        _without("resources/pythonfmu/fmi2slave.py"),
        "resources/pythonfmu/fmi2slave.py is missing",
    ),
    "a folder": (_folder, "a folder, not a file"),
    "another model": (_other_model, "its model identifier is MKRobotController, not MKRobotPlant"),
}

# ensure_fmus and a short run in a separate interpreter: a trusted damaged FMU may crash it.
_RUN = """
import sys
from pathlib import Path
from cosim.build import ensure_fmus
from cosim.config import RunConfig
from cosim.experiment import run
paths = ensure_fmus(Path(sys.argv[1]))
print(run(RunConfig(dt=0.01, stop_time=0.1), fmus=paths).metrics["status"])
"""


@pytest.mark.pythonfmu_binary
@pytest.mark.parametrize(("damage", "reason"), DAMAGES.values(), ids=DAMAGES.keys())
def test_a_damaged_fmu_is_rebuilt_with_one_line(
    built: Path, tmp_path: Path, damage: Callable[[Path], None], reason: str
) -> None:
    fmus = _copy(built, tmp_path)
    plant, controller = fmus / PLANT.filename, fmus / FMUS["controller"].filename
    damage(plant)
    stamp = controller.stat().st_mtime_ns
    proc = subprocess.run([sys.executable, "-c", _RUN, str(fmus)], capture_output=True, text=True, timeout=300)
    assert proc.stderr == f"cosim: {plant} is damaged ({reason}); rebuilding\n"
    assert proc.returncode == 0
    assert proc.stdout == "ok\n"
    _intact(plant, "MKRobotPlant")
    assert controller.stat().st_mtime_ns == stamp  # intact: not rebuilt
    assert sorted(p.name for p in fmus.iterdir()) == ["MKRobotController.fmu", "MKRobotPlant.fmu"]


@pytest.mark.pythonfmu_binary
def test_intact_fmus_are_used_silently(built: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    fmus = _copy(built, tmp_path)
    stamp = {p.name: p.stat().st_mtime_ns for p in fmus.iterdir()}
    assert ensure_fmus(fmus) == {key: fmus / spec.filename for key, spec in FMUS.items()}
    assert capfd.readouterr() == ("", "")
    assert {p.name: p.stat().st_mtime_ns for p in fmus.iterdir()} == stamp


# --- a build that fails ------------------------------------------------------------------------


def test_an_unwritable_fmu_folder_is_one_environment_error(tmp_path: Path) -> None:
    from cosim.build import BuildError

    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(BuildError) as info:
        ensure_fmus(blocker / "fmu")
    assert str(info.value) == f"cannot write the FMU folder {blocker / 'fmu'}: Not a directory"
    assert info.value.environment
    assert info.value.path == blocker / "fmu"


@pytest.mark.pythonfmu_binary
def test_a_failed_build_is_one_line_and_leaves_nothing(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from cosim.build import BuildError

    src = tmp_path / "src"
    shutil.copytree(source_dir(), src, ignore=shutil.ignore_patterns("__pycache__"))
    with (src / "mk_controller.py").open("a") as f:
        f.write("\ndef broken(:\n")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp))  # the build process's temporary folders
    out = tmp_path / "fmu"
    with pytest.raises(BuildError) as info:
        ensure_fmus(out, src)
    message = str(info.value)
    assert message.startswith("pythonfmu could not build MKRobotController.fmu: SyntaxError: invalid syntax")
    assert "\n" not in message
    assert not info.value.environment
    assert capfd.readouterr() == ("", "")
    # the plant (built first) is complete; of the controller nothing is left, nor any staging file
    assert [p.name for p in out.iterdir()] == ["MKRobotPlant.fmu"]
    _intact(out / PLANT.filename, "MKRobotPlant")
    assert list(tmp.iterdir()) == []


# --- what a build ships: the FMU modules and what they import of fmu_src, subpackages included ----------


def _sources_copy(tmp_path: Path) -> Path:
    src = tmp_path / "src"
    shutil.copytree(source_dir(), src, ignore=shutil.ignore_patterns("__pycache__"))
    return src


def _shipped(fmu: Path, stem: str) -> set[str]:
    prefix = f"resources/{stem}_pkg/"
    with zipfile.ZipFile(fmu) as zf:
        return {name.removeprefix(prefix) for name in zf.namelist() if name.startswith(prefix)}


@pytest.mark.pythonfmu_binary
def test_a_subpackage_the_fmus_import_is_shipped_and_runs(tmp_path: Path) -> None:
    """mk_model imports a subpackage whose module imports a sub-subpackage's (which imports ``...``): all shipped."""
    from cosim.fmu import FmuInstance

    src = _sources_copy(tmp_path)
    (src / "extra" / "deeper").mkdir(parents=True)
    (src / "extra" / "__init__.py").write_text("from .shift import X_SHIFT\n")
    (src / "extra" / "shift.py").write_text("from .deeper.value import VALUE\n\nX_SHIFT = VALUE\n")
    (src / "extra" / "deeper" / "__init__.py").write_text("")
    (src / "extra" / "deeper" / "value.py").write_text("from ... import mk_sensors  # noqa: F401\n\nVALUE = 3.0\n")
    (src / "extra" / "unused.py").write_text("raise ImportError('imported by nothing, so never shipped')\n")
    (src / "orphan.py").write_text("raise ImportError('imported by nothing, so never shipped')\n")
    model = src / "mk_model.py"
    text = model.read_text()
    assert "\nimport math\n" in text
    assert "    return (x0, y0, -half, half, 0.0, 0.0)" in text
    text = text.replace("\nimport math\n", "\nimport math\n\nfrom .extra import X_SHIFT\n", 1)
    model.write_text(
        text.replace(
            "    return (x0, y0, -half, half, 0.0, 0.0)", "    return (x0 + X_SHIFT, y0, -half, half, 0.0, 0.0)"
        )
    )

    fmus = ensure_fmus(tmp_path / "fmu", src)
    digest = source_digest(src)
    extra = {"extra/__init__.py", "extra/shift.py", "extra/deeper/__init__.py", "extra/deeper/value.py"}
    for key, spec in FMUS.items():
        shipped = _shipped(fmus[key], spec.stem(digest))
        assert extra | {"__init__.py", "mk_model.py", "mk_sensors.py", f"{spec.module}.py"} <= shipped
        assert not shipped & {"orphan.py", "extra/unused.py"}
    with FmuInstance(fmus["plant"], "plant") as plant, FmuInstance(fmus["controller"], "controller") as controller:
        plant.initialize({}, 0.0, 1.0)
        controller.initialize({}, 0.0, 1.0)
        assert plant.real_port(["x"]).get() == [3.0]  # the subpackage's value, not 0.0
    # the digest covers what is shipped, and only that
    (src / "orphan.py").write_text("# changed\n")
    (src / "extra" / "unused.py").write_text("# changed\n")
    assert source_digest(src) == digest
    (src / "extra" / "deeper" / "value.py").write_text("VALUE = 4.0\n")
    assert source_digest(src) != digest


MISSING = {
    "a module": (
        "mk_plant.py",
        "from .mk_missing import helper",
        "imports .mk_missing, which is not a module of {src}",
    ),
    "a module by from-import": (
        "mk_plant.py",
        "from . import mk_missing",
        "imports .mk_missing, which is not a module of {src}",
    ),
    "a subpackage's module": (
        "mk_controller.py",
        "from .extra.missing import helper",
        "imports .extra.missing, which is not a module of {src}",
    ),
    "above the package": ("mk_plant.py", "from .. import mk_model", "imports .., which is above {src}"),
    "fmu_src by its absolute name": (
        "mk_plant.py",
        "import fmu_src.mk_model",
        "imports fmu_src.mk_model by its absolute name: import it relatively"
        " (each FMU ships fmu_src under a name of its own)",
    ),
}


@pytest.mark.parametrize(("module", "statement", "problem"), MISSING.values(), ids=MISSING.keys())
def test_an_import_of_a_module_fmu_src_does_not_have_fails_the_build_in_one_line(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], module: str, statement: str, problem: str
) -> None:
    """Even where a build would succeed: an import in a function runs only when a user's run calls it."""
    from cosim.build import BuildError, main

    src = _sources_copy(tmp_path)
    (src / "extra").mkdir()
    (src / "extra" / "__init__.py").write_text("")
    path = src / module
    lines = [*path.read_text().splitlines(), "", "", "def _later():", f"    {statement}"]
    path.write_text("\n".join(lines) + "\n")
    message = f"{path}:{len(lines)} {problem.format(src=src)}"
    out = tmp_path / "fmu"
    with pytest.raises(BuildError) as info:
        ensure_fmus(out, src)
    assert str(info.value) == message
    assert not info.value.environment
    assert capfd.readouterr() == ("", "")
    assert not out.exists()
    assert main(["--src", str(src), "--out", str(out)]) == 1  # build_fmu.py
    assert capfd.readouterr() == ("", f"build_fmu.py: error: {message}\n")
    assert not out.exists()


def test_a_name_the_package_defines_is_no_module_to_find(tmp_path: Path) -> None:
    src = _sources_copy(tmp_path)
    with (src / "__init__.py").open("a") as f:
        f.write("\nHELPER = 1\n")
    with (src / "mk_plant.py").open("a") as f:
        f.write("\n\ndef _later():\n    from . import HELPER\n\n    return HELPER\n")
    source_digest(src)  # no error: HELPER is a name of the package, not a missing module


# --- processes: an "installed" copy, signals ---------------------------------------------------


def _installed(tmp_path: Path) -> Path:
    """The packages as a non-editable install lays them out, in ``tmp_path/site``."""
    site = tmp_path / "site"
    for package in ("cosim", "fmu_src"):
        shutil.copytree(source_dir().parent / package, site / package, ignore=shutil.ignore_patterns("__pycache__"))
    return site


def _env(tmp_path: Path, **values: str | None) -> dict[str, str]:
    """The environment of a ``cosim`` subprocess of the installed copy: ``None`` unsets a variable."""
    env = {k: v for k, v in os.environ.items() if k not in ENV_VARS}
    (tmp_path / "tmp").mkdir(exist_ok=True)
    env["TMPDIR"] = str(tmp_path / "tmp")
    env["PYTHONPATH"] = str(tmp_path / "site" if (tmp_path / "site").exists() else _installed(tmp_path))
    env.update({k: v for k, v in values.items() if v is not None})
    return env


def _run_cmd(out: Path) -> list[str]:
    return [sys.executable, "-m", "cosim.cli", "run", "--stop-time", "0.1", "--no-plot", "--out", str(out)]


def _cosim_run(tmp_path: Path, env: dict[str, str], out: Path) -> subprocess.CompletedProcess[str]:
    # cwd tmp_path: `python -m` would otherwise find the checkout's packages in the current folder
    return subprocess.run(_run_cmd(out), cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)


def _fmu_folder_used(out: Path) -> set[Path]:
    import json

    fmus = json.loads((out / "metrics.json").read_text())["fmus"]
    return {Path(fmu["path"]).parent for fmu in fmus.values()}


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid:
            found.append(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_for(condition: Callable[[], T | None], proc: subprocess.Popen[bytes], what: str) -> T:
    """Poll ``condition`` every millisecond until it returns something (the build takes ~0.3 s)."""
    deadline = time.monotonic() + 120
    while not (found := condition()):
        assert proc.poll() is None, f"exited ({proc.returncode}) before {what}"
        assert time.monotonic() < deadline, f"no {what}"
        time.sleep(0.001)
    return found


def _build_child(proc: subprocess.Popen[bytes]) -> int:
    def child() -> int | None:
        for pid in _children(proc.pid):
            try:
                if b"cosim.build" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    return pid
            except OSError:
                pass
        return None

    return _wait_for(child, proc, "build process")


def _building(tmp: Path) -> Callable[[], bool]:
    return lambda: any(p.name.startswith("mk-fmu-") for p in tmp.iterdir())


def _no_leftovers(tmp_path: Path, fmus: Path) -> None:
    """No temporary folder of the build, no staging file next to the FMUs."""
    assert list((tmp_path / "tmp").iterdir()) == []
    if fmus.exists():
        assert [p.name for p in fmus.iterdir() if not p.name.endswith(".fmu")] == []


def _catches_sigint(pid: int) -> bool:
    """Whether ``pid`` has a handler for SIGINT: once Python has started, before the build's own one."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    caught = next(line for line in status.splitlines() if line.startswith("SigCgt:")).split()[1]
    return bool(int(caught, 16) & (1 << (signal.SIGINT - 1)))


WHEN = ["the build process has just started", "the build process is importing", "the build is under way"]


@pytest.mark.pythonfmu_binary
@needs_proc
@pytest.mark.parametrize("when", WHEN)
def test_ctrl_c_during_the_first_build(tmp_path: Path, when: str) -> None:
    """Ctrl-C at a terminal: SIGINT to the whole process group, cosim run and its build process.

    Just started, the build process has SIGINT's default action (it would end
    silently); importing, Python's KeyboardInterrupt handler (a traceback, unless
    the signal waits for the build's own handler); under way, that handler.
    """
    env = _env(tmp_path, HOME=str(tmp_path / "home"))
    (tmp_path / "home").mkdir()
    fmus = tmp_path / "home" / ".cache" / "mk-cosim" / "fmu"
    out = tmp_path / "out"
    proc = subprocess.Popen(
        _run_cmd(out), cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    try:
        child = _build_child(proc)
        if when == WHEN[1]:
            _wait_for(lambda: _catches_sigint(child), proc, "SIGINT handler")
        elif when == WHEN[2]:
            _wait_for(_building(tmp_path / "tmp"), proc, "build folder")
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
        proc.wait()
    assert err.decode() == "cosim run: interrupted by signal 2 (during the FMU build); nothing written\n"
    assert proc.returncode == 128 + signal.SIGINT
    _no_leftovers(tmp_path, fmus)
    assert not out.exists()
    assert not (fmus / "MKRobotController.fmu").exists()  # the build stopped before the controller
    again = _cosim_run(tmp_path, env, out)
    assert again.returncode == 0, again.stderr
    assert again.stderr == ""
    assert _fmu_folder_used(out) == {fmus}


@needs_proc
def test_sigterm_to_cosim_run_alone_ends_its_build(tmp_path: Path) -> None:
    """``kill PID`` of cosim run: its build process must not go on building into the folder."""
    env = _env(tmp_path, HOME=str(tmp_path / "home"))
    (tmp_path / "home").mkdir()
    fmus = tmp_path / "home" / ".cache" / "mk-cosim" / "fmu"
    proc = subprocess.Popen(
        _run_cmd(tmp_path / "out"), cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        child = _build_child(proc)
        _wait_for(_building(tmp_path / "tmp"), proc, "build folder")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
        proc.wait()
    assert err.decode() == "cosim run: interrupted by signal 15 (during the FMU build); nothing written\n"
    assert proc.returncode == 128 + signal.SIGTERM
    assert not _alive(child)
    _no_leftovers(tmp_path, fmus)
    assert not (tmp_path / "out").exists()
    assert not (fmus / "MKRobotController.fmu").exists()


@needs_proc
def test_the_build_stops_when_cosim_run_is_killed(tmp_path: Path) -> None:
    """SIGKILL cannot be caught: the build process notices that its parent is gone."""
    env = _env(tmp_path, HOME=str(tmp_path / "home"))
    (tmp_path / "home").mkdir()
    fmus = tmp_path / "home" / ".cache" / "mk-cosim" / "fmu"
    proc = subprocess.Popen(
        _run_cmd(tmp_path / "out"), cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        child = _build_child(proc)
        _wait_for(_building(tmp_path / "tmp"), proc, "build folder")
        proc.kill()
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 30
    while _alive(child):
        assert time.monotonic() < deadline, "the build process outlived cosim run"
        time.sleep(0.01)
    assert not (fmus / "MKRobotController.fmu").exists()
    _no_leftovers(tmp_path, fmus)
    shutil.rmtree(tmp_path / "out", ignore_errors=True)  # claimed by the killed run: not ours to test


# ensure_fmus under a SIGTERM handler of the caller's: a flag (as cosim run's), or the default.
_LIBRARY = """
import signal, sys
from pathlib import Path
from cosim.build import BuildInterrupted, ensure_fmus
if sys.argv[2] == "flag":
    signal.signal(signal.SIGTERM, lambda signum, frame: print("handler saw", signum))
try:
    ensure_fmus(Path(sys.argv[1]))
except BuildInterrupted as err:
    print(type(err).__name__, err.signum)
"""


@needs_proc
@pytest.mark.parametrize("handler", ["flag", "default"])
def test_sigterm_during_ensure_fmus_reaches_the_callers_handler(tmp_path: Path, handler: str) -> None:
    """The build process stops first; then the signal goes to the handler the caller had."""
    env = _env(tmp_path)
    fmus = tmp_path / "fmu"
    cmd = [sys.executable, "-c", _LIBRARY, str(fmus), handler]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        child = _build_child(proc)
        _wait_for(_building(tmp_path / "tmp"), proc, "build folder")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
        proc.wait()
    assert err.decode() == ""
    if handler == "flag":
        assert out.decode() == "handler saw 15\nBuildInterrupted 15\n"
        assert proc.returncode == 0
    else:
        assert proc.returncode == -signal.SIGTERM  # ended by the signal, as without a build
    assert not _alive(child)
    _no_leftovers(tmp_path, fmus)
    assert not (fmus / "MKRobotController.fmu").exists()


def test_a_failed_build_exits_1_in_one_line(tmp_path: Path) -> None:
    """Sources pythonfmu cannot build (here: a syntax error in the installed copy) are not bad input: exit 1."""
    env = _env(tmp_path, HOME=str(tmp_path / "home"))
    (tmp_path / "home").mkdir()
    with (tmp_path / "site" / "fmu_src" / "mk_controller.py").open("a") as f:
        f.write("\ndef broken(:\n")
    proc = _cosim_run(tmp_path, env, tmp_path / "out")
    assert proc.stderr.startswith("cosim run: error: pythonfmu could not build MKRobotController.fmu: SyntaxError: ")
    assert proc.stderr.count("\n") == 1
    assert proc.returncode == 1
    assert not (tmp_path / "out").exists()
    _no_leftovers(tmp_path, tmp_path / "home" / ".cache" / "mk-cosim" / "fmu")


@needs_proc
def test_ctrl_c_during_build_fmu_py(tmp_path: Path) -> None:
    env = _env(tmp_path)
    out = tmp_path / "fmu"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim.build", "--out", str(out)],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        _wait_for(_building(tmp_path / "tmp"), proc, "build folder")
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
        proc.wait()
    assert err.decode() == ""
    assert proc.returncode == 128 + signal.SIGINT
    _no_leftovers(tmp_path, out)


# --- where the FMUs go: HOME, XDG_CACHE_HOME, MK_COSIM_FMU_DIR ---------------------------------


def _one_line_exit_2(proc: subprocess.CompletedProcess[str], message: str, out: Path) -> None:
    assert proc.stderr == f"cosim run: error: {message}\n"
    assert proc.returncode == 2
    assert not out.exists()


HINT = "set XDG_CACHE_HOME or MK_COSIM_FMU_DIR"


def test_home_that_is_a_file(tmp_path: Path) -> None:
    home = tmp_path / "file"
    home.write_text("")  # mkdir under it fails with ENOTDIR, even for root
    proc = _cosim_run(tmp_path, _env(tmp_path, HOME=str(home)), tmp_path / "out")
    cache = home / ".cache" / "mk-cosim" / "fmu"
    _one_line_exit_2(proc, f"cannot write the FMU cache {cache}: HOME {home} is not a folder; {HINT}", tmp_path / "out")


def test_home_that_does_not_exist(tmp_path: Path) -> None:
    home = tmp_path / "missing"
    proc = _cosim_run(tmp_path, _env(tmp_path, HOME=str(home)), tmp_path / "out")
    cache = home / ".cache" / "mk-cosim" / "fmu"
    _one_line_exit_2(proc, f"cannot write the FMU cache {cache}: HOME {home} is not a folder; {HINT}", tmp_path / "out")
    assert not home.exists()  # not created


@pytest.mark.parametrize(("home", "problem"), [("", "is empty"), ("rel", "rel is not an absolute path")])
def test_home_that_is_empty_or_relative(tmp_path: Path, home: str, problem: str) -> None:
    """Only asks for the folder: with HOME empty, Python's home is the root folder, not to be written to."""
    script = (
        "from cosim import build\ntry:\n    print(build.default_fmu_dir())\nexcept build.BuildError as e:\n    print(e)"
    )
    env = _env(tmp_path, HOME=home)
    proc = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert proc.stdout == f"cannot find a folder for the FMU cache: HOME {problem}; {HINT}\n"


def test_xdg_cache_home_that_cannot_be_written(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    env = _env(tmp_path, HOME=str(tmp_path / "home"), XDG_CACHE_HOME=str(blocker / "cache"))
    (tmp_path / "home").mkdir()
    proc = _cosim_run(tmp_path, env, tmp_path / "out")
    cache = blocker / "cache" / "mk-cosim" / "fmu"
    _one_line_exit_2(proc, f"cannot write the FMU cache {cache}: Not a directory; {HINT}", tmp_path / "out")
    assert list((tmp_path / "home").iterdir()) == []


@pytest.mark.pythonfmu_binary
def test_xdg_cache_home_is_used_when_home_is_unusable(tmp_path: Path) -> None:
    home = tmp_path / "file"  # HOME a file, not unset: a run that ignored XDG_CACHE_HOME must not reach ~root
    home.write_text("")
    env = _env(tmp_path, HOME=str(home), XDG_CACHE_HOME=str(tmp_path / "xdg"))
    proc = _cosim_run(tmp_path, env, tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    assert _fmu_folder_used(tmp_path / "out") == {tmp_path / "xdg" / "mk-cosim" / "fmu"}


@pytest.mark.pythonfmu_binary
@pytest.mark.parametrize("xdg", ["", "relative/cache"], ids=["empty", "relative"])
def test_xdg_cache_home_empty_or_relative_is_ignored(tmp_path: Path, xdg: str) -> None:
    (tmp_path / "home").mkdir()
    env = _env(tmp_path, HOME=str(tmp_path / "home"), XDG_CACHE_HOME=xdg)
    proc = _cosim_run(tmp_path, env, tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    assert _fmu_folder_used(tmp_path / "out") == {tmp_path / "home" / ".cache" / "mk-cosim" / "fmu"}
    assert not (tmp_path / "relative").exists()


def _unshare_works() -> bool:
    try:
        return subprocess.run(["unshare", "--mount", "--propagation", "private", "true"], check=False).returncode == 0
    except OSError:
        return False


def _without_password_entry(tmp_path: Path, cmd: list[str]) -> list[str]:
    """``cmd`` in a mount namespace of its own that sees an empty password database.

    An empty ``/etc/passwd`` and an ``nsswitch.conf`` that reads only it (nss-systemd
    would make up an entry for root) are bind-mounted for that process alone; the
    files of this machine are not touched.  There ``Path.home()`` without HOME raises
    RuntimeError, as for a container run under a uid that has no entry.
    """
    (tmp_path / "passwd").write_text("")
    (tmp_path / "nsswitch.conf").write_text("passwd: files\ngroup: files\n")
    wrapper = 'mount --bind "$0/passwd" /etc/passwd && mount --bind "$0/nsswitch.conf" /etc/nsswitch.conf && exec "$@"'
    return ["unshare", "--mount", "--propagation", "private", "sh", "-c", wrapper, str(tmp_path), *cmd]


@pytest.mark.pythonfmu_binary
@pytest.mark.skipif(not _unshare_works(), reason="needs `unshare --mount` (root) to hide the password database")
def test_no_home_and_no_password_entry(tmp_path: Path) -> None:
    cmd = _without_password_entry(tmp_path, _run_cmd(tmp_path / "out"))
    proc = subprocess.run(cmd, cwd=tmp_path, env=_env(tmp_path), capture_output=True, text=True, timeout=300)
    message = f"cannot find a folder for the FMU cache: HOME is not set and user {os.getuid()} has no home directory"
    _one_line_exit_2(proc, f"{message}; {HINT}", tmp_path / "out")
    # XDG_CACHE_HOME alone is enough
    env = _env(tmp_path, XDG_CACHE_HOME=str(tmp_path / "xdg"))
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert _fmu_folder_used(tmp_path / "out") == {tmp_path / "xdg" / "mk-cosim" / "fmu"}


@pytest.mark.pythonfmu_binary
def test_mk_cosim_fmu_dir(tmp_path: Path) -> None:
    """The variable wins over the checkout's build/fmu (this test runs the checkout itself)."""
    env = {k: v for k, v in os.environ.items() if k not in ENV_VARS}
    env["MK_COSIM_FMU_DIR"] = str(tmp_path / "fmu")
    proc = subprocess.run(_run_cmd(tmp_path / "out"), env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert _fmu_folder_used(tmp_path / "out") == {tmp_path / "fmu"}
    blocker = tmp_path / "file"
    blocker.write_text("")
    env["MK_COSIM_FMU_DIR"] = str(blocker / "fmu")
    proc = subprocess.run(_run_cmd(tmp_path / "out2"), env=env, capture_output=True, text=True, timeout=300)
    message = f"cannot write the FMU folder {blocker / 'fmu'} (MK_COSIM_FMU_DIR): Not a directory"
    _one_line_exit_2(proc, message, tmp_path / "out2")
