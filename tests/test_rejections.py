"""Both FMUs reject settings alike, as data: a ``Rejection(parameter, message)``, logged with category
``"parameter:<name>"``.

Tier (a) the plain checks (``fmu_src.mk_settings``, ``mk_model``, ``mk_variables``), (b) the slave
classes instantiated in Python, (c) the built FMUs: the category must reach the host's logger
through PythonFMU's C++ and FMPy.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from fmu_src import mk_model as mk
from fmu_src.fmi_support import MKSlave
from fmu_src.mk_controller import MKRobotController
from fmu_src.mk_plant import MKRobotPlant
from fmu_src.mk_settings import controller_settings_problem, plant_settings_problem
from fmu_src.mk_variables import CONTROLLER, PLANT, Rejection, by_name, limit_problem, parameter_defaults

#: (settings, the parameter blamed, the start of the message): one per kind of check of each FMU.
PLANT_CASES = [
    ({"mc": -7.0}, "mc", "mc = -7.0 is not allowed: masses, lengths and radii must be > 0"),
    ({"u_max": math.nan}, "u_max", "u_max = nan is not allowed: it must be a finite number > 0"),
    ({"k1": -0.1}, "k1", "k1 = -0.1 is not allowed: the friction coefficient must be >= 0"),
    ({"R": 1e200}, "R", "R = 1e+200 is not allowed: the mass matrix M"),  # a constant of the model
    ({"d": 1e-300}, "d", "d = 1e-300 is not allowed:"),
    ({"theta0": sys.float_info.max, "d": 0.5, "R": 0.25}, "theta0", "theta0 = 1.7976931348623157e+308 is not"),
    ({"h_max": 1e-9}, "h_max", "h_max = 1e-09 is not allowed: the run from 0.0 to 32.0 s would take"),
    ({"model": 2}, "model", "model = 2 is not allowed: choose 0 = simplified, 1 = full"),
    ({"l": -0.1}, "l", "l = -0.1 is not allowed: it must be >= 0 (0: the body's centre on the axle)"),
    ({"model": 1, "l": -0.1}, "l", "l = -0.1 is not allowed: it must be >= 0"),
    ({"model": 1, "g": -1.0}, "g", "g = -1.0 is not allowed: it must be a finite number > 0"),
    ({"model": 1, "g": 0.0}, "g", "g = 0.0 is not allowed: it must be a finite number > 0"),
    ({"model": 1, "alpha": 0.2}, "alpha", "alpha = 0.2 is not allowed with model = full: the full model's body"),
    ({"alpha0": 0.2}, "alpha0", "alpha0 = 0.2 is not allowed with model = simplified: its body angle is frozen"),
    ({"alpha_dot0": 1.0}, "alpha_dot0", "alpha_dot0 = 1.0 is not allowed with model = simplified"),
    ({"model": 1, "alpha0": -math.pi / 2}, "alpha0", "alpha0 = -1.5707963267948966 is not allowed: the body must"),
    # a body that cannot hang: the full model's det M cancels to 0 (the simplified model accepts mo = 1e56)
    ({"model": 1, "mo": 1e56}, "mo", "mo = 1e+56 is not allowed: with model = full, the full model's mass matrix"),
]
CONTROLLER_CASES = [
    ({"K1_1": 0.0}, "K1_1", "K1_1 = 0.0 is not allowed: the gains must be > 0"),
    ({"trajectory": 7}, "trajectory", "trajectory = 7 is not allowed: choose 1 = circle, 2 = lissajous"),
    ({"word_length": 65}, "word_length", "word_length = 65 is not allowed: it must lie in 3..64"),
    ({"e": 0.0}, "e", "e = 0.0 is not allowed: the decoupling matrix H is singular"),
    ({"delta": math.pi / 2}, "delta", "delta = 1.5707963267948966 is not allowed: the decoupling matrix H"),
    ({"delay": 0.02}, "delay", "delay = 0.02 is not allowed: it must lie in [0, Ts] = [0, 0.01] s"),
    ({"jitter": 0.01}, "jitter", "jitter = 0.01 is not allowed: it must lie in [0, Ts) = [0, 0.01) s"),
    ({"dac_bits": 1}, "dac_bits", "dac_bits = 1 is not allowed: it must be 0 (ideal) or lie in 2..32"),
    ({"dac_bits": 12, "u_max": 5e-324}, "u_max", "u_max = 5e-324 is not allowed with dac_bits = 12"),
    ({"word_length": 3}, "word_length", "word_length = 3 is not allowed with fraction_length = 16"),
    ({"fraction_length": 30}, "fraction_length", "fraction_length = 30 is not allowed: it must lie in"),
    ({"d": 1e10, "e": 5e-324}, "e", "e = 5e-324 is not allowed: e/d (of H, eq. 7) must be finite"),
    ({"arithmetic": 1, "K0_1": 1e39}, "K0_1", "K0_1 = 1e+39 is not allowed: the control law's constant K0_1"),
    ({"clock_hz": 5e-324}, "clock_hz", "clock_hz = 5e-324 is not allowed: the execution-time estimate"),
    ({"body_rate": 3}, "body_rate", "body_rate = 3 is not allowed: choose 0 = plant, 1 = gyro, 2 = none"),
    ({"gyro_bias": 0.01}, "gyro_bias", "gyro_bias = 0.01 is not allowed with body_rate = plant: the gyro's"),
    ({"body_rate": 2, "gyro_lsb": 0.1}, "gyro_lsb", "gyro_lsb = 0.1 is not allowed with body_rate = none"),
    ({"body_rate": 1, "gyro_noise": -1.0}, "gyro_noise", "gyro_noise = -1.0 is not allowed: it must be >= 0"),
    ({"body_rate": 1, "gyro_bias": math.inf}, "gyro_bias", "gyro_bias = inf is not allowed: it must be finite"),
]


def _plant_values(changes: dict[str, float]) -> dict[str, float | int]:
    return parameter_defaults(PLANT, **changes)


def _controller_values(changes: dict[str, float]) -> dict[str, float | int]:
    return parameter_defaults(CONTROLLER, Ts=0.01, **changes)


# -- tier (a) --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("changes", "name", "words"), PLANT_CASES)
def test_plant_settings_problem_blames_the_parameter(changes: dict[str, float], name: str, words: str) -> None:
    found = plant_settings_problem(_plant_values(changes), 0.0, 32.0)
    assert isinstance(found, Rejection)
    assert found.parameter == name
    assert found.message.startswith(words), found.message
    assert found.message.startswith(f"{name} = ")  # the parameter blamed is the one the text names first
    assert "\n" not in found.message


@pytest.mark.parametrize(("changes", "name", "words"), CONTROLLER_CASES)
def test_controller_settings_problem_blames_the_parameter(changes: dict[str, float], name: str, words: str) -> None:
    found = controller_settings_problem(_controller_values(changes))
    assert isinstance(found, Rejection)
    assert found.parameter == name
    assert found.message.startswith(words), found.message
    assert found.message.startswith(f"{name} = ")
    assert "\n" not in found.message


def test_the_defaults_are_accepted() -> None:
    assert plant_settings_problem(_plant_values({}), 0.0, 32.0) is None
    assert controller_settings_problem(_controller_values({})) is None
    assert plant_settings_problem(_plant_values({"h_max": 1e-9})) is None  # no stop time: the per-step guard


def test_limit_problem_names_the_variable() -> None:
    mc = by_name(PLANT)["mc"]
    assert limit_problem(mc, 7.0) is None
    assert limit_problem(mc, 0.0) == Rejection("mc", "mc = 0.0 is not allowed: masses, lengths and radii must be > 0")


def test_check_model_raises_the_rejection_as_data() -> None:
    with pytest.raises(mk.ParameterError) as info:
        mk.check_model(mk.PAPER_ROBOT._replace(R=1e200))
    assert info.value.parameter == "R"
    assert str(info.value) == info.value.rejection.message
    assert isinstance(info.value, ValueError)  # what callers caught before
    found = mk.model_problem(mk.PAPER_ROBOT._replace(R=1e200))
    assert found == info.value.rejection
    assert mk.model_problem(mk.PAPER_ROBOT) is None


def test_check_controller_raises_the_rejection_as_data() -> None:
    with pytest.raises(mk.ParameterError) as info:
        mk.check_controller(mk.PAPER_CONTROLLER._replace(e=0.0))
    assert info.value.parameter == "e"


# -- tier (b): the slave classes ---------------------------------------------------------------------------


def _initialised(cls: type[MKSlave], changes: dict[str, float]) -> MKSlave:
    slave = cls(instance_name=cls.__name__)
    slave.setup_experiment(0.0, 32.0, None)
    for name, value in changes.items():
        setattr(slave, name, value)
    slave.exit_initialization_mode()
    return slave


@pytest.mark.parametrize(
    ("cls", "changes", "name"),
    [(MKRobotPlant, c, n) for c, n, _ in PLANT_CASES] + [(MKRobotController, c, n) for c, n, _ in CONTROLLER_CASES],
)
def test_a_rejection_is_logged_with_the_parameter_as_its_category(
    cls: type[MKSlave], changes: dict[str, float], name: str
) -> None:
    slave = _initialised(cls, changes)
    (entry,) = slave.log_queue
    assert entry.category == f"parameter:{name}"
    assert entry.status.name == "error"
    assert entry.msg == slave.rejection
    assert entry.msg.startswith(f"{name} = ")
    assert slave.do_step(0.0, 0.01) is False  # refused, with the reason
    assert slave.rejection in slave.log_queue[-1].msg


@pytest.mark.parametrize("cls", [MKRobotPlant, MKRobotController])
def test_accepted_settings_log_nothing(cls: type[MKSlave]) -> None:
    slave = _initialised(cls, {})
    assert slave.log_queue == []
    assert slave.rejection is None


@pytest.mark.parametrize("cls", [MKRobotPlant, MKRobotController])
def test_a_rejection_of_no_single_parameter_keeps_the_status_category(cls: type[MKSlave]) -> None:
    slave = cls(instance_name="x")
    slave._set_fmu_state({})  # not supported: refused, but no parameter is to blame
    (entry,) = slave.log_queue
    assert entry.category == "logStatusError"  # pythonfmu's category for an error-status message
    assert not entry.category.startswith("parameter:")


# -- tier (c): the built FMUs, in a fresh interpreter ----------------------------------------------------------

_HOST = """
import ctypes, json, os, sys, tempfile
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.logging import addLoggerProxy

