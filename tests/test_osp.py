"""``cosim export osp``: the OspSystemStructure.xml that OSP libcosim runs like our Jacobi master.

libcosim (via libcosimpy) loads the exported folder itself, ``from_osp_config_file``:
its own parser and schema are the proof that the XML is what it reads.  Every row
of its run is compared with ours; a system of two robots shows the export is
generic over the :class:`cosim.system.System` and that paths with spaces work.
"""

from __future__ import annotations

import gc
import shutil
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pytest
from other_hosts import release_pythonfmu_state

from cosim import osp
from cosim.cli import main
from cosim.config import RunConfig
from cosim.experiment import run
from cosim.mk_system import CONTROLLER, FEEDBACK_SIGNALS, MK, PLANT, TORQUES
from cosim.system import Component, Connection, Rules, StepParameter, System

POSE = ("x", "y", "theta")
#: Non-default parameters that change the path visibly (checked in the test).
PARAMETERS = {"plant": {"mc": 7.5}, "controller": {"K0_1": 3.0, "e": 0.35}}
NS = f"{{{osp.NAMESPACE}}}"
#: libcosim's time is integer nanoseconds turned into a double (k·10⁷ ns / 1e9 s), ours k·dt: the
#: FMUs see times that differ by an ulp or so (~1e-17 s at 32 s), which the closed loop carries
#: into the pose at ~1e-13 m (measured: 1.0e-13 single-rate, 2.1e-13 multi-rate); bit equality is not expected.
ATOL = 1e-12
#: With odometry feedback the controller integrates the wheel angles open loop (~100 rad after 32 s,
#: an ulp ~1e-14 rad) and carries the same time round-off further: measured 6.4e-12 m / rad at most
#: (robot b below), 1.8e-12 at the default pose; a wrong connection or value differs by > 1e-3.
ODOMETRY_ATOL = 1e-11


def _libcosim(folder: Path, plants: Sequence[str], n_steps: int) -> dict[str, np.ndarray]:
    """Run the exported ``folder`` in libcosim one base step at a time: each plant's x, y, theta after every step."""
    from libcosimpy.CosimEnums import CosimExecutionState
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_osp_config_file(str(folder))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    wanted = {}
    for name in plants:
        index = execution.slave_index_from_instance_name(name)
        refs = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
        wanted[name] = (index, [refs[v] for v in POSE])
    rows: dict[str, list[list[float]]] = {name: [] for name in plants}
    for _ in range(n_steps):
        assert execution.step(1)
        for name, (index, refs) in wanted.items():
            rows[name].append(observer.last_real_values(index, refs))
    assert execution.status().state != CosimExecutionState.ERROR.value
    # libcosim loaded the FMU binaries itself: release PythonFMU's state before it unloads them
    # (tests/other_hosts.py), or they touch freed memory then or when pytest exits
    assert release_pythonfmu_state() >= 2  # its plant and controller binaries (and any left by earlier tests)
    del execution, observer
    gc.collect()
    return {name: np.array(r) for name, r in rows.items()}


def _ours(config: RunConfig, fmus: Mapping[str, Path], plant: str = "plant") -> np.ndarray:
    """Our master's x, y, theta of ``plant`` from the row after t = 0 (libcosim's observer sees no t = 0)."""
    sim = run(config, fmus).simulation
    assert sim.status == "ok"
    return np.column_stack([sim.column(f"{plant}.{v}") for v in POSE])[1:]


def _document(folder: Path) -> ET.Element:
    return ET.parse(folder / osp.CONFIG_FILE).getroot()


def _initial_values(root: ET.Element, simulator: str) -> dict[str, tuple[str, str]]:
    """``{variable: (type, value text)}`` of ``simulator``'s InitialValues."""
    found = root.find(f"{NS}Simulators/{NS}Simulator[@name='{simulator}']")
    assert found is not None
    return {
        item.attrib["variable"]: (item[0].tag.removeprefix(NS), item[0].attrib["value"])
        for item in found.iter(f"{NS}InitialValue")
    }


