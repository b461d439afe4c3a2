"""A C host: ``tests/c_host/host.c``, an FMI 2.0 master in C, runs the MK FMUs like our master, to the bit.

The program is compiled here with the machine's compiler against the FMI 2.0
headers FMPy ships and run under the ``LD_PRELOAD`` that ``cosim doctor``
reports (:func:`cosim.doctor.host_requirements`), in an environment with
nothing else in it.  Each FMU is extracted by the test; the program gets its
binary, GUID and resources URI, the value references of the system's
connections (from ``modelDescription.xml``), the parameters our master sets
(:meth:`RunConfig.instance_parameters`, the controller's ``Ts`` included) and
the columns to print with ``%.17g``, which reads back to the same double.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from cosim.config import RunConfig
from cosim.doctor import compiler, fmi_headers, host_requirements
from cosim.experiment import run
from cosim.mk_system import MK

SOURCE = Path(__file__).parent / "c_host" / "host.c"
#: What the host prints in each row, after the time: as ``SimulationResult.column`` names them.
COLUMNS = ("plant.x", "plant.y", "plant.theta", "controller.u1", "controller.u2")
#: Letters of the instances in the host's arguments.
LETTER = {"plant": "p", "controller": "c"}
#: A non-default parameter in every run: the plant's mass, and so its dynamics (the controller assumes the default).
PARAMETERS = {"plant": {"mc": 7.5}}
#: Seconds a host run may take (measured: 2.4-3.7 s for 3200 steps on 2 shared cores).
TIMEOUT = 300.0


@dataclass(frozen=True)
class Unpacked:
    """One FMU extracted for the host: its binary, GUID, resources URI and Real value references by name."""

    binary: Path
    guid: str
    uri: str
    refs: dict[str, int]


@pytest.fixture(scope="module")
def host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``host.c`` compiled with the machine's C compiler (warnings are errors)."""
    cc = compiler()
    if cc is None:
        pytest.skip("needs a C compiler (cc or gcc on PATH) to build tests/c_host/host.c")
    program = tmp_path_factory.mktemp("c_host") / "host"
    flags = ["-std=c11", "-D_DEFAULT_SOURCE", "-O2", "-Wall", "-Wextra", "-Werror"]
    subprocess.run([cc, *flags, "-I", str(fmi_headers()), str(SOURCE), "-o", str(program), "-ldl"], check=True)
    return program


@pytest.fixture(scope="module")
def unpacked(fmus: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Unpacked]:
    """Each FMU extracted into a folder whose name has a space (the URI must say ``%20``)."""
    from fmpy import read_model_description

    root = tmp_path_factory.mktemp("c host fmus")
    found = {}
    for name, fmu in fmus.items():
        folder = root / name
        with zipfile.ZipFile(fmu) as archive:
            archive.extractall(folder)
        description = read_model_description(str(folder / "modelDescription.xml"))
        assert description.coSimulation is not None
        model = description.coSimulation.modelIdentifier
        refs = {v.name: v.valueReference for v in description.modelVariables if v.type == "Real"}
        found[name] = Unpacked(
            folder / "binaries" / "linux64" / f"{model}.so", description.guid, (folder / "resources").as_uri(), refs
        )
    return found


def host_arguments(config: RunConfig, unpacked: dict[str, Unpacked]) -> list[str]:
    """The host's arguments for ``config``: the FMUs, the connections, what our master sets, the columns."""
    args = [config.exchange, repr(config.dt), str(config.n_steps), repr(config.resolved_stop_time)]
    for name in ("plant", "controller"):  # the order the host expects
        u = unpacked[name]
        args += [str(u.binary), u.guid, u.uri]
    for c in MK.connections:
        (src, src_var), (dst, dst_var) = c.source.split("."), c.target.split(".")
        args.append(f"link:{LETTER[src]}:{unpacked[src].refs[src_var]}:{LETTER[dst]}:{unpacked[dst].refs[dst_var]}")
    for name in MK.names:
        for parameter, value in config.instance_parameters(name).items():
            assert isinstance(value, float), f"{name}.{parameter}: the host sets Reals only"
            args.append(f"real:{LETTER[name]}:{unpacked[name].refs[parameter]}:{value!r}")
    for column in COLUMNS:
        name, variable = column.split(".")
        args.append(f"col:{LETTER[name]}:{unpacked[name].refs[variable]}")
    return args


def run_host(
    host: Path, args: list[str], env: dict[str, str], prefix: list[str] | None = None
) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*(prefix or []), str(host), *args], env=env, capture_output=True, text=True, timeout=TIMEOUT)


