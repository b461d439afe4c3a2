"""Tier (b): the ``Fmi2Slave`` classes instantiated directly in Python, no FMU around them."""

from __future__ import annotations

import math
from typing import TypeVar

import pytest

from fmu_src import mk_model as mk
from fmu_src.mk_controller import MKRobotController
from fmu_src.mk_plant import MKRobotPlant

T = TypeVar("T", MKRobotPlant, MKRobotController)


def _initialised(cls: type[T], **params: float) -> T:
    slave = cls(instance_name=cls.__name__)
    for k, v in params.items():
        setattr(slave, k, v)
    slave.exit_initialization_mode()
    return slave


def _plant(**params: float) -> MKRobotPlant:
    return _initialised(MKRobotPlant, **params)


def _controller(**params: float) -> MKRobotController:
    return _initialised(MKRobotController, **params)


@pytest.mark.parametrize(("h", "h_max", "n_internal"), [(0.01, 0.01, 1), (0.01, 0.004, 3), (0.001, 0.01, 1)])
def test_plant_step_is_rk4_on_equal_internal_steps(h: float, h_max: float, n_internal: int) -> None:
    p = _plant(h_max=h_max)
    p.u1, p.u2 = 0.8, -0.3
    assert p.do_step(0.0, h)
    coef = mk.coefficients(mk.PAPER_ROBOT)
    s = mk.initial_state(0.0, 0.0, 0.0, 0.254, 0.225)
    for _ in range(n_internal):
        s = mk.rk4_step(mk.derivatives, s, 0.8, -0.3, coef, h / n_internal)
    assert (p.x, p.y, p.phi1, p.phi2, p.eta1, p.eta2) == s  # same operations: identical floats
    assert p.theta == mk.theta_of(s[2], s[3], 0.254, 0.225)
    assert p.dphi1 == pytest.approx(2 / 0.254 * s[4], rel=1e-15)


def test_plant_clips_torque_to_actuator_limit() -> None:
    a, b = _plant(u_max=1.5), _plant(u_max=1.5)
    a.u1, a.u2 = 40.0, -40.0
    b.u1, b.u2 = 1.5, -1.5
    a.do_step(0.0, 0.01)
    b.do_step(0.0, 0.01)
    assert (a.x, a.eta1, a.eta2) == (b.x, b.eta1, b.eta2)


def test_plant_initial_pose() -> None:
    p = _plant(x0=0.4, y0=-1.0, theta0=0.9)
    assert (p.x, p.y) == (0.4, -1.0)
    assert p.theta == pytest.approx(0.9, rel=1e-15)
    assert p.eta1 == p.eta2 == 0.0


def test_plant_reports_non_finite_state() -> None:
    p = _plant()
    p.u1 = math.nan  # e.g. a diverging controller upstream
    assert p.do_step(0.0, 0.01) is False
    (message,) = [m.msg for m in p.log_queue]
    assert "non-finite" in message
    assert "t = 0.0" in message


@pytest.mark.parametrize(("name", "value"), [("mc", -7.0), ("R", 0.0), ("h_max", 0.0), ("u_max", math.nan)])
def test_plant_rejects_bad_parameters_with_a_logged_error(name: str, value: float) -> None:
    p = MKRobotPlant(instance_name="plant")
    setattr(p, name, value)
    p.exit_initialization_mode()  # no exception: pythonfmu would make it fatal (see MKSlave.reject)
    assert p.rejection is not None
    assert p.rejection.startswith(f"{name} = ")
    assert p.log_queue[-1].status.name == "error"
    assert p.do_step(0.0, 0.01) is False
    assert p.rejection in p.log_queue[-1].msg


def test_controller_samples_at_step_start_and_holds() -> None:
    c = _controller()
    c.x, c.y, c.theta, c.eta1, c.eta2 = 0.05, -0.02, 0.1, 0.2, 0.25
    assert c.do_step(0.5, 0.01)
    law = mk.ControlLaw(mk.coefficients(mk.PAPER_ROBOT), **mk.PAPER_CONTROLLER._asdict())
    (u1, u2), _ = mk.control(law, 0.05, -0.02, 0.1, 0.2, 0.25, mk.circle(0.5))  # reference at t_k = 0.5
    assert (c.u1_cmd, c.u2_cmd) == (u1, u2)
    assert (c.zeta1_d, c.zeta2_d) == mk.circle(0.5)[0]
    held = (c.u1, c.u2)
    c.x = 3.0  # a new input does not reach the output before the next step (no feedthrough)
    assert (c.u1, c.u2) == held


def test_controller_saturates_and_counts() -> None:
    c = _controller(u_max=0.2)
    c.do_step(0.0, 0.01)  # 0.9 m off the reference: the law asks for far more than 0.2 N·m
    assert max(abs(c.u1_cmd), abs(c.u2_cmd)) > 0.2
    assert max(abs(c.u1), abs(c.u2)) == 0.2
    assert c.n_saturated == 1
    big = _controller(u_max=1e9)
    big.do_step(0.0, 0.01)
    assert big.n_saturated == 0
    assert (big.u1, big.u2) == (big.u1_cmd, big.u2_cmd)


def test_controller_uses_its_own_model() -> None:
    right, wrong = _controller(), _controller(mc=9.0)
    for c in (right, wrong):
        c.eta1, c.eta2 = 0.3, 0.1
        c.do_step(1.0, 0.01)
    assert right.u1_cmd != wrong.u1_cmd


@pytest.mark.parametrize(
    ("name", "value", "words"),
    [
        ("e", 0.0, "singular"),
        ("delta", math.pi / 2, "singular"),
        ("trajectory", 7, "trajectory = 7"),
        ("K1_1", 0.0, "K1_1"),
    ],
)
def test_controller_rejects_bad_parameters(name: str, value: float, words: str) -> None:
    c = MKRobotController(instance_name="controller")
    setattr(c, name, value)
    c.exit_initialization_mode()
    assert c.rejection is not None
    assert words in c.rejection
    assert c.log_queue[-1].status.name == "error"
    assert c.do_step(0.0, 0.01) is False


@pytest.mark.parametrize("cls", [MKRobotPlant, MKRobotController])
def test_model_description_has_units_and_structure(cls: type) -> None:
    root = cls(instance_name="x").to_xml()
    names = [u.get("name") for u in root.find("UnitDefinitions")]
    reals = [v for v in root.find("ModelVariables") if v[0].tag == "Real"]
    assert reals
    assert all(v[0].get("unit") in names for v in reals)
    outputs = [i for i, v in enumerate(root.find("ModelVariables"), 1) if v.get("causality") == "output"]
    listed = root.find("ModelStructure/Outputs")
    assert [int(u.get("index")) for u in listed] == outputs
    assert all(u.get("dependencies") == "" for u in listed)
    assert [int(u.get("index")) for u in root.find("ModelStructure/InitialUnknowns")] == outputs
    assert [child.tag for child in root][:2] == ["CoSimulation", "UnitDefinitions"]


def test_controller_reports_non_finite_input() -> None:
    c = _controller()
    c.theta = math.inf
    assert c.do_step(0.0, 0.01) is False
    assert "non-finite torques" in c.log_queue[-1].msg
