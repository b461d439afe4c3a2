"""Hostile tests of the library API after the reshaping (system as data, frozen RunConfig, ConfigError as data).

Every test here fails on the code it was written against, because of a defect:
the house rules are that bad input is a ``ConfigError`` with its fields filled (never a
bare KeyError/TypeError/AttributeError/OverflowError), that the CLI's errors are one
line, that ``RunConfig`` is immutable all the way down and that its ``digest()`` is
equal exactly for configurations that run alike, and that results are bit-identical
to those before the reshaping.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.config import ConfigError, RunConfig
from cosim.mk_system import CONTROLLER, MK
from cosim.system import Connection, StepParameter

# -- digest --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "changes",
    [
        {"order": ("plant", "controller")},  # the plant steps first: a different Gauss-Seidel run
        {"connections": MK.connections[:-1]},  # controller.u2 -> plant.u2 left out: u2 stays 0
    ],
    ids=["order", "connections"],
)
def test_digest_covers_the_system_not_only_its_name(changes: dict[str, object]) -> None:
    """A system with another exchange order or other connections runs differently (checked: the rows
    differ), so its digest must differ; ``digest()`` covers only ``system.name``, which both share."""
    other = dataclasses.replace(MK, **changes)  # type: ignore[arg-type]
    assert RunConfig(stop_time=1.0, system=other).digest() != RunConfig(stop_time=1.0).digest()


def test_digest_of_a_config_it_accepted_is_defined() -> None:
    """``RunConfig`` accepts a non-finite Real (the FMU rejects it later), so ``digest()`` must give a
    digest (or the record must have refused the value with a ConfigError): not a bare ValueError from
    ``json.dumps(allow_nan=False)``."""
    config = RunConfig(parameters={"plant": {"alpha": math.nan, "x0": math.inf}})
    assert len(config.digest()) == 64


@pytest.mark.parametrize(("instance", "name"), [("plant", "x0"), ("plant", "theta0")])
def test_configs_that_compare_equal_digest_alike(instance: str, name: str) -> None:
    """``-0.0`` and ``0.0`` for ``plant.x0``/``theta0`` give different rows (the sign of the first row's
    x/theta; measured) and so rightly different digests, but the two records compare equal and hash
    alike: a cache or a set keyed by RunConfig merges two runs that are not the same.  Equal records
    must mean the same run."""
    a = RunConfig(parameters={instance: {name: -0.0}})
    b = RunConfig(parameters={instance: {name: 0.0}})
    assert a != b or a.digest() == b.digest()


# -- immutability, hashing, copies ------------------------------------------------------------------------


def test_a_validated_config_cannot_be_changed_through_its_mappings() -> None:
    """``Frozen.__init__`` is callable again on a config's ``steps``/``parameters`` and replaces their
    items: a step of 0 s or a rejected mass after validation, with no error.  Immutable all the way down
    means no public method changes them."""
    config = RunConfig(steps={"controller": 0.02}, parameters={"plant": {"mc": 7.5}})
    with pytest.raises((TypeError, AttributeError)):
        config.steps.__init__({"controller": 0.0})  # type: ignore[misc]
    with pytest.raises((TypeError, AttributeError)):
        config.parameters.__init__({"plant": {"mc": -5.0}})  # type: ignore[misc]
    assert config.step_counts["controller"] == 2
    assert config.parameters["plant"]["mc"] == 7.5


@pytest.mark.parametrize("clone", [lambda c: pickle.loads(pickle.dumps(c)), copy.deepcopy], ids=["pickle", "deepcopy"])
def test_a_copied_config_equals_the_original(clone: object) -> None:
    """A sweep sends configurations to worker processes (pickle) and gets them back with the results:
    the copy must be equal to the original and hash alike (it is the same run, same digest).  The system
    is compared by identity, so a pickled or deep-copied config is unequal to its original."""
    config = RunConfig(dt=0.005, steps={"controller": 0.01}, parameters={"plant": {"mc": 7.5}})
    back = clone(config)  # type: ignore[operator]
    assert back.digest() == config.digest()
    assert back == config
    assert hash(back) == hash(config)


def test_components_are_hashable() -> None:
    """``Component`` is a frozen dataclass, so it promises a hash; the controller's is a TypeError
    (its Variables carry their named choices as a plain dict)."""
    assert isinstance(hash(CONTROLLER), int)


# -- bad input is a ConfigError ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        {"dt": 10**400},
        {"stop_time": 10**400},
        {"steps": {"plant": 10**400}},
        {"exchange": 10**5000},
        {"parameters": {10**5000: {}}},
        {"parameters": {"plant": {10**5000: 1.0}}},
        {"parameters": None},
        {"parameters": 5},
        {"parameters": "ab"},
        {"parameters": {"plant": None}},
        {"parameters": {"plant": "ab"}},
        {"steps": None},
        {"steps": ["plant"]},
    ],
    ids=[
        "dt-huge-int",
        "stop-huge-int",
        "step-huge-int",
        "exchange-huge-int",
        "instance-huge-int",
        "parameter-huge-int",
        "parameters-None",
        "parameters-int",
        "parameters-str",
        "instance-None",
        "instance-str",
        "steps-None",
        "steps-list",
    ],
)
def test_bad_input_is_a_config_error(kwargs: dict[str, object]) -> None:
    """OverflowError (``float(10**400)``), ValueError (``repr`` of a 5000-digit int, ``dict('ab')``) and
    TypeError (``dict(None)``) escape ``RunConfig`` today; a library caller must get a ConfigError."""
    with pytest.raises(ConfigError):
        RunConfig(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("data", [None, 5], ids=["None", "int"])
def test_from_dict_with_junk_is_a_config_error(data: object) -> None:
    """``RunConfig.from_dict(None)`` raises TypeError: 'NoneType' object is not iterable."""
    with pytest.raises(ConfigError):
        RunConfig.from_dict(data)  # type: ignore[arg-type]


@pytest.mark.parametrize("value", ["0.01", "٠.٠١", bytearray(b"0.01")], ids=["ascii", "arabic-digits", "bytearray"])
def test_dt_given_as_text_is_refused_like_a_parameter(value: object) -> None:
    """A Real parameter given as text (``'7'``) is refused, and the CLI refuses non-ASCII digits, but
    ``RunConfig(dt='٠.٠١')`` runs with dt = 0.01 (``float`` reads it): the library must refuse text for
    dt as it does for the parameters."""
    with pytest.raises(ConfigError):
        RunConfig(dt=value)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "parameter"),
    [
        ({"exchange": "sideways"}, "exchange"),
        ({"stop_time": 0.1, "steps": {"controller": 0.03}}, "stop_time"),
        ({"parameters": {"robot": {}}}, None),
    ],
    ids=["exchange", "stop-not-multiple", "unknown-instance"],
)
def test_config_errors_carry_a_reason(kwargs: dict[str, object], parameter: str | None) -> None:
    """Every ConfigError says why as data (``reason``), so a caller can phrase it in its own terms;
    these leave ``reason`` None."""
    with pytest.raises(ConfigError) as info:
        RunConfig(**kwargs)  # type: ignore[arg-type]
    assert info.value.parameter == parameter
    assert info.value.reason is not None


def test_from_dict_names_the_unknown_key_as_data() -> None:
    """``from_dict({'dtt': 1})`` raises a ConfigError with no fields: the key belongs in ``parameter``
    (or ``value``) and the rule in ``reason``."""
    with pytest.raises(ConfigError) as info:
        RunConfig.from_dict({"dtt": 1})
    assert "dtt" in (info.value.parameter, info.value.value)
    assert info.value.reason is not None


# -- the system record -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "changes",
    [
        {"connections": (Connection("robot.x", "controller.x"),)},
        {"connections": (Connection("plant.z", "controller.x"),)},
        {"step_parameters": (StepParameter("robot", "Ts"),)},
        {"connections": ("plant.x -> controller.x",)},
        {"connections": None},
        {"step_parameters": (StepParameter("controller", "Ts"), StepParameter("controller", "delay"))},
    ],
    ids=["unknown-component", "unknown-variable", "step-unknown-component", "connection-str", "None", "two-steps"],
)
def test_a_system_that_cannot_be_wired_is_a_config_error(changes: dict[str, object]) -> None:
    """A System made wrong is refused when made with a ConfigError: today a bare KeyError (whose text
    Python wraps in quotes), AttributeError or TypeError, and two step parameters for one component are
    accepted (the second is silently ignored by ``step_parameter``)."""
    with pytest.raises(ConfigError):
        dataclasses.replace(MK, **changes)  # type: ignore[arg-type]


# -- run() -----------------------------------------------------------------------------------------------------


def test_run_with_no_config_is_a_config_error() -> None:
    """``cosim.run(None)`` raises AttributeError: 'NoneType' object has no attribute 'system'."""
    from cosim.experiment import run

    with pytest.raises(ConfigError):
        run(None)  # type: ignore[arg-type]


def test_run_with_an_fmu_missing_is_a_config_error(fmus: dict[str, Path]) -> None:
    """``run(config, fmus={'plant': path})`` raises a bare KeyError: 'controller' (after instantiating
    the plant); it must name the component whose FMU is missing in a ConfigError."""
    from cosim.experiment import run

    with pytest.raises(ConfigError) as info:
        run(RunConfig(stop_time=0.1), {"plant": fmus["plant"]})
    assert info.value.instance == "controller"


def test_an_fmu_rejection_reason_is_without_the_name_and_value(fmus: dict[str, Path]) -> None:
    """``ConfigError.reason`` is documented as "why, without the name and value" (``cosim/errors.py``);
    for a value the FMU rejects it is ``'mc = -1.0 is not allowed: masses, …'``, so a caller that
    phrases the error from the fields repeats the name and the value."""
    from cosim.experiment import run

    with pytest.raises(ConfigError) as info:
        run(RunConfig(stop_time=0.1, parameters={"plant": {"mc": -1.0}}), fmus)
    assert info.value.reason is not None
    assert not info.value.reason.startswith("mc =")


@pytest.mark.parametrize("name", ["x\ny", "m\rc"], ids=["newline", "carriage-return"])
def test_an_unknown_parameter_with_a_control_character_is_one_line(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--set $'plant.x\\ny=1'`` prints its error on two lines: the name is not repr'd in
    "... is not a parameter of ..." (the instance and the value are).  One line, always."""
    assert main(["run", "--no-plot", "--set", f"plant.{name}=1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "\r" not in err, err


def test_help_loads_neither_numpy_nor_fmpy() -> None:
    """``cosim/__init__.py`` says ``cosim --help`` imports neither numpy nor fmpy, and the README says
    ``cosim run`` forks its painter before it loads anything heavy; but the parser imports
    ``cosim.config`` (for EXCHANGES), which imports ``cosim.mk_system`` (numpy) and ``cosim.master``
    (fmpy): about 130 ms of the 170 ms of ``cosim --help``."""
    code = (
        "import sys\nfrom cosim.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in ('numpy', 'fmpy') if m in sys.modules), file=sys.stderr)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stderr.strip() == "[]"