def clean_environment(fmus: dict[str, Path]) -> dict[str, str]:
    """Nothing but the ``LD_PRELOAD`` that ``cosim doctor`` reports."""
    preload = host_requirements(fmus).ld_preload
    assert preload, "cosim doctor reports no shared libpython"
    assert os.path.isfile(preload), preload
    return {"LD_PRELOAD": preload}


@pytest.mark.parametrize("exchange", ["gauss-seidel", "jacobi"])
def test_c_host_equals_our_master_to_the_bit(
    host: Path, unpacked: dict[str, Unpacked], fmus: dict[str, Path], exchange: str
) -> None:
    config = RunConfig(dt=0.01, stop_time=32.0, exchange=exchange, parameters=PARAMETERS)
    done = run_host(host, host_arguments(config, unpacked), clean_environment(fmus))
    assert done.returncode == 0, done.stderr[-2000:]  # 0: every FMI call returned fmi2OK, no crash at exit
    theirs = np.array([[float(v) for v in line.split()] for line in done.stdout.splitlines()])
    sim = run(config, fmus).simulation
    assert sim.status == "ok", sim.message
    ours = np.column_stack([sim.data[:, 0], *(sim.column(c) for c in COLUMNS)])
    assert theirs.shape == ours.shape == (3201, 1 + len(COLUMNS))
    # bit-identical: the same calls with the same doubles give the same doubles ("%.17g" reads back exactly)
    np.testing.assert_array_equal(theirs, ours)
    assert theirs.tobytes() == ours.tobytes()  # and the same signs of zero
    # not a run that stands still: the circle is driven (the plant moves, the torques change)
    assert np.ptp(ours[:, 1]) > 1.0
    assert np.ptp(ours[:, 4]) > 0.0


def test_c_host_differs_with_another_mass(host: Path, unpacked: dict[str, Unpacked], fmus: dict[str, Path]) -> None:
    """The parameter reaches the plant through ``fmi2SetReal``: the default mass gives other rows."""
    env = clean_environment(fmus)
    rows = []
    for parameters in (PARAMETERS, {}):
        config = RunConfig(dt=0.01, stop_time=1.0, parameters=parameters)
        done = run_host(host, host_arguments(config, unpacked), env)
        assert done.returncode == 0, done.stderr[-2000:]
        rows.append(np.array([[float(v) for v in line.split()] for line in done.stdout.splitlines()]))
    assert not np.array_equal(rows[0], rows[1])


def test_c_host_needs_the_preload(host: Path, unpacked: dict[str, Unpacked]) -> None:
    """Without libpython in the process the FMU binary does not load: the preload is what makes it work."""
    config = RunConfig(dt=0.01, stop_time=0.1)
    done = run_host(host, host_arguments(config, unpacked), {})
    assert done.returncode == 1
    assert "undefined symbol: Py" in done.stderr or "undefined symbol: _Py" in done.stderr


@pytest.mark.valgrind
def test_c_host_under_valgrind(host: Path, unpacked: dict[str, Unpacked], fmus: dict[str, Path]) -> None:
    """No invalid read, write or free in the whole process, unloading included (PythonFMU's double free)."""
    valgrind = shutil.which("valgrind")
    assert valgrind is not None
    config = RunConfig(dt=0.01, stop_time=0.2, parameters=PARAMETERS)
    env = {**clean_environment(fmus), "PYTHONMALLOC": "malloc"}  # Python's allocator hides what valgrind would see
    # Memory that is not addressable only: measured, CPython 3.11 itself gives ~27 "uninitialised value"
    # reports under PYTHONMALLOC=malloc, all in libpython (int.from_bytes while importing the standard
    # library, then its GC at Py_Finalize), none in an FMU binary; leaks are not errors here either.
    # Without the host's finalizePythonInterpreter call, valgrind exits 99 with "Invalid read of size 4
    # at finalizePythonInterpreter ... by _dl_fini" (PythonFMU's double free at exit).
    prefix = [valgrind, "-q", "--error-exitcode=99", "--undef-value-errors=no", "--errors-for-leak-kinds=none"]
    done = run_host(host, host_arguments(config, unpacked), env, prefix)
    for kind in ("Invalid read", "Invalid write", "Invalid free"):
        assert kind not in done.stderr, done.stderr[-4000:]
    assert done.returncode == 0, done.stderr[-4000:]
    assert len(done.stdout.splitlines()) == config.n_steps + 1