@pytest.mark.libcosimpy
@pytest.mark.parametrize(
    ("dt", "controller_step", "stop_time"),
    [
        (0.01, 0.01, None),  # the paper's run: 32 s
        (0.005, 0.02, None),  # multi-rate: the plant every base step, the controller (Ts = 0.02) every 4th
        # a step that n·dt would lose a nanosecond of in libcosim (3 × 7e-05 s: 209999 ns, every 2nd base step)
        (7e-05, 0.00021, 0.042),
    ],
    ids=["paper", "multi-rate", "nanoseconds"],
)
def test_libcosim_runs_the_export_like_our_jacobi_master(
    fmus: dict[str, Path], tmp_path: Path, dt: float, controller_step: float, stop_time: float | None
) -> None:
    config = RunConfig(
        dt=dt, stop_time=stop_time, steps={"controller": controller_step}, parameters=PARAMETERS, exchange="jacobi"
    )
    folder = osp.write(config, fmus, tmp_path / "MK-osp", replace=False)
    assert osp.limitations(config) == []  # nothing libcosim does differently: the run below shows it
    root = _document(folder)
    assert root.findtext(f"{NS}BaseStepSize") == repr(dt)
    assert root.findtext(f"{NS}EndTime") == repr(config.resolved_stop_time)
    assert _initial_values(root, "controller")["Ts"] == ("Real", repr(config.step_counts["controller"] * dt))
    theirs = _libcosim(folder, ["plant"], config.n_steps)["plant"]
    ours = _ours(config, fmus)
    assert theirs.shape == ours.shape == (config.n_steps, 3)
    np.testing.assert_allclose(theirs, ours, rtol=0, atol=ATOL)
    if stop_time is None:  # the parameters exported matter: without them the path is another
        default = _ours(RunConfig(dt=dt, steps={"controller": controller_step}, exchange="jacobi"), fmus)
        assert np.abs(default - ours).max() > 0.01


@pytest.mark.libcosimpy
def test_libcosim_holds_a_slower_plants_torque_over_its_whole_step_so_the_export_refuses(
    fmus: dict[str, Path], tmp_path: Path
) -> None:
    # our master cuts the plant's 0.02 s steps at the controller's samples every 0.01 s; libcosim does not
    config = RunConfig(steps={"plant": 0.02}, parameters=PARAMETERS, exchange="jacobi")
    [limit] = osp.limitations(config)
    assert limit.refuse
    assert "plant step 0.02 s does not divide the controller step 0.01 s" in limit.text
    folder = osp.write(config, fmus, tmp_path / "MK-osp", replace=False)  # what --force writes
    theirs = _libcosim(folder, ["plant"], config.n_steps)["plant"]
    assert np.abs(theirs - _ours(config, fmus)).max() > 1e-3  # measured 0.077 m: a refusal, not a warning


