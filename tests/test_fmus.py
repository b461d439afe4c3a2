"""Tier (c): the built FMUs themselves: validity, module isolation, rebuilds, a second master."""

from __future__ import annotations

import gc
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu
from other_hosts import release_pythonfmu_state

from cosim.build import FMUS, built_module, ensure_fmus, source_digest, source_dir
from cosim.config import RunConfig
from cosim.experiment import run
from cosim.fmu import FmuInstance
from cosim.mk_system import MK

UNITS = {"m", "rad", "m/s", "rad/s", "N.m", "kg", "kg.m2/s", "s"}


@pytest.mark.parametrize("name", ["plant", "controller"])
def test_fmpy_validate_finds_no_problems(fmus: dict[str, Path], name: str) -> None:
    assert validate_fmu(str(fmus[name])) == []


@pytest.mark.parametrize("name", ["plant", "controller"])
def test_model_description(fmus: dict[str, Path], name: str) -> None:
    md = read_model_description(str(fmus[name]))
    assert md.defaultExperiment.stopTime == "32.0"
    assert md.defaultExperiment.stepSize == "0.01"
    units = {u.name for u in md.unitDefinitions}
    assert units <= UNITS | {"1/s", "1/s2", "m/s2", "Hz", "N2.m2.s"}
    reals = [v for v in md.modelVariables if v.type == "Real"]
    assert all(v.unit in units for v in reals), [v.name for v in reals if v.unit not in units]
    assert all(o.dependencies == [] for o in md.outputs)  # no output depends on an input: no algebraic loop
    assert {u.variable.name for u in md.initialUnknowns} == {o.variable.name for o in md.outputs}


def test_plant_parameters_are_the_papers(fmus: dict[str, Path]) -> None:
    md = read_model_description(str(fmus["plant"]))
    start = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
    paper = {
        "R": 0.254,
        "d": 0.225,
        "l": 0.12,
        "lc": 0.165,
        "rc": 0.035,
        "mc": 7.0,
        "mo": 0.5,
        "mk": 2.0,
        "k1": 0.05,
        "alpha": 0.0,
        "u_max": 1.5,
    }
    assert {k: start[k] for k in paper} == paper


def _variant(tmp_path: Path, offset: float) -> Path:
    """A copy of fmu_src whose initial state is shifted by ``offset`` in x: same names, other code."""
    src = tmp_path / f"src_{offset}"
    shutil.copytree(source_dir(), src, ignore=shutil.ignore_patterns("__pycache__"))
    model = src / "mk_model.py"
    text = model.read_text()
    assert "    return (x0, y0, -half, half, 0.0, 0.0)" in text
    model.write_text(
        text.replace(
            "    return (x0, y0, -half, half, 0.0, 0.0)",
            f"    return (x0 + {offset!r}, y0, -half, half, 0.0, 0.0)",
        )
    )
    return src


@pytest.mark.pythonfmu_binary
def test_two_builds_with_different_code_never_share_it(tmp_path: Path) -> None:
    """pythonfmu imports by module name into one interpreter; each build must run its own code."""
    a = ensure_fmus(tmp_path / "a", _variant(tmp_path, 1.0))
    b = ensure_fmus(tmp_path / "b", _variant(tmp_path, 2.0))
    assert built_module(a["plant"]) != built_module(b["plant"])
    with FmuInstance(a["plant"], "a") as pa, FmuInstance(b["plant"], "b") as pb:
        for inst in (pa, pb):
            inst.initialize({}, 0.0, 1.0)
        # loaded in this order, a same-named module would make b run a's code (x = 1.0)
        assert pa.real_port(["x"]).get() == [1.0]
        assert pb.real_port(["x"]).get() == [2.0]
        pa.do_step(0.0, 0.01)
        pb.do_step(0.0, 0.01)
        assert pa.real_port(["x"]).get() == [1.0]  # no torque, at rest: x stays
        assert pb.real_port(["x"]).get() == [2.0]


def test_plant_and_controller_load_separate_copies(fmus: dict[str, Path]) -> None:
    with FmuInstance(fmus["plant"], "plant"), FmuInstance(fmus["controller"], "controller"):
        pass
    digest = source_digest()
    plant = sys.modules[f"mkrobotplant_{digest}_pkg.mk_model"]
    controller = sys.modules[f"mkrobotcontroller_{digest}_pkg.mk_model"]
    assert plant is not controller
    assert plant.__file__ != controller.__file__