path, name, value = sys.argv[1], sys.argv[2], float(sys.argv[3])
md = read_model_description(path)
got = []

def log(env, instance, status, category, message):
    got.append([status, category.decode(), message.decode()])

callbacks = fmi2CallbackFunctions()
callbacks.logger = fmi2CallbackLoggerTYPE(log)
addLoggerProxy(ctypes.byref(callbacks))
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path, tempfile.mkdtemp(dir=sys.argv[4])),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
fmu.instantiate(callbacks=callbacks, loggingOn=True)
var = next(v for v in md.modelVariables if v.name == name)
if var.type == "Real":
    fmu.setReal([var.valueReference], [value])
else:
    fmu.setInteger([var.valueReference], [int(value)])
fmu.setupExperiment(startTime=0.0, stopTime=1.0)
fmu.enterInitializationMode()
fmu.exitInitializationMode()
print(json.dumps(got), flush=True)
os._exit(0)  # no teardown: PythonFMU's exit-time cleanup is cosim.fmu's business (see its comments)
"""


@pytest.mark.parametrize(
    ("instance", "name", "value", "words"),
    [
        ("plant", "mc", -7.0, "mc = -7.0 is not allowed: masses, lengths and radii must be > 0"),
        ("controller", "delay", 0.02, "delay = 0.02 is not allowed: it must lie in [0, Ts] = [0, 0.01] s"),
        ("controller", "dac_bits", 1, "dac_bits = 1 is not allowed: it must be 0 (ideal) or lie in 2..32"),
    ],
)
def test_the_category_reaches_the_hosts_logger(
    fmus: dict[str, Path], tmp_path: Path, instance: str, name: str, value: float, words: str
) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", _HOST, str(fmus[instance]), name, repr(value), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    (entry,) = json.loads(proc.stdout)
    assert entry == [3, f"parameter:{name}", words]  # 3: fmi2Error
