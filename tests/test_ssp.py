"""SSP: ``cosim export ssp``, ``cosim run SYSTEM.ssp``, libcosim and FMPy's SSP runner on the export, bad input.

The exports are of the real FMUs (the session's ``fmus``); the SSD is checked with
``xmlschema`` against fmpy's SSP 1.0 schemas (the code validates with lxml: a second
validator), read back with ``fmpy.ssp.ssd.read_ssd``, run by our master through the
CLI, by OSP libcosim (``CosimExecution.from_ssp_file``) and by ``fmpy.ssp.simulation``.
"""

from __future__ import annotations

import copy
import gc
import io
import json
import stat
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from other_hosts import release_pythonfmu_state

from cosim import ssp
from cosim.cli import main
from cosim.config import RunConfig
from cosim.errors import ConfigError
from cosim.experiment import run
from cosim.fmu import ExtractedFmu
from cosim.mk_system import MK
from cosim.system import Connection, System

SSD_NS = ssp.SSD
NS = {"ssd": ssp.SSD, "ssc": ssp.SSC, "ssv": ssp.SSV, "osp": ssp.OSP, "mk": ssp.NAMESPACE}
for _prefix, _uri in NS.items():  # keep the prefixes as written (libcosim knows elements by them)
    ET.register_namespace(_prefix, _uri)

#: A configuration that is not the default in every field the SSP carries.
OPTIONS = [
    "--set", "plant.mc=7.5", "--set", "controller.K0_1=3", "--step", "controller=0.02",
    "--trajectory", "lissajous", "--stop-time", "4",
]  # fmt: skip
#: The paper's circle with a parameter set that is not the default, for the other hosts (32 s).
PAPER = {"plant": {"mc": 7.5}, "controller": {"K0_1": 3.0, "e": 0.35}}


def _schema_dir() -> Path:
    import fmpy.ssp.ssd

    return Path(fmpy.ssp.ssd.__file__).parent / "schema"


def _export(tmp_path: Path, name: str, *options: str) -> Path:
    out = tmp_path / name
    assert main(["export", "ssp", *options, "--out", str(out)]) == 0
    return out


def _run_cli(out: Path, *args: str) -> int:
    return main(["run", *args, "--out", str(out), "--no-plot"])


def _ssd(archive: Path) -> ET.ElementTree:
    with zipfile.ZipFile(archive) as zf:
        return ET.ElementTree(ET.fromstring(zf.read(ssp.SSD_NAME)))


def _rezip(archive: Path, out: Path, ssd: bytes | None = None, drop: str | None = None) -> Path:
    """A copy of ``archive`` with ``SystemStructure.ssd`` replaced by ``ssd`` and entry ``drop`` left out."""
    with zipfile.ZipFile(archive) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            if info.filename == drop:
                continue
            data = ssd if (ssd is not None and info.filename == ssp.SSD_NAME) else src.read(info)
            dst.writestr(info.filename, data)
    return out


def _edited(archive: Path, out: Path, edit: Callable[[ET.Element], None]) -> Path:
    tree = _ssd(archive)
    edit(tree.getroot())
    return _rezip(archive, out, ET.tostring(tree.getroot(), xml_declaration=True, encoding="UTF-8"))


