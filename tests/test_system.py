"""The system description and the configuration record: derived from one declaration, immutable, hashable."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
from fmpy import read_model_description

from cosim.config import ConfigError, Frozen, RunConfig, parse_assignment
from cosim.mk_system import MK
from cosim.system import Component, Connection, System
from fmu_src import mk_model, mk_variables


@pytest.mark.parametrize("component", MK.components, ids=MK.names)
def test_built_fmu_declares_what_the_table_says(fmus: dict[str, Path], component: Component) -> None:
    """The model description pythonfmu wrote, variable by variable, against ``fmu_src/mk_variables.py``."""
    md = read_model_description(str(fmus[component.name]))
    assert md.coSimulation.modelIdentifier == component.model
    found = [(v.name, v.causality, v.type, v.unit, v.description) for v in md.modelVariables]
    declared = [(v.name, v.causality, v.type, v.unit, v.description) for v in component.variables]
    assert found == declared
    for v, var in zip(md.modelVariables, component.variables, strict=True):
        if var.causality != "output":  # outputs are calculated: no start in the model description
            assert float(v.start) == var.start, v.name
        expected = "discrete" if var.discrete or var.type == "Integer" else None
        if var.causality == "output":
            assert (v.variability == "discrete") == (expected == "discrete"), v.name


def test_every_connection_joins_an_output_to_an_input_of_one_unit(fmus: dict[str, Path]) -> None:
    """Checked against the built FMUs, not the declarations the System record checks itself against."""
    variables = {
        name: {v.name: v for v in read_model_description(str(path)).modelVariables} for name, path in fmus.items()
    }
    for c in MK.connections:
        (si, sv), (ti, tv) = c.source.split("."), c.target.split(".")
        source, target = variables[si][sv], variables[ti][tv]
        assert (source.causality, target.causality) == ("output", "input"), c
        assert source.unit == target.unit, c
        assert source.type == target.type == "Real", c
    fed = [c.target for c in MK.connections]
    assert len(fed) == len(set(fed))
    # every controller input is fed: an unconnected one would hold its start value (0) all run
    assert set(fed) >= {f"controller.{n}" for n in MK.component("controller").names("input")}


def _system(**changes: object) -> System:
    return dataclasses.replace(MK, **changes)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"connections": (Connection("controller.u1", "plant.x"),)}, "is not output -> input"),
        ({"connections": (Connection("plant.x", "controller.theta"),)}, "differ in type or unit"),
        (
            {"connections": (Connection("plant.x", "controller.x"), Connection("plant.y", "controller.x"))},
            "is fed twice",
        ),
        ({"connections": (Connection("plant.z", "controller.x"),)}, "plant.z is no variable"),
        ({"order": ("plant",)}, "is not a permutation"),
    ],
)
def test_a_system_that_cannot_be_wired_is_refused_when_made(changes: dict[str, object], words: str) -> None:
    with pytest.raises((ValueError, KeyError), match=words):
        _system(**changes)


def test_named_choices_are_those_declared() -> None:
    choices = MK.named_choices()
    assert choices[("controller", "trajectory")] is mk_model.TRAJECTORIES
    assert choices[("controller", "feedback")] == {"ideal": 0, "odometry": 1}
    assert choices[("plant", "model")] == {"simplified": 0, "full": 1}
    declared = {("controller", v.name) for v in mk_variables.CONTROLLER if v.choices is not None}
    declared |= {("plant", v.name) for v in mk_variables.PLANT if v.choices is not None}
    assert set(choices) == declared


def test_records_are_built_by_name_from_the_declarations() -> None:
    """The paper's robot is the table's start values, field by field (not by position)."""
    starts = mk_variables.start_values(mk_variables.ROBOT)
    assert mk_model.PAPER_ROBOT._asdict() == starts
    assert mk_model.PAPER_CONTROLLER._asdict() == mk_variables.start_values(mk_variables.GAINS)
    assert mk_model.PAPER_ROBOT.mc == 7.0
    assert mk_model.PAPER_ROBOT.R == 0.254


def test_config_is_immutable_all_the_way_down() -> None:
    config = RunConfig(parameters={"plant": {"mc": 7.5}}, steps={"controller": 0.02})
    with pytest.raises(TypeError):
        config.parameters["plant"]["mc"] = -1.0  # type: ignore[index]
    with pytest.raises(TypeError):
        config.parameters["controller"] = {}  # type: ignore[index]
    with pytest.raises(TypeError):
        config.steps["plant"] = 0.5  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.dt = 0.1  # type: ignore[misc]


def test_the_callers_dictionaries_are_copied() -> None:
    given = {"plant": {"mc": 7.5}}
    config = RunConfig(parameters=given)
    given["plant"]["mc"] = -1.0
    assert config.parameters["plant"]["mc"] == 7.5


def test_equal_configurations_hash_alike_and_serve_as_keys() -> None:
    a = RunConfig(parameters={"plant": {"mc": 7.5}, "controller": {"K0_1": 12.0}})
    b = RunConfig(parameters={"controller": {"K0_1": 12}, "plant": {"mc": 7.5}})  # order, int for a Real
    assert a == b
    assert hash(a) == hash(b)
    assert {a: 1}[b] == 1
    assert a != RunConfig(parameters={"plant": {"mc": 7.6}})


def test_digest_names_the_same_run() -> None:
    base = RunConfig(dt=0.01)
    same = [
        RunConfig(dt=0.01, stop_time=32.0),  # the circle's default stop time, given
        RunConfig(dt=0.01, steps={"controller": 0.01, "plant": 0.01}),  # the default steps, given
        RunConfig(dt=0.01, parameters={"plant": {"mc": 7.0}, "controller": {"feedback": 0}}),  # defaults, given
    ]
    for config in same:
        assert config.digest() == base.digest(), config
    different = [
        RunConfig(dt=0.005),
        RunConfig(dt=0.01, stop_time=16.0),
        RunConfig(dt=0.01, steps={"controller": 0.02}),
        RunConfig(dt=0.01, parameters={"plant": {"mc": math.nextafter(7.0, 8.0)}}),  # one ulp
        RunConfig(dt=0.01, exchange="jacobi"),
        RunConfig(dt=0.01, parameters={"controller": {"trajectory": 2}}, stop_time=32.0),
    ]
    digests = {c.digest() for c in different}
    assert len(digests) == len(different)
    assert base.digest() not in digests
    assert len(base.digest()) == 64
    assert int(base.digest(), 16) >= 0


def test_round_trip_through_plain_data() -> None:
    config = RunConfig(dt=0.005, steps={"controller": 0.01}, parameters={"controller": {"feedback": 1}})
    back = RunConfig.from_dict(config.to_dict())
    assert back == config
    assert back.digest() == config.digest()


def test_values_fill_defaults_and_the_step_rule() -> None:
    """Every parameter as the run uses it; the controller's Ts is its step (the MK system's rule)."""
    values = RunConfig(dt=0.005, steps={"controller": 0.02}, parameters={"plant": {"mc": 8.0}}).values()
    assert values["plant"]["mc"] == 8.0
    assert values["plant"]["R"] == 0.254
    assert values["controller"]["Ts"] == 0.02
    assert values["controller"]["mc"] == 7.0


@pytest.mark.parametrize(
    ("kwargs", "fields"),
    [
        ({"parameters": {"controller": {"Ts": 0.02}}}, ("controller", "Ts", 0.02)),
        ({"parameters": {"plant": {"wheelbase": 3.0}}}, ("plant", "wheelbase", 3.0)),
        ({"parameters": {"controller": {"seed": 2.5}}}, ("controller", "seed", 2.5)),
        ({"parameters": {"controller": {"delay": 0.004}}, "exchange": "jacobi"}, ("controller", "delay", 0.004)),
        ({"parameters": {"controller": {"trajectory": 7}}}, ("controller", "trajectory", 7)),
        ({"dt": -1.0}, (None, "dt", -1.0)),
    ],
)
def test_errors_carry_instance_parameter_and_value(kwargs: dict[str, object], fields: tuple[object, ...]) -> None:
    with pytest.raises(ConfigError) as info:
        RunConfig(**kwargs)  # type: ignore[arg-type]
    err = info.value
    assert (err.instance, err.parameter, err.value) == fields
    assert "\n" not in str(err)
    assert "--" not in str(err)


def test_parse_assignment_maps_choice_names_to_codes() -> None:
    assert parse_assignment("controller.feedback=odometry") == ("controller", "feedback", 1)
    assert parse_assignment("controller.feedback=1.0") == ("controller", "feedback", 1)  # as RunConfig takes 1.0
    with pytest.raises(ConfigError, match="not a known feedback choice"):
        parse_assignment("controller.feedback=1.5")
    assert parse_assignment("plant.mc=7.5") == ("plant", "mc", 7.5)


def test_frozen_mapping_compares_as_a_dict() -> None:
    assert Frozen({"a": 1}) == {"a": 1}
    assert hash(Frozen({"a": 1, "b": 2})) == hash(Frozen({"b": 2, "a": 1}))


def test_the_public_api_is_importable_from_the_package() -> None:
    import cosim

    for name in cosim.__all__:
        assert getattr(cosim, name) is not None, name
    assert cosim.RunConfig is RunConfig
    assert cosim.MK is MK
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = cosim.nope  # type: ignore[attr-defined]


def test_importing_the_package_loads_no_heavy_module() -> None:
    """``cosim --help`` must stay fast: the API's modules load on first use."""
    import subprocess
    import sys

    code = "import sys, cosim; print(sorted(m for m in ('numpy', 'fmpy', 'cosim.experiment') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize(
    ("parameters", "fields", "words"),
    [
        ({"plant": {"mc": -7.0}}, ("plant", "mc", -7.0), "plant.mc = -7.0 is not allowed: masses, lengths and radii"),
        ({"controller": {"e": 0.0}}, ("controller", "e", 0.0), "controller.e = 0.0 is not allowed: the decoupling"),
        ({"controller": {"dac_bits": 1}}, ("controller", "dac_bits", 1), "dac_bits = 1 is not allowed"),
    ],
)
def test_a_parameter_an_fmu_rejects_comes_back_as_data(
    fmus: dict[str, Path], parameters: dict[str, dict[str, float]], fields: tuple[object, ...], words: str
) -> None:
    """The FMU names the parameter in its log category (``parameter:<name>``); nothing parses its text."""
    from cosim.experiment import run

    config = RunConfig(dt=0.01, stop_time=0.1, parameters=parameters)  # types only: the ranges are the FMU's
    with pytest.raises(ConfigError) as info:
        run(config, fmus)
    err = info.value
    assert (err.instance, err.parameter, err.value) == fields
    assert words in str(err)
    assert err.reason is not None
    assert str(err).endswith(f" is not allowed: {err.reason}")
