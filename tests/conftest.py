"""Shared fixtures and what tests need.

The FMUs are built by pythonfmu (in a subprocess) once per session, under pytest's
temporary folder: ``MK_COSIM_FMU_DIR`` names it for the whole session, so every
``ensure_fmus()``, ``run()`` and ``cosim run`` subprocess of a test uses those FMUs
instead of building its own into the checkout.  A test run writes nothing into the
checkout (but Python's, pytest's and Hypothesis's caches).

Markers (registered in pyproject.toml) say what a test needs beyond the Python
packages; a test that has one is skipped, with the reason, where that is missing:

``pythonfmu_binary``
    builds or runs the FMUs: PythonFMU's compiled binary for this platform
    (``pythonfmu/resources/binaries/<platform>/*.so``).  Added here to every test
    that uses the ``fmus`` fixture.
``libcosimpy``
    runs the FMUs in OSP libcosim: ``libcosimpy`` importable.
``valgrind``
    runs a process under valgrind: ``valgrind`` on ``PATH``.
"""

from __future__ import annotations

import functools
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from cosim.build import FMU_DIR_VARIABLE, ensure_fmus, source_dir

#: K0_1 values at which the controller of the ``sabotaged`` FMUs segfaults or hangs in do_step
SEGFAULT, HANG = 666.0, 777.0


def _no_pythonfmu_binary() -> str | None:
    """Why PythonFMU cannot make a working FMU on this platform, or None (as ``FmuBuilder.has_binary``)."""
    import pythonfmu
    from pythonfmu.osutil import get_lib_extension, get_platform

    folder = Path(pythonfmu.__file__).parent / "resources" / "binaries" / get_platform()
    pattern = f"*.{get_lib_extension() or '*'}"
    if any(folder.glob(pattern)):
        return None
    version = pythonfmu.__version__
    return f"needs PythonFMU's compiled binary for this platform: no {folder / pattern} (PythonFMU {version})"


def _no_libcosimpy() -> str | None:
    """Why libcosimpy cannot be used here, or None (imported only when a test marked ``libcosimpy`` is to run)."""
    try:
        import libcosimpy.CosimExecution  # noqa: F401  (loads libcosim's shared library)
    except (ImportError, OSError) as err:  # not installed, or its shared library does not load
        return f"needs libcosimpy (OSP libcosim), which cannot be imported: {type(err).__name__}: {err}"
    return None


def _no_valgrind() -> str | None:
    return None if shutil.which("valgrind") else "needs valgrind, which is not installed (apt-get install valgrind)"


#: Marker name to the check that says why its requirement is missing (None: it is there).
_REQUIREMENTS: dict[str, Callable[[], str | None]] = {
    "pythonfmu_binary": _no_pythonfmu_binary,
    "libcosimpy": _no_libcosimpy,
    "valgrind": _no_valgrind,
}


@functools.cache
def _missing(marker: str) -> str | None:
    return _REQUIREMENTS[marker]()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "fmus" in getattr(item, "fixturenames", ()) and item.get_closest_marker("pythonfmu_binary") is None:
            item.add_marker(pytest.mark.pythonfmu_binary)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Skip a test whose requirement is missing, before its fixtures are set up."""
    for name in _REQUIREMENTS:
        if item.get_closest_marker(name) is not None:
            reason = _missing(name)
            if reason is not None:
                pytest.skip(reason)


@pytest.fixture(scope="session", autouse=True)
def fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The session's FMU folder (empty until a test needs the FMUs), named by ``MK_COSIM_FMU_DIR`` meanwhile."""
    folder = tmp_path_factory.mktemp("fmu")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(FMU_DIR_VARIABLE, str(folder))
        yield folder


@pytest.fixture(scope="session")
def fmus(fmu_dir: Path) -> dict[str, Path]:
    """Up-to-date plant and controller FMUs of this checkout, built into the session's FMU folder."""
    reason = _missing("pythonfmu_binary")
    if reason is not None:
        pytest.skip(reason)
    return ensure_fmus(fmu_dir)


@pytest.fixture(scope="session")
def sabotaged(fmus: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The MK FMUs built from a copy of fmu_src whose controller segfaults (K0_1 = 666) or hangs (K0_1 = 777)."""
    root = tmp_path_factory.mktemp("sabotaged")
    src = root / "src"
    shutil.copytree(source_dir(), src, ignore=shutil.ignore_patterns("__pycache__"))
    module = src / "mk_controller.py"
    anchor = "        assert onboard is not None  # do_step refuses to step a rejected instance\n"
    text = module.read_text()
    assert anchor in text
    module.write_text(
        text.replace(
            anchor,
            anchor
            + f"        if self.K0_1 == {SEGFAULT}:\n"
            + "            import ctypes\n\n"
            + "            ctypes.string_at(0)\n"
            + f"        if self.K0_1 == {HANG}:\n"
            + "            import time\n\n"
            + "            time.sleep(1e6)\n",
        )
    )
    return ensure_fmus(out_dir=root / "fmus", src=src)