@pytest.mark.libcosimpy
@pytest.mark.parametrize(
    ("controller", "lag", "late"),
    [({}, 1, 0), ({"delay": 0.004}, 2, 0), ({"jitter": 0.005}, 1, 1)],
    ids=["periodic", "delay", "jitter"],
)
def test_what_libcosim_does_with_the_controllers_samples(
    fmus: dict[str, Path], tmp_path: Path, controller: dict[str, float], lag: int, late: int
) -> None:
    """What the limitations tell the user: libcosim samples on the grid, ``late`` steps late, and the torque
    of a sample taken at t_k acts on the plant from t_k + lag·Ts (Jacobi: 1; a delay: 2).

    Row r of libcosim's observer is the state after the step [t_r, t_r+1): the controller's
    ``u1_cmd`` is the law's command of its latest sample, ``n_samples`` counts them, the plant's
    input ``u1`` is the torque it applied over that step.
    """
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    config = RunConfig(stop_time=2.0, parameters={"controller": controller})
    assert [limit.refuse for limit in osp.limitations(config)] == [False, *([True] if controller else [])]
    folder = osp.write(config, fmus, tmp_path / "MK-osp", replace=False)  # what --force writes
    execution = CosimExecution.from_osp_config_file(str(folder))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    plant, ctrl = (execution.slave_index_from_instance_name(n) for n in ("plant", "controller"))
    ref = {i: {v.name.decode(): v.reference for v in execution.slave_variables(i)} for i in (plant, ctrl)}
    applied, commanded, samples = [], [], []
    for _ in range(config.n_steps):
        assert execution.step(1)
        applied.append(observer.last_real_values(plant, [ref[plant]["u1"]])[0])
        commanded.append(observer.last_real_values(ctrl, [ref[ctrl]["u1_cmd"]])[0])
        samples.append(observer.last_integer_values(ctrl, [ref[ctrl]["n_samples"]])[0])
    assert release_pythonfmu_state() >= 2
    del execution, observer
    gc.collect()
    # the sample due at k·Ts + j_k is taken at the first step start at or after it: late grid steps late
    assert samples == [r + 1 - late for r in range(config.n_steps)]
    u_max = MK.component("controller").defaults()["u_max"]
    torque = np.clip(commanded, -u_max, u_max)  # what the ideal DAC puts out: the clipped command
    assert np.abs(torque[:-lag]).min() < u_max  # not all saturated: the torques tell the steps apart
    np.testing.assert_array_equal(np.array(applied)[lag:], torque[:-lag])
    assert not np.array_equal(np.array(applied)[lag + 1 :], torque[: -lag - 1])


def _robot_connections(robot: str) -> tuple[Connection, ...]:
    plant, controller = f"plant_{robot}", f"controller_{robot}"
    return (
        *(Connection(f"{plant}.{v}", f"{controller}.{v}") for v in FEEDBACK_SIGNALS),
        *(Connection(f"{controller}.{u}", f"{plant}.{u}") for u in TORQUES),
    )


TWO_ROBOTS = System(
    name="two MK robots",
    description="two MK robots, each with its own controller, not connected to each other",
    components=tuple(
        Component(f"{kind.name}_{robot}", kind.model, kind.module, kind.variables)
        for robot in "ab"
        for kind in (PLANT, CONTROLLER)
    ),
    connections=(*_robot_connections("a"), *_robot_connections("b")),
    order=("controller_a", "plant_a", "controller_b", "plant_b"),
    step_parameters=(StepParameter("controller_a", "Ts"), StepParameter("controller_b", "Ts")),
    rules=Rules(
        stop_time=lambda values: 32.0, check=lambda config: None, metrics=lambda sim, v: {}, summary=lambda v: {}
    ),
)

#: Start poses (x0 [m], y0 [m], theta0 [rad]) and feedback of each robot.  The controller's x0, y0,
#: theta0 are the pose its odometry starts from (feedback = 1, odometry); with feedback = 0
#: (ideal) it reads the pose from the plant.  Robot b runs on odometry, so its x0 matters.
ROBOTS = {"a": ((0.3, -0.2, 0.5), 0), "b": ((-0.5, 0.4, -1.0), 1)}


def _robot_parameters(robot: str) -> dict[str, dict[str, float | int]]:
    (x0, y0, theta0), feedback = ROBOTS[robot]
    pose = {"x0": x0, "y0": y0, "theta0": theta0}
    return {"plant": pose, "controller": {**pose, "feedback": feedback}}