@pytest.fixture(scope="module")
def exported(fmus: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The export of :data:`OPTIONS` (read only: tests copy it to change it)."""
    return _export(tmp_path_factory.mktemp("ssp"), "MK.ssp", *OPTIONS)


# -- the export ----------------------------------------------------------------------------------


def test_units_are_derived_as_the_fmus_declare_them(fmus: dict[str, Path]) -> None:
    from fmpy import read_model_description

    attributes = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
    seen = 0
    for path in fmus.values():
        for unit in read_model_description(str(path)).unitDefinitions:
            declared = {a: getattr(unit.baseUnit, a) for a in attributes if getattr(unit.baseUnit, a, 0)}
            assert ssp.base_units(unit.name) == declared, unit.name
            seen += 1
    assert seen >= 12  # every unit of both FMUs (fmu_src/fmi_support.py: UNITS)
    with pytest.raises(ConfigError, match="'furlong'"):
        ssp.base_units("furlong/s")


def test_export_validates_and_reads_back(exported: Path) -> None:
    import xmlschema
    from fmpy.ssp.ssd import read_ssd

    with zipfile.ZipFile(exported) as zf:
        names = set(zf.namelist())
        document = zf.read(ssp.SSD_NAME)
    assert names == {ssp.SSD_NAME, "resources/MKRobotPlant.fmu", "resources/MKRobotController.fmu"}
    schema = xmlschema.XMLSchema(str(_schema_dir() / "SystemStructureDescription.xsd"))
    schema.validate(document.decode())  # raises on the first violation
    values_schema = xmlschema.XMLSchema(str(_schema_dir() / "SystemStructureParameterValues.xsd"))
    for pset in ET.fromstring(document).iter(f"{{{ssp.SSV}}}ParameterSet"):
        values_schema.validate(ET.tostring(pset).decode())

    doc = read_ssd(str(exported))  # validates with fmpy's own validate_tree, too
    assert doc.name == "MK"
    components = {c.name: c for c in doc.system.elements}
    assert {n: c.source for n, c in components.items()} == {
        "plant": "resources/MKRobotPlant.fmu",
        "controller": "resources/MKRobotController.fmu",
    }
    for component in MK.components:
        kinds = {c.name: c.kind for c in components[component.name].connectors}
        assert kinds == {v.name: v.causality for v in component.variables}  # every input, output and parameter
    links = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in doc.system.connections}
    assert links == {(*c.source.split("."), *c.target.split(".")) for c in MK.connections}
    assert len(links) == 10
    assert {("plant", "phi1", "controller", "phi1"), ("plant", "phi2", "controller", "phi2")} <= links
    config = RunConfig(
        dt=0.01,
        stop_time=4.0,
        steps={"controller": 0.02},
        parameters={"plant": {"mc": 7.5}, "controller": {"K0_1": 3.0, "trajectory": 2}},
    )
    for name, component in components.items():
        (binding,) = component.parameterBindings
        (pset,) = binding.parameterValues
        read = {p.name: (float(p.value) if p.type == "Real" else int(p.value)) for p in pset.parameters}
        assert read == config.instance_parameters(name)  # exactly what the master sets: controller.Ts = 0.02
    assert {u.name: {a: getattr(u, a) for a in ("kg", "m", "s", "rad") if getattr(u, a)} for u in doc.units}["N.m"] == {
        "kg": 1,
        "m": 2,
        "s": -2,
    }

    root = ET.fromstring(document)
    experiment = root.find("ssd:DefaultExperiment", NS)
    assert experiment is not None
    assert (experiment.get("startTime"), experiment.get("stopTime")) == ("0", "4.0")
    ours = experiment.find("ssd:Annotations/ssc:Annotation[@type='org.mk-cosim']/mk:CoSimulation", NS)
    assert ours is not None
    assert (ours.get("baseStep"), ours.get("exchange")) == ("0.01", "gauss-seidel")
    assert [(c.get("name"), c.get("step"), c.get("stepParameter")) for c in ours] == [
        ("controller", "0.02", "Ts"),
        ("plant", "0.01", None),
    ]
    osp = experiment.find("ssd:Annotations/ssc:Annotation[@type='com.opensimulationplatform']", NS)
    assert osp is not None
    assert osp.find("osp:Algorithm/osp:FixedStepAlgorithm", NS).get("baseStepSize") == "0.01"  # type: ignore[union-attr]
    hints = {
        c.get("name"): c.find("ssd:Annotations/ssc:Annotation/osp:StepSizeHint", NS)
        for c in root.iter(f"{{{SSD_NS}}}Component")
    }
    assert {n: h.get("value") for n, h in hints.items() if h is not None} == {"plant": "0.01", "controller": "0.02"}


def test_write_refuses_an_existing_file_unless_replace(fmus: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "x.ssp"
    out.write_text("mine")
    with pytest.raises(ConfigError, match="exists"):
        ssp.write(RunConfig(), fmus, out, replace=False)
    assert out.read_text() == "mine"
    with pytest.raises(ConfigError, match="is not an SSP archive"):  # a file that is no SSP: never replaced
        ssp.write(RunConfig(), fmus, out, replace=True)
    assert out.read_text() == "mine"
    out.unlink()
    assert ssp.write(RunConfig(stop_time=1.0), fmus, out, replace=False) == out
    assert ssp.write(RunConfig(), fmus, out, replace=True) == out  # an SSP is
    assert b'stopTime="32.0"' in zipfile.ZipFile(out).read(ssp.SSD_NAME)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.ssp"]  # no temporary sibling left


def test_export_cli_force_and_warnings(
    fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "d.ssp"
    assert main(["export", "ssp", "--set", "controller.delay=0.005", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if line.startswith("cosim export ssp: warning: ")]
    assert any("controller.delay" in line and "t_next" in line for line in warnings), captured.err
    assert any("Jacobi" in line for line in warnings)
    assert f"wrote {out}" in captured.out
    before = out.read_bytes()

    assert main(["export", "ssp", "--set", "plant.mc=8", "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1
    assert err[0].startswith("cosim export ssp: error: ")
    assert "--force" in err[0]
    assert out.read_bytes() == before

    assert main(["export", "ssp", "--set", "plant.mc=8", "--out", str(out), "--force"]) == 0
    capsys.readouterr()
    tree = ET.fromstring(zipfile.ZipFile(out).read(ssp.SSD_NAME))
    mc = tree.find(".//ssd:Component[@name='plant']//ssv:Parameter[@name='mc']/ssv:Real", NS)
    assert mc is not None
    assert mc.get("value") == "8.0"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.ssp"]


def test_limitations_name_what_differs() -> None:
    texts = [limit.text for limit in ssp.limitations(RunConfig(exchange="jacobi"))]
    assert not any("Jacobi" in t or "t_next" in t or "one step size" in t for t in texts)  # nothing but fmpy's bindings
    assert len(texts) == 1
    assert "parameter_set" in texts[0]
    texts = [
        limit.text
        for limit in ssp.limitations(
            RunConfig(steps={"controller": 0.02}, parameters={"controller": {"jitter": 0.001}})
        )
    ]
    # libcosim: Jacobi, the jitter (as for its OSP configuration); FMPy: Jacobi, the jitter, one step, bindings
    assert len(texts) == 6
    assert sum(t.startswith("libcosim's SSP loader: ") for t in texts) == 2
    assert all("\n" not in t for t in texts)
    assert not any(limit.refuse for limit in ssp.limitations(RunConfig(parameters={"controller": {"delay": 0.005}})))


# -- cosim run SYSTEM ----------------------------------------------------------------------------


def test_run_of_the_export_equals_cosim_run_to_the_bit(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _run_cli(tmp_path / "ours", *OPTIONS) == 0
    assert _run_cli(tmp_path / "from-ssp", str(exported)) == 0
    unpacked = tmp_path / "unpacked"
    zipfile.ZipFile(exported).extractall(unpacked)
    assert _run_cli(tmp_path / "from-ssd", str(unpacked / ssp.SSD_NAME)) == 0
    assert _run_cli(tmp_path / "from-folder", str(unpacked)) == 0
    assert "no org.mk-cosim annotation" not in capsys.readouterr().out
    expected = (tmp_path / "ours" / "results.csv").read_bytes()
    assert len(expected) > 100_000
    assert (tmp_path / "from-ssp" / "results.csv").read_bytes() == expected
    assert (tmp_path / "from-ssd" / "results.csv").read_bytes() == expected
    assert (tmp_path / "from-folder" / "results.csv").read_bytes() == expected
    ours = json.loads((tmp_path / "ours" / "metrics.json").read_text())
    theirs = json.loads((tmp_path / "from-ssp" / "metrics.json").read_text())
    assert theirs["system"]["ssp"] == str(exported)
    assert len(theirs["system"]["sha256"]) == 64
    assert theirs["fmus"]["plant"]["path"] == f"{exported}:resources/MKRobotPlant.fmu"
    assert theirs["config"] == ours["config"]
    assert theirs["error_rms"] == ours["error_rms"]


def test_options_given_win_over_the_ssp(exported: Path, tmp_path: Path) -> None:
    changes = ["--set", "plant.mc=8", "--exchange", "jacobi", "--dt", "0.005", "--stop-time", "2"]
    assert _run_cli(tmp_path / "ssp", str(exported), *changes) == 0
    given = [*OPTIONS[:-2], *changes]  # OPTIONS without its --stop-time, then the changes (--set mc again wins)
    given.remove("plant.mc=7.5")
    given.remove("--set")
    assert _run_cli(tmp_path / "ours", *given) == 0
    assert (tmp_path / "ssp" / "results.csv").read_bytes() == (tmp_path / "ours" / "results.csv").read_bytes()
    metrics = json.loads((tmp_path / "ssp" / "metrics.json").read_text())
    assert metrics["config"]["parameters"]["plant"] == {"mc": 8.0}
    assert metrics["config"]["steps"] == {"controller": 0.02}  # the SSP's, in seconds: with --dt 0.005, 4 base steps


def test_an_edited_parameter_runs_with_the_new_value(exported: Path, tmp_path: Path) -> None:
    def edit(root: ET.Element) -> None:
        (value,) = root.findall(".//ssd:Component[@name='plant']//ssv:Parameter[@name='mc']/ssv:Real", NS)
        value.set("value", "8.25")

    edited = _edited(exported, tmp_path / "edited.ssp", edit)
    assert _run_cli(tmp_path / "edited", str(edited)) == 0
    options = [o.replace("plant.mc=7.5", "plant.mc=8.25") for o in OPTIONS]
    assert _run_cli(tmp_path / "ours", *options) == 0
    assert _run_cli(tmp_path / "unedited", str(exported)) == 0
    result = (tmp_path / "edited" / "results.csv").read_bytes()
    assert result == (tmp_path / "ours" / "results.csv").read_bytes()
    assert result != (tmp_path / "unedited" / "results.csv").read_bytes()  # the edit took effect


def test_a_removed_connection_is_not_made(exported: Path, tmp_path: Path, fmus: dict[str, Path]) -> None:
    def edit(root: ET.Element) -> None:
        connections = root.find("ssd:System/ssd:Connections", NS)
        assert connections is not None
        (theta,) = [c for c in connections if c.get("startConnector") == "theta"]
        connections.remove(theta)

    edited = _edited(exported, tmp_path / "edited.ssp", edit)
    assert _run_cli(tmp_path / "edited", str(edited)) == 0
    data = np.loadtxt(tmp_path / "edited" / "results.csv", delimiter=",", skiprows=1)

    # the same run by the library master, its System built here (not by the SSP reader)
    without = System(
        name="MK",
        description=MK.description,
        components=MK.components,
        connections=tuple(c for c in MK.connections if c != Connection("plant.theta", "controller.theta")),
        order=MK.order,
        step_parameters=MK.step_parameters,
        rules=MK.rules,
    )
    assert len(without.connections) == 9
    config = RunConfig(
        dt=0.01,
        stop_time=4.0,
        steps={"controller": 0.02},
        parameters={"plant": {"mc": 7.5}, "controller": {"K0_1": 3.0, "trajectory": 2}},
        system=without,
    )
    sim = run(config, fmus).simulation
    assert np.array_equal(data, sim.data)  # to the bit (the CSV's 17 digits read back exactly)
    full = run(RunConfig(**{**config.to_dict()}), fmus).simulation
    assert not np.array_equal(sim.data, full.data)  # the connection mattered
    assert np.all(sim.column("controller.theta") == 0.0)  # the input left at its start value


def test_without_our_annotation_the_defaults_are_said(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def edit(root: ET.Element) -> None:
        annotations = root.find("ssd:DefaultExperiment/ssd:Annotations", NS)
        assert annotations is not None
        (ours,) = [a for a in annotations if a.get("type") == ssp.ANNOTATION_TYPE]
        annotations.remove(ours)

    edited = _edited(exported, tmp_path / "plain.ssp", edit)
    assert _run_cli(tmp_path / "plain", str(edited)) == 0
    out = capsys.readouterr().out
    assert "no org.mk-cosim annotation: dt = 0.01 s (osp:FixedStepAlgorithm)" in out
    assert "controller step = 0.02 s from its bound Ts" in out
    # the defaults are what OPTIONS say anyway (gauss-seidel, controller first): the same run
    assert _run_cli(tmp_path / "ours", *OPTIONS) == 0
    assert (tmp_path / "plain" / "results.csv").read_bytes() == (tmp_path / "ours" / "results.csv").read_bytes()
    # a default the options give is not reported
    assert _run_cli(tmp_path / "jacobi", str(edited), "--exchange", "jacobi", "--stop-time", "0.1") == 0
    said = capsys.readouterr().out.splitlines()[0]
    assert "dt = 0.01 s" in said
    assert "exchange" not in said


def test_a_binding_to_an_ssv_file_is_read(exported: Path, tmp_path: Path) -> None:
    tree = _ssd(exported)
    binding = tree.getroot().find(f"{_PLANT}/ssd:ParameterBindings/ssd:ParameterBinding", NS)
    assert binding is not None
    values = binding.find("ssd:ParameterValues", NS)
    assert values is not None
    (pset,) = list(values)
    binding.remove(values)
    binding.set("source", "resources/plant.ssv")
    edited = _rezip(exported, tmp_path / "ssv.ssp", ET.tostring(tree.getroot(), xml_declaration=True, encoding="UTF-8"))
    with zipfile.ZipFile(edited, "a") as zf:
        zf.writestr("resources/plant.ssv", ET.tostring(pset, xml_declaration=True, encoding="UTF-8"))
    from fmpy.ssp.ssd import read_ssd

    (read,) = [c for c in read_ssd(str(edited)).system.elements if c.name == "plant"]
    assert [(p.name, p.value) for p in read.parameterBindings[0].parameterValues[0].parameters] == [("mc", "7.5")]
    assert _run_cli(tmp_path / "ssv", str(edited)) == 0
    assert _run_cli(tmp_path / "ours", *OPTIONS) == 0
    assert (tmp_path / "ssv" / "results.csv").read_bytes() == (tmp_path / "ours" / "results.csv").read_bytes()


# -- other SSP runners on the export -------------------------------------------------------------


@pytest.mark.libcosimpy
@pytest.mark.parametrize(
    ("form", "controller_step", "dt"), [("ssd", 0.01, 0.01), ("ssp", 0.02, 0.01), ("ssp", 0.00021, 7e-05)]
)
def test_libcosim_runs_the_export_like_our_jacobi_master(
    fmus: dict[str, Path], tmp_path: Path, form: str, controller_step: float, dt: float
) -> None:
    """OSP libcosim loads the exported SSP (unpacked, and the archive itself) and runs it as our Jacobi master.

    Multi-rate too: the controller at 0.02 s from its ``osp:StepSizeHint``; and at 3 x 70 us, whose
    product 3 * 7e-05 libcosim reads as 209999 ns, every 2 base steps, unless the hint is written as
    the double that reads as 3 x 70000 ns (once it was: the controller then missed every third sample).
    """
    from libcosimpy.CosimEnums import CosimExecutionState
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    stop = 32.0 if dt == 0.01 else 0.042  # 600 base steps of 70 us
    steps = {"controller": controller_step}
    config = RunConfig(dt=dt, stop_time=stop, parameters=PAPER, steps=steps, exchange="jacobi")
    archive = ssp.write(config, fmus, tmp_path / "MK.ssp", replace=False)
    path = archive
    if form == "ssd":
        zipfile.ZipFile(archive).extractall(tmp_path / "unpacked")
        path = tmp_path / "unpacked" / ssp.SSD_NAME

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(path))
    index = {s.name.decode(): s.index for s in execution.slave_infos()}
    assert sorted(index) == ["controller", "plant"]
    refs = {n: {v.name.decode(): v.reference for v in execution.slave_variables(i)} for n, i in index.items()}
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    wanted = [refs["plant"][v] for v in ("x", "y", "theta")]
    rows = []
    for _ in range(config.n_steps):  # every base step observed
        assert execution.step(1)
        rows.append(observer.last_real_values(index["plant"], wanted))
    assert execution.status().state != CosimExecutionState.ERROR.value
    # the bindings reached the FMUs: Ts from the controller's step, and the parameter set
    assert observer.last_real_values(index["controller"], [refs["controller"][p] for p in ("Ts", "K0_1", "e")]) == [
        config.instance_parameters("controller")["Ts"],  # 3 * 7e-05 is 0.00020999999999999998
        3.0,
        0.35,
    ]
    assert observer.last_real_values(index["plant"], [refs["plant"]["mc"]]) == [7.5]
    # the controller stepped at its Ts: every sampling instant sampled, none stepped past
    counters = [refs["controller"][v] for v in ("n_samples", "n_missed")]
    counts = observer.last_integer_values(index["controller"], counters)
    assert counts == [round(stop / controller_step), 0]
    theirs = np.array(rows)
    sim = run(config, fmus).simulation
    ours = np.column_stack([sim.column(f"plant.{v}") for v in ("x", "y", "theta")])[1:]
    # libcosim's time is integer ns turned into a double: the reference sees t to ~1e-16 s, not bit-equal
    # (measured: 1e-13 over the 32 s, theta; 2e-14 m in x, y)
    np.testing.assert_allclose(theirs, ours, rtol=0, atol=1e-12)
    gauss_seidel = run(RunConfig(**{**config.to_dict(), "exchange": "gauss-seidel"}), fmus).simulation
    # it is Jacobi, not ours: Gauss-Seidel lies far outside the tolerance above (measured 6e-7 m in 42 ms)
    assert np.abs(gauss_seidel.column("plant.x")[1:] - theirs[:, 0]).max() > 1000 * 1e-12
    # libcosim loaded the FMU binaries itself: release PythonFMU's state as cosim.fmu does, before
    # libcosim unloads them (see tests/other_hosts.py)
    assert release_pythonfmu_state() >= 2
    del execution, observer
    gc.collect()


def _max_time_drift(dt: float, n: int) -> float:
    """Largest |t - k dt| of a time kept as ``t += dt`` (as FMPy's ``simulate_ssp`` keeps it) over ``n`` steps."""
    t, worst = 0.0, 0.0
    for k in range(1, n + 1):
        t += dt
        worst = max(worst, abs(t - k * dt))
    return worst


def test_fmpy_ssp_runner_runs_the_export_as_our_jacobi_master(
    fmus: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """FMPy's ``simulate_ssp``: Jacobi (all step, then the connections), one step size, time kept as ``t += h``.

    It applies neither the SSD's parameter bindings nor its DefaultExperiment: the
    parameters go in as its ``parameter_set`` (named ``component.parameter``, as
    ``set_parameters`` matches them), the stop time and step as arguments.
    """
    import fmpy.ssp.simulation as simulation
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

    # fmpy frees each FMU, which unloads its library: release PythonFMU's state first (tests/other_hosts.py)
    free = simulation.free_fmu
    monkeypatch.setattr(simulation, "free_fmu", lambda component: (release_pythonfmu_state(), free(component)))

    config = RunConfig(parameters=PAPER, exchange="jacobi")
    archive = ssp.write(config, fmus, tmp_path / "MK.ssp", replace=False)
    doc = read_ssd(str(archive))
    bound = [
        Parameter(name=f"{c.name}.{p.name}", type=p.type, value=p.value)
        for c in doc.system.elements
        for b in c.parameterBindings
        for s in b.parameterValues
        for p in s.parameters
    ]
    assert {p.name for p in bound} == {"plant.mc", "controller.K0_1", "controller.e", "controller.Ts"}
    result = simulation.simulate_ssp(
        str(archive), stop_time=32.0, step_size=0.01, parameter_set=ParameterSet(name="MK", parameters=bound)
    )
    assert len(result) == config.n_steps  # a row after each step (labelled with the step's start)
    theirs = np.column_stack([result[f"plant.{v}"] for v in ("x", "y", "theta")])
    sim = run(config, fmus).simulation
    ours = np.column_stack([sim.column(f"plant.{v}") for v in ("x", "y", "theta")])[1:]
    # its communication points drift from k·dt by up to 2.2e-12 s over 3200 steps (t += h, computed here);
    # the robot moves at ~0.5 m/s and turns at ~0.2 rad/s, so ~1e-12 m; measured 1.0e-12 m in x, y and 3.8e-12
    # rad in theta. 50 times the drift leaves room for the closed loop and is 1e6 below the Jacobi-GS gap
    drift = _max_time_drift(0.01, config.n_steps)
    assert 1e-12 < drift < 1e-11
    np.testing.assert_allclose(theirs, ours, rtol=0, atol=50 * drift)
    gauss_seidel = run(RunConfig(**{**config.to_dict(), "exchange": "gauss-seidel"}), fmus).simulation
    assert np.abs(gauss_seidel.column("plant.x")[1:] - theirs[:, 0]).max() > 1e-6

    # without arguments it runs 1 s in steps of 0.01 s with the FMUs' own start values, not the bindings
    short = simulation.simulate_ssp(str(archive))
    assert len(short) == 100
    default = run(RunConfig(stop_time=1.0, exchange="jacobi"), fmus).simulation
    np.testing.assert_allclose(short["plant.x"], default.column("plant.x")[1:], rtol=0, atol=50 * drift)
    assert np.abs(short["plant.x"] - sim.column("plant.x")[1:101]).max() > 1e-6


# -- bad input -----------------------------------------------------------------------------------


def _set(xpath: str, attribute: str, value: str | None) -> Callable[[ET.Element], None]:
    def edit(root: ET.Element) -> None:
        (el,) = root.findall(xpath, NS)
        if value is None:
            del el.attrib[attribute]
        else:
            el.set(attribute, value)

    return edit


_X_CONNECTION = "ssd:System/ssd:Connections/ssd:Connection[@startConnector='x']"
_U1_CONNECTION = "ssd:System/ssd:Connections/ssd:Connection[@startConnector='u1']"
_PLANT = "ssd:System/ssd:Elements/ssd:Component[@name='plant']"
_MC = (
    f"{_PLANT}/ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet/ssv:Parameters"
    "/ssv:Parameter[@name='mc']"
)


def _ssv_source(source: str) -> Callable[[ET.Element], None]:
    """The plant's binding read from ``source`` instead of its inline values."""

    def edit(root: ET.Element) -> None:
        binding = root.find(f"{_PLANT}/ssd:ParameterBindings/ssd:ParameterBinding", NS)
        assert binding is not None
        binding.remove(binding.find("ssd:ParameterValues", NS))  # type: ignore[arg-type]
        binding.set("source", source)

    return edit


#: An edit of the SSD, and the words the one line of the error must have.
EDITS = {
    "schema": (_set(_PLANT, "source", None), ["fails the SSP 1.0 schema", "ssd:Component", "source"]),
    "unknown component": (
        _set(_X_CONNECTION, "endElement", "controler"),
        ["ssd:Connection plant.x -> controler.x", "'controler' is no component"],
    ),
    "unknown variable": (
        _set(_X_CONNECTION, "endConnector", "xx"),
        ["ssd:Connection plant.x -> controller.xx", "no variable"],
    ),
    "units": (
        _set(_X_CONNECTION, "endConnector", "theta"),
        ["ssd:Connection plant.x (Real, m) -> controller.theta (Real, rad)", "unit"],
    ),
    "types": (
        _set(_U1_CONNECTION, "startConnector", "n_samples"),
        ["ssd:Connection controller.n_samples (Integer, None) -> plant.u1", "type"],
    ),
    "unknown parameter": (_set(_MC, "name", "mass"), ["ssv:Parameter plant.mass", "no parameter of MKRobotPlant"]),
    "not MK": (_set(_PLANT, "name", "robot"), ["cosim run runs the MK system", "robot"]),
    "swapped model": (
        _set(_PLANT, "source", "resources/MKRobotController.fmu"),
        ["ssd:Component 'plant'", "model identifier is MKRobotController, not MKRobotPlant"],
    ),
    "system bindings": (
        lambda root: root.find("ssd:System", NS).insert(  # type: ignore[union-attr]
            0, root.find(f"{_PLANT}/ssd:ParameterBindings", NS)
        ),
        ["ssd:System has ssd:ParameterBindings"],
    ),
    "not a number": (
        _set(f"{_MC}/ssv:Real", "value", "abc"),
        ["ssd:ParameterBinding of plant line", "'abc' is not a valid value of the atomic type 'xs:double'"],
    ),
    "rejected value": (
        _set(f"{_MC}/ssv:Real", "value", "-1"),
        ["ssv:Parameter plant.mc: plant.mc = -1.0 is not allowed"],
    ),
    "component twice": (  # once the last one silently won
        lambda root: root.find("ssd:System/ssd:Elements", NS).append(  # type: ignore[union-attr]
            copy.deepcopy(root.find(_PLANT, NS))
        ),
        ["ssd:Component 'plant' is declared twice"],
    ),
    "ssv outside": (  # a parameter file beside the archive, not in it: once read and applied
        _ssv_source("../outside.ssv"),
        ["ssd:ParameterBinding of plant", "source '../outside.ssv' is outside the SSP's folder"],
    ),
    "ssv absolute": (
        _ssv_source("file:///etc/passwd"),
        ["ssd:ParameterBinding of plant", "source 'file:///etc/passwd' is no relative path"],
    ),
}


def _bad_archive(kind: str, exported: Path, tmp_path: Path) -> tuple[Path, list[str]]:
    if kind == "missing path":
        return tmp_path / "nothing.ssp", ["'" + str(tmp_path / "nothing.ssp") + "' does not exist"]
    if kind == "not a zip":
        bad = tmp_path / "text.ssp"
        bad.write_text("<ssd/>")
        return bad, ["not a zip archive"]
    if kind == "no ssd":
        return _rezip(exported, tmp_path / "bare.ssp", drop=ssp.SSD_NAME), ["has no SystemStructure.ssd"]
    if kind == "malformed":
        text = zipfile.ZipFile(exported).read(ssp.SSD_NAME)
        broken = text.replace(b"</ssd:Connections>", b"</ssd:Connection>", 1)
        line = text[: text.index(b"</ssd:Connections>")].count(b"\n") + 1
        return _rezip(exported, tmp_path / "broken.ssp", broken), ["malformed XML", f"line {line}"]
    if kind == "missing fmu":
        bad = _rezip(exported, tmp_path / "nofmu.ssp", drop="resources/MKRobotPlant.fmu")
        return bad, ["ssd:Component 'plant'", "source 'resources/MKRobotPlant.fmu' is not in the archive"]
    edit, words = EDITS[kind]
    if kind == "ssv outside":  # a valid parameter set where the source points, beside the archive
        values = zipfile.ZipFile(exported).read(ssp.SSD_NAME)
        root = ET.fromstring(values)
        pset = root.find(f"{_MC}/../..", NS)
        assert pset is not None
        (tmp_path / "outside.ssv").write_bytes(ET.tostring(pset, xml_declaration=True, encoding="UTF-8"))
    return _edited(exported, tmp_path / "edited.ssp", edit), words


@pytest.mark.parametrize("kind", ["missing path", "not a zip", "no ssd", "malformed", "missing fmu", *EDITS])
def test_bad_ssp_is_one_line_exit_2_nothing_written(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    bad, words = _bad_archive(kind, exported, tmp_path)
    out = tmp_path / "out"
    assert _run_cli(out, str(bad)) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("cosim run: error: ")
    for word in words:
        assert word in lines[0], lines[0]
    assert not out.exists()
    assert "Traceback" not in captured.err + captured.out


def _hostile_entries(name: str) -> list[zipfile.ZipInfo]:
    """Archive entries that would land outside the folder they are extracted into."""
    link = zipfile.ZipInfo(name.replace("evil", "link"))
    link.external_attr = (stat.S_IFLNK | 0o777) << 16
    return [zipfile.ZipInfo(f"../{name}"), zipfile.ZipInfo(f"/tmp/{name}"), zipfile.ZipInfo(f"C:{name}"), link]


@pytest.mark.parametrize("entry", range(4), ids=["dotdot", "absolute", "drive", "symlink"])
def test_an_ssp_with_an_entry_outside_its_folder_is_refused(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], entry: int
) -> None:
    info = _hostile_entries("evil-ssp.txt")[entry]
    bad = tmp_path / "hostile.ssp"
    with zipfile.ZipFile(exported) as src, zipfile.ZipFile(bad, "w") as dst:
        for member in src.infolist():
            dst.writestr(member, src.read(member))
        dst.writestr(info, b"/etc/passwd" if entry == 3 else b"owned")
    assert _run_cli(tmp_path / "out", str(bad)) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"cosim run: error: {bad}: entry {info.filename!r} ")
    assert "nothing extracted" in line
    assert not (tmp_path / "out").exists()
    assert not (tmp_path.parent / "evil-ssp.txt").exists()
    assert not Path("/tmp/evil-ssp.txt").exists()


@pytest.mark.parametrize("entry", range(4), ids=["dotdot", "absolute", "drive", "symlink"])
def test_an_fmu_with_an_entry_outside_its_folder_is_refused(
    exported: Path, fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], entry: int
) -> None:
    info = _hostile_entries("evil-fmu.txt")[entry]
    hostile = io.BytesIO()
    with zipfile.ZipFile(fmus["plant"]) as src, zipfile.ZipFile(hostile, "w") as dst:
        for member in src.infolist():
            dst.writestr(member, src.read(member))
        dst.writestr(info, b"/etc/passwd" if entry == 3 else b"owned")
    fmu = tmp_path / "hostile.fmu"
    fmu.write_bytes(hostile.getvalue())

    # the library: an FMU opened for a sweep or a run (cosim.fmu), refused before it is read or extracted
    with pytest.raises(ConfigError, match="nothing extracted"):
        ExtractedFmu(fmu, tmp_path / "extracted")
    assert not (tmp_path / "extracted").exists()
    with pytest.raises(ConfigError, match="nothing extracted"):
        run(RunConfig(stop_time=0.1), {"plant": fmu, "controller": fmus["controller"]})

    # in an SSP: cosim run names the component
    bad = tmp_path / "hostile.ssp"
    with zipfile.ZipFile(exported) as src, zipfile.ZipFile(bad, "w") as dst:
        for member in src.infolist():
            data = hostile.getvalue() if member.filename == "resources/MKRobotPlant.fmu" else src.read(member)
            dst.writestr(member, data)
    assert _run_cli(tmp_path / "out", str(bad)) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert "ssd:Component 'plant'" in line
    assert repr(info.filename) in line
    assert not (tmp_path / "out").exists()
    assert not (tmp_path.parent / "evil-fmu.txt").exists()
    assert not Path("/tmp/evil-fmu.txt").exists()
