"""A third-party Gauss-Seidel master: fmu-manipulation-toolbox's FMU container, simulated by FMPy (issue 9).

``fmucontainer`` (fmu-manipulation-toolbox 2.0, a test dependency) packs our two FMUs into one
container FMU whose own binary steps them: with ``-sequential`` one after the other in the
order of its description — the controller first, each FMU reading the outputs just computed, a
Gauss-Seidel exchange — and by default all from the previous step's outputs, a Jacobi exchange.
The description is written here from the system description (``cosim.mk_system.MK``: its
order and every connection, phi1/phi2 included), with the plant's pose exposed as the
container's outputs and non-default parameters of both FMUs as start values.  FMPy simulates
the container for the paper's 32 s circle at a step of 0.01 s; every row must equal our
master's run with the same settings, to the bit.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pytest
from other_hosts import release_pythonfmu_state

from cosim.config import RunConfig
from cosim.experiment import run
from cosim.mk_system import MK

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "docs"))
import variable_tables  # docs/: the README's container description

DT, STOP = 0.01, 32.0
#: Not the defaults: a plant heavier than the controller's model of it, a stiffer position gain, and
#: odometry from 4096-count encoders (so the controller's feedback comes through phi1, phi2).
PARAMETERS: dict[str, dict[str, float]] = {
    "plant": {"mc": 7.5},
    "controller": {"K0_1": 12.0, "feedback": 1, "encoder_counts": 4096},
}
POSE = ("x", "y", "theta")


def _description(fmus: dict[str, Path], name: str) -> dict[str, object]:
    """fmucontainer's JSON description of the MK system, as the README shows it (with this test's start values)."""
    assert {instance: path.name for instance, path in fmus.items()} == {c.name: f"{c.model}.fmu" for c in MK.components}
    return variable_tables.container_description(
        MK, name=name, step=DT, outputs=tuple(f"plant.{v}" for v in POSE), start=PARAMETERS
    )


def _container(fmus: dict[str, Path], folder: Path, sequential: bool) -> Path:
    """Build the container FMU with the ``fmucontainer`` command (``-sequential`` if asked) into ``folder``."""
    folder.mkdir()
    for path in fmus.values():
        shutil.copy(path, folder / path.name)
    name = "mk_sequential.fmu" if sequential else "mk_parallel.fmu"
    description = folder / "mk.json"
    description.write_text(json.dumps(_description(fmus, name), indent=1))
    command = [sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmucontainer", "-container", str(description)]
    command += ["-fmu-directory", str(folder), *(["-sequential"] if sequential else [])]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return folder / name


def _simulate(container: Path) -> np.ndarray:
    """FMPy's ``simulate_fmu`` of the container: the rows ``(time, x, y, theta)``.

    The container's binary loads our PythonFMU binaries itself and leaves them mapped when
    FMPy frees it: their state is released here, or they touch freed memory at exit
    (tests/other_hosts.py).
    """
    from fmpy import simulate_fmu

    try:
        result = simulate_fmu(str(container), stop_time=STOP, output_interval=DT, output=list(POSE))
    finally:
        release_pythonfmu_state()
    return np.column_stack([result[c] for c in ("time", *POSE)])


def _ours(
    fmus: dict[str, Path], exchange: str, parameters: Mapping[str, Mapping[str, float]] = PARAMETERS
) -> np.ndarray:
    """Our master's run with the same settings: the rows ``(time, x, y, theta)`` of the plant."""
    result = run(RunConfig(dt=DT, stop_time=STOP, exchange=exchange, parameters=parameters), fmus)
    assert result.ok, result.metrics["message"]
    sim = result.simulation
    return np.column_stack([sim.column(c) for c in ("time", *(f"plant.{v}" for v in POSE))])


@pytest.mark.parametrize(("sequential", "exchange"), [(True, "gauss-seidel"), (False, "jacobi")])
def test_the_container_equals_our_master_to_the_bit(
    fmus: dict[str, Path], tmp_path: Path, sequential: bool, exchange: str
) -> None:
    theirs = _simulate(_container(fmus, tmp_path / "container", sequential))
    ours = _ours(fmus, exchange)
    assert theirs.shape == ours.shape == (3201, 4)  # every 0.01 s of the 32 s, both ends included
    np.testing.assert_array_equal(theirs[:, 0], ours[:, 0])  # the same communication points
    for j, name in enumerate(POSE, start=1):  # bit-identical: the same arithmetic, in the same order
        np.testing.assert_array_equal(theirs[:, j], ours[:, j], err_msg=f"plant.{name}")
    # what makes the equality mean something: the other exchange, and the defaults, are different runs
    other = _ours(fmus, "jacobi" if sequential else "gauss-seidel")
    assert np.abs(other[:, 1:] - ours[:, 1:]).max() > 1e-4
    defaults = _ours(fmus, exchange, parameters={})
    assert np.abs(defaults[:, 1:] - ours[:, 1:]).max() > 1e-4