@pytest.mark.libcosimpy
def test_two_robots_in_libcosim_each_run_as_its_own_single_run(fmus: dict[str, Path], tmp_path: Path) -> None:
    place = tmp_path / "FMUs with spaces"
    place.mkdir()
    plant, controller = place / "MK plant.fmu", place / "MK controller.fmu"
    shutil.copyfile(fmus["plant"], plant)
    shutil.copyfile(fmus["controller"], controller)
    parameters = {f"{kind}_{r}": values for r in ROBOTS for kind, values in _robot_parameters(r).items()}
    config = RunConfig(parameters=parameters, exchange="jacobi", system=TWO_ROBOTS)
    given = {f"{kind}_{r}": path for r in ROBOTS for kind, path in (("plant", plant), ("controller", controller))}
    out = tmp_path / "an export with spaces" / "two robots"
    out.parent.mkdir()
    folder = osp.write(config, given, out, replace=False)
    assert sorted(p.name for p in folder.iterdir()) == ["MK controller.fmu", "MK plant.fmu", osp.CONFIG_FILE]
    root = _document(folder)
    sources = {s.attrib["name"]: s.attrib["source"] for s in root.iter(f"{NS}Simulator")}
    assert sources == {
        "plant_a": "MK%20plant.fmu",
        "controller_a": "MK%20controller.fmu",
        "plant_b": "MK%20plant.fmu",
        "controller_b": "MK%20controller.fmu",
    }
    assert _initial_values(root, "controller_b")["feedback"] == ("Integer", "1")
    assert len(root.findall(f"{NS}Connections/{NS}VariableConnection")) == 2 * (len(FEEDBACK_SIGNALS) + len(TORQUES))
    theirs = _libcosim(folder, ["plant_a", "plant_b"], config.n_steps)
    for robot in ROBOTS:
        single = RunConfig(parameters=_robot_parameters(robot), exchange="jacobi")
        alone = _libcosim(
            osp.write(single, fmus, tmp_path / f"robot {robot}", replace=False), ["plant"], single.n_steps
        )
        # independent: libcosim gives each robot the same times and inputs as alone, so the same doubles
        np.testing.assert_array_equal(theirs[f"plant_{robot}"], alone["plant"])
        np.testing.assert_allclose(
            alone["plant"], _ours(single, fmus), rtol=0, atol=ODOMETRY_ATOL if robot == "b" else ATOL
        )
    # both settle on the one reference circle: they differ while they get there
    assert np.abs(theirs["plant_a"] - theirs["plant_b"]).max() > 0.1


def test_limitations_of_libcosims_fixed_step_algorithm() -> None:
    assert osp.limitations(RunConfig(exchange="jacobi")) == []
    assert osp.limitations(RunConfig(dt=0.005, steps={"controller": 0.01}, exchange="jacobi")) == []
    [warning] = osp.limitations(RunConfig())
    assert not warning.refuse
    assert "Jacobi" in warning.text
    assert "cosim run --exchange jacobi with the same options" in warning.text
    delay = osp.limitations(RunConfig(parameters={"controller": {"delay": 0.004}}))
    assert [limit.refuse for limit in delay] == [False, True]
    assert "controller.delay = 0.004 s" in delay[1].text
    assert "t_k + 2 x 0.01 s" in delay[1].text
    [jitter] = osp.limitations(RunConfig(parameters={"controller": {"jitter": 0.002}}, exchange="jacobi"))
    assert jitter.refuse
    assert "controller.jitter = 0.002 s" in jitter.text
    assert "next grid point" in jitter.text
    # 1/300 s is 3333333.33 ns: libcosim would step 3333333 ns
    [ns] = osp.limitations(RunConfig(dt=1 / 300, stop_time=1.0, exchange="jacobi"))
    assert ns.refuse
    assert "not a whole number of nanoseconds" in ns.text
    assert all("\n" not in limit.text for limit in [*delay, jitter, ns])  # one line each on stderr