def test_an_fmu_can_be_instantiated_many_times_in_one_process(fmus: dict[str, Path]) -> None:
    # pythonfmu 0.7.0 releases a borrowed reference to the entry module's globals at every
    # instantiation (see cosim/build.py); an entry module without countermeasure failed at the 2nd.
    for i in range(40):
        gc.collect()  # collect what pythonfmu leaves in cycles, so a lost reference would show
        with FmuInstance(fmus["controller"], f"c{i}") as inst:
            inst.initialize({"e": 0.1 + i / 100}, 0.0, 1.0)
            inst.do_step(0.0, 0.01)
            assert inst.real_port(["u1"]).get()[0] != 0.0


@pytest.mark.pythonfmu_binary
def test_build_skips_unchanged_and_rebuilds_changed_sources(tmp_path: Path) -> None:
    src = tmp_path / "src"
    shutil.copytree(source_dir(), src, ignore=shutil.ignore_patterns("__pycache__"))
    out = tmp_path / "fmu"
    first = ensure_fmus(out, src)
    stamp = {k: p.stat().st_mtime_ns for k, p in first.items()}
    ensure_fmus(out, src)
    assert {k: p.stat().st_mtime_ns for k, p in first.items()} == stamp  # up to date: not rebuilt
    (src / "mk_model.py").write_text((src / "mk_model.py").read_text() + "\n# a change\n")
    ensure_fmus(out, src)
    assert all(p.stat().st_mtime_ns != stamp[k] for k, p in first.items())
    for key, spec in FMUS.items():
        assert built_module(first[key]) == spec.stem(source_digest(src))
        with zipfile.ZipFile(first[key]) as zf:
            assert f"resources/{spec.stem(source_digest(src))}_pkg/mk_model.py" in zf.namelist()


@pytest.mark.libcosimpy
def test_libcosim_runs_the_fmus_like_our_jacobi_master(fmus: dict[str, Path]) -> None:
    """OSP libcosim (C++, via libcosimpy) as a second, independent master.

    libcosim's fixed-step algorithm steps all slaves, then transfers: a Jacobi
    exchange.  Its run must match ours with ``exchange="jacobi"``.
    """
    from libcosimpy.CosimEnums import CosimExecutionState
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(step_size=10_000_000)  # 10 ms in libcosim's nanoseconds
    index = {
        n: execution.add_local_slave(CosimLocalSlave(fmu_path=str(fmus[n]), instance_name=n))
        for n in ("plant", "controller")
    }
    refs = {n: {v.name.decode(): v.reference for v in execution.slave_variables(i)} for n, i in index.items()}
    for c in MK.connections:
        (src, src_var), (dst, dst_var) = c.source.split("."), c.target.split(".")
        execution.connect_real_variables(index[src], refs[src][src_var], index[dst], refs[dst][dst_var])
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    wanted = [refs["plant"][v] for v in ("x", "y", "theta")]
    rows = []
    for _ in range(800):
        assert execution.step(1)
        rows.append(observer.last_real_values(index["plant"], wanted))
    assert execution.status().state != CosimExecutionState.ERROR.value
    theirs = np.array(rows)
    sim = run(RunConfig(dt=0.01, stop_time=8.0, exchange="jacobi"), fmus).simulation
    ours = np.column_stack([sim.column(f"plant.{v}") for v in ("x", "y", "theta")])[1:]
    # libcosim's time is integer ns turned into a double: the reference sees t to ~1e-16 s, not bit-equal
    np.testing.assert_allclose(theirs, ours, rtol=0, atol=1e-12)
    # libcosim loaded the FMU binaries itself: release PythonFMU's state as cosim.fmu does, before
    # libcosim unloads them, or they touch freed memory then or when pytest exits
    assert release_pythonfmu_state() >= 2  # its plant and controller (and any left by earlier tests)
    del execution, observer
    gc.collect()


def test_rejected_parameters_leave_the_process_usable(fmus: dict[str, Path]) -> None:
    # A Python exception inside a pythonfmu FMU is fatal and pythonfmu then frees its objects
    # twice; when the FMUs raised on bad parameters, the third rejected run here crashed.
    from cosim.config import ConfigError

    for i in range(8):
        with pytest.raises(ConfigError, match="is not allowed"):
            run(RunConfig(stop_time=0.1, parameters={"plant" if i % 2 else "controller": {"mk": -1.0}}), fmus)
    assert run(RunConfig(stop_time=0.5), fmus).ok
