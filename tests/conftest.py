"""Shared fixtures: the real FMUs, built by pythonfmu (in a subprocess) once per session, under pytest's tmp folder.

``MK_COSIM_FMU_DIR`` names that folder for the whole session, so every ``ensure_fmus()``,
``run()`` and ``cosim run`` subprocess of a test uses those FMUs instead of building its
own into the checkout.  A test run writes nothing into the checkout (but Python's,
pytest's and Hypothesis's caches).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from cosim.build import FMU_DIR_VARIABLE, ensure_fmus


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
    return ensure_fmus(fmu_dir)