def test_step_sizes_read_by_libcosim_as_whole_base_steps() -> None:
    # libcosim: max(1, trunc(stepSize·1e9) // trunc(BaseStepSize·1e9)), from the texts written
    config = RunConfig(dt=7e-05, stop_time=0.042, steps={"controller": 0.00021}, exchange="jacobi")
    assert int(3 * 7e-05 * 1e9) == 209999  # what n·dt would give: every 2nd base step
    step = float(repr(osp.step_size(config, "controller")))
    assert int(step * 1e9) == 210000


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _export(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, list[str]]:
    code = main(["export", "osp", *args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err.splitlines()


@pytest.mark.pythonfmu_binary
def test_cli_export_osp(fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "MK osp"
    code, stdout, err = _export(capsys, "--exchange", "jacobi", "--set", "plant.mc=7.5", "--out", str(out))
    assert (code, err) == (0, [])
    assert stdout == f"cosim export osp: wrote {out}\n"
    first = _files(out)
    assert sorted(first) == ["MKRobotController.fmu", "MKRobotPlant.fmu", osp.CONFIG_FILE]
    assert first["MKRobotPlant.fmu"] == fmus["plant"].read_bytes()
    assert _initial_values(_document(out), "plant") == {"mc": ("Real", "7.5")}

    code, stdout, err = _export(capsys, "--exchange", "jacobi", "--out", str(out))  # exists: refused
    assert (code, stdout) == (2, "")
    assert err == [f"cosim export osp: error: --out {str(out)!r} exists; give --force to replace it"]
    assert _files(out) == first

    code, stdout, err = _export(capsys, "--exchange", "jacobi", "--set", "plant.mc=8", "--out", str(out), "--force")
    assert (code, err) == (0, [])
    assert _initial_values(_document(out), "plant") == {"mc": ("Real", "8.0")}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["MK osp"]  # no staged or old folder left beside it

    gauss_seidel = tmp_path / "gauss-seidel"
    code, stdout, err = _export(capsys, "--set", "plant.mc=8", "--out", str(gauss_seidel))  # the default exchange
    assert code == 0
    [warning] = err
    assert warning.startswith("cosim export osp: warning: libcosim's fixed-step algorithm is Jacobi")
    # the very export of --exchange jacobi, which libcosim runs like our Jacobi master (the tests above)
    assert (gauss_seidel / osp.CONFIG_FILE).read_bytes() == (out / osp.CONFIG_FILE).read_bytes()

    delayed = tmp_path / "delayed"
    before = sorted(p.name for p in tmp_path.iterdir())
    code, stdout, err = _export(capsys, "--set", "controller.delay=0.004", "--out", str(delayed))
    assert (code, stdout) == (2, "")
    [line] = err  # one line: the refusal, and nothing of the warnings an export would print
    assert line.startswith("cosim export osp: error: controller.delay = 0.004 s: libcosim steps controller")
    assert line.endswith("; give --force to export anyway, or change the configuration")
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, nothing staged
    code, stdout, err = _export(capsys, "--set", "controller.delay=0.004", "--out", str(delayed), "--force")
    assert code == 0
    assert stdout == f"cosim export osp: wrote {delayed}\n"
    assert _initial_values(_document(delayed), "controller")["delay"] == ("Real", "0.004")


@pytest.mark.pythonfmu_binary
def test_cli_export_osp_never_replaces_a_folder_that_is_no_export_nor_writes_into_a_missing_one(
    fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "work"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    code, stdout, err = _export(capsys, "--exchange", "jacobi", "--out", str(out), "--force")
    assert (code, stdout) == (2, "")
    assert err == [
        f"cosim export osp: error: --out {str(out)!r} is a folder with no {osp.CONFIG_FILE} in it: "
        "not replaced, even with --force"
    ]
    assert _files(out) == {"notes.txt": b"mine"}
    missing = tmp_path / "missing" / "MK-osp"
    code, stdout, err = _export(capsys, "--exchange", "jacobi", "--out", str(missing))
    assert (code, stdout) == (2, "")
    assert err == [
        f"cosim export osp: error: --out {str(missing)!r} is in no folder: {str(missing.parent)!r} does not exist"
    ]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work"]


def test_write_refuses_a_component_without_an_fmu(tmp_path: Path) -> None:
    from cosim.errors import ConfigError

    plant = tmp_path / "plant.fmu"
    plant.write_bytes(b"")
    assert MK.names == ("plant", "controller")
    with pytest.raises(
        ConfigError, match=r"^fmus: controller has no FMU given; give one for each of: plant, controller$"
    ):
        osp.write(RunConfig(), {"plant": plant}, tmp_path / "out", replace=False)
    assert list(tmp_path.iterdir()) == [plant]
