"""Tier (c): the built FMUs run by the fmpy master, against independent references."""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from reference import monolithic, tight_reference

from cosim import fmu as fmu_module
from cosim import master
from cosim.config import ConfigError, RunConfig
from cosim.experiment import run
from cosim.fmu import FmuError, FmuInstance
from cosim.master import Connection, simulate
from cosim.mk_system import MK
from fmu_src import mk_model as mk

CASES = {
    # name: (RunConfig keywords, monolithic keywords)
    "paper circle": ({"dt": 0.01}, {"dt": 0.01, "n_steps": 3200}),
    "controller 10 ms, base 1 ms": (
        {"dt": 0.001, "stop_time": 4.0, "steps": {"controller": 0.01}},
        {"dt": 0.001, "n_steps": 4000, "n_controller": 10},
    ),
    "plant and controller 10 ms, base 5 ms": (
        {"dt": 0.005, "stop_time": 4.0, "steps": {"plant": 0.01, "controller": 0.01}},
        {"dt": 0.005, "n_steps": 800, "n_plant": 2, "n_controller": 2},
    ),
    "jacobi": ({"dt": 0.01, "exchange": "jacobi"}, {"dt": 0.01, "n_steps": 3200, "delay": True}),
    "jacobi, controller 20 ms": (
        {"dt": 0.01, "stop_time": 8.0, "exchange": "jacobi", "steps": {"controller": 0.02}},
        {"dt": 0.01, "n_steps": 800, "n_controller": 2, "delay": True},
    ),
    "lissajous, wrong model": (
        {
            "dt": 0.01,
            "stop_time": 20.0,
            "parameters": {"controller": {"trajectory": 2, "mc": 7.7, "e": 0.15}},
        },
        {
            "dt": 0.01,
            "n_steps": 2000,
            "trajectory": "lissajous",
            "gains": mk.PAPER_CONTROLLER._replace(e=0.15),
            "controller_robot": mk.PAPER_ROBOT._replace(mc=7.7),
        },
    ),
}


@pytest.mark.parametrize("case", CASES)
def test_cosimulation_equals_monolithic_loop(fmus: dict[str, Path], case: str) -> None:
    """Same equations, same steps, same exchange order in one plain loop: equal to round-off."""
    config_kw, loop_kw = CASES[case]
    result = run(RunConfig(**config_kw), fmus)
    assert result.ok
    ref = monolithic(**loop_kw)
    sim = result.simulation
    np.testing.assert_array_equal(sim.column("time"), ref["time"])  # t_k = k·dt from a counter
    for name in ("x", "y", "theta", "u1", "u2"):
        # identical float operations in the same order; 1e-12 only absorbs a reordered sum
        np.testing.assert_allclose(sim.column(f"plant.{name}"), ref[name], rtol=0, atol=1e-12, err_msg=name)


def test_jacobi_is_exactly_one_controller_sample_of_delay(fmus: dict[str, Path]) -> None:
    gs = run(RunConfig(dt=0.01, stop_time=4.0), fmus).simulation
    jac = run(RunConfig(dt=0.01, stop_time=4.0, exchange="jacobi"), fmus).simulation
    for sim in (gs, jac):
        assert sim.status == "ok"
    # controller.u1 at row k+1 is the torque computed from the samples at t_k (FMI: output at the step's end)
    computed = gs.column("controller.u1")[1:]
    np.testing.assert_array_equal(gs.column("plant.u1")[:-1], computed)  # applied over [t_k, t_k+1): no delay
    computed = jac.column("controller.u1")[1:]
    np.testing.assert_array_equal(jac.column("plant.u1")[1:-1], computed[:-1])  # applied one sample later
    assert jac.column("plant.u1")[0] == 0.0  # nothing computed yet: the start value
    assert not np.array_equal(gs.column("plant.x"), jac.column("plant.x"))


def test_plant_meets_its_accuracy_bound(fmus: dict[str, Path]) -> None:
    """Against DOP853 at rtol 1e-12 with the same sampled controller: below 1e-6 m over the 32 s circle."""
    sim = run(RunConfig(dt=0.01), fmus).simulation
    ref = tight_reference(0.01, 3200)
    gap = np.hypot(sim.column("plant.x") - ref["x"], sim.column("plant.y") - ref["y"])
    assert gap.max() < 1e-6  # the bound (measured: ~1e-10 with one RK4 step per 10 ms)


def _analytic_error(t: np.ndarray, e0: float, de0: float, k0: float, k1: float) -> np.ndarray:
    """Solution of e'' + k1 e' + k0 e = 0 (underdamped) from e(0) = e0, e'(0) = de0."""
    sigma, omega = k1 / 2, math.sqrt(k0 - k1**2 / 4)
    return np.exp(-sigma * t) * (e0 * np.cos(omega * t) + (de0 + sigma * e0) / omega * np.sin(omega * t))


def test_error_dynamics_follow_the_linear_solution(fmus: dict[str, Path]) -> None:
    """No saturation: eps'' + K1 eps' + K0 eps = 0, with a deviation that shrinks like the period (ZOH)."""
    deviations = []
    periods = (0.004, 0.002, 0.001)
    for ts in periods:
        lift = {"u_max": 1e9}
        config = RunConfig(dt=ts, stop_time=6.0, parameters={"plant": lift, "controller": lift})
        result = run(config, fmus)
        sim = result.simulation
        t = sim.column("time")
        x, y, theta = sim.column("plant.x"), sim.column("plant.y"), sim.column("plant.theta")
        eps = np.column_stack(
            (x + 0.1 * np.cos(theta) - np.cos(np.pi * t / 4), y + 0.1 * np.sin(theta) - np.sin(np.pi * t / 4))
        )
        # eps(0) = zeta(0) - zeta_d(0) = (0.1 - 1, 0); eps'(0) = xi(0) - xi_d(0) = (0, -pi/4)
        expected = np.column_stack(
            (_analytic_error(t, -0.9, 0.0, 10.0, 5.0), _analytic_error(t, 0.0, -math.pi / 4, 10.0, 5.0))
        )
        deviations.append(np.abs(eps - expected).max())
    assert deviations[-1] < 1e-3  # measured 5.5e-4 m at 1 ms, for an initial error of 0.9 m
    ratios = [deviations[i] / deviations[i + 1] for i in range(2)]
    assert ratios == pytest.approx([2.0, 2.0], rel=0.1)  # first order in the period: the ZOH


def test_unknown_connection_is_rejected(fmus: dict[str, Path]) -> None:
    with FmuInstance(fmus["plant"], "plant") as plant, FmuInstance(fmus["controller"], "controller") as ctl:
        for inst in (plant, ctl):
            inst.initialize({}, 0.0, 1.0)
        with pytest.raises(KeyError, match=r"plant\.z"):
            simulate(
                {"plant": plant, "controller": ctl},
                [*MK.connections, Connection("plant.z", "controller.x")],
                dt=0.01,
                n_steps=10,
                step_counts={"plant": 1, "controller": 1},
                order=["controller", "plant"],
            )


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"dt": 0.0}, "dt = 0.0"),
        ({"dt": math.nan}, "dt = nan"),
        ({"dt": -math.inf}, "dt = -inf"),
        ({"steps": {"controller": 0.015}}, "integer multiple of dt"),
        ({"steps": {"controller": 0.0}}, "controller step = 0.0"),
        ({"steps": {"robot": 0.01}}, "unknown instance 'robot'"),
        ({"stop_time": 0.0}, "stop time = 0.0"),
        ({"stop_time": 1.005}, "stop time = 1.005"),
        ({"stop_time": 1.01, "steps": {"controller": 0.02}}, "multiple of the controller step"),
        ({"exchange": "sideways"}, "exchange = 'sideways'"),
        ({"parameters": {"robot": {}}}, "unknown instance 'robot'"),
        ({"parameters": {"controller": {"trajectory": 5}}}, "trajectory = 5"),
    ],
)
def test_config_rejects(kwargs: dict[str, object], words: str) -> None:
    with pytest.raises(ConfigError, match=words):
        RunConfig(**kwargs)  # type: ignore[arg-type]


def test_config_round_trip_and_unknown_keys() -> None:
    config = RunConfig(dt=0.005, steps={"controller": 0.01}, parameters={"plant": {"mc": 7.5}})
    assert RunConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ConfigError, match="unknown configuration key 'dtt'; valid keys: dt, stop_time"):
        RunConfig.from_dict({"dtt": 0.01})


@pytest.mark.parametrize(
    ("parameters", "words"),
    [
        ({"plant": {"wheelbase": 3.0}}, "plant.wheelbase is not a parameter of MKRobotPlant; valid: R, d"),
        ({"plant": {"x": 1.0}}, "plant.x is not a parameter"),
        ({"plant": {"mc": -7.0}}, "plant.mc = -7.0 is not allowed"),
        (
            {"controller": {"e": 0.0}},
            "controller.e = 0.0 is not allowed: the decoupling matrix H is singular",
        ),
        ({"controller": {"delta": 3 * math.pi / 2}}, "singular for delta = pi/2"),
        ({"plant": {"h_max": 0.0}}, "plant.h_max = 0.0 is not allowed: it must be a finite number > 0"),
    ],
)
def test_fmu_rejects_parameters_before_running(fmus: dict[str, Path], parameters: dict, words: str) -> None:
    with pytest.raises(ConfigError, match=words):
        run(RunConfig(stop_time=1.0, parameters=parameters), fmus)


def test_non_finite_state_fails_the_run_and_keeps_the_rows(fmus: dict[str, Path]) -> None:
    unstable = {"K1_1": 1e4, "K1_2": 1e4, "u_max": 1e300}  # discrete-time unstable at 10 ms
    result = run(RunConfig(dt=0.01, parameters={"controller": unstable, "plant": {"u_max": 1e300}}), fmus)
    assert not result.ok
    assert result.metrics["status"] == "failed"
    assert "non-finite" in result.metrics["message"]
    sim = result.simulation
    assert sim.failed_instance == "plant"
    assert sim.message.startswith("plant: effort became non-finite")
    assert 2 < len(sim.data) < 3201
    np.testing.assert_array_equal(sim.column("time"), np.arange(len(sim.data)) * 0.01)
    assert np.isfinite(sim.column("plant.x")).all()  # rows up to the failure are the valid ones


def test_runs_leave_nothing_behind(fmus: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A run is a function a worker can call many times: no sys.path growth, files or live loggers."""
    # a temporary folder of its own: other processes on the machine use the global one meanwhile
    private = tmp_path / "tmp"
    private.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(private))
    with FmuInstance(fmus["plant"], "plant") as inst:
        assert [p.name for p in private.iterdir()] == [Path(inst._unzipdir).name]  # it does extract there
    run(RunConfig(stop_time=0.1), fmus)
    path_before = list(sys.path)
    for _ in range(5):
        assert run(RunConfig(stop_time=0.5, exchange="jacobi"), fmus).ok
    assert sys.path == path_before
    assert list(private.iterdir()) == []  # the extracted FMUs went to the private folder and are gone
    assert fmu_module._LIVE == {}
    assert fmu_module._LIBRARY_USERS == {}  # every library released (and its PythonFMU state with it)


def _simulate_directly(
    fmus: dict[str, Path], dt: float, n_steps: int, counts: dict[str, int], exchange: str, ts: float
) -> master.SimulationResult:
    with FmuInstance(fmus["plant"], "plant") as plant, FmuInstance(fmus["controller"], "controller") as ctl:
        plant.initialize({}, 0.0, n_steps * dt)
        ctl.initialize({"Ts": ts}, 0.0, n_steps * dt)
        return simulate(
            {"plant": plant, "controller": ctl},
            MK.connections,
            dt=dt,
            n_steps=n_steps,
            step_counts=counts,
            order=MK.order,
            exchange=exchange,
        )


@pytest.mark.parametrize(
    ("dt", "n_steps", "counts", "exchange", "ts", "hand_over"),
    [
        (0.01, 400, {"controller": 1, "plant": 1}, "gauss-seidel", 0.01, 400),  # the paper's circle
        (0.01, 400, {"controller": 1, "plant": 1}, "jacobi", 0.01, 400),
        (0.001, 1000, {"controller": 10, "plant": 1}, "gauss-seidel", 0.01, 1000),  # 10 ms controller, 1 ms plant
        (0.01, 400, {"controller": 1, "plant": 2}, "gauss-seidel", 0.01, 400),  # plant steps cut at every sample
        # a period 1e-14 s too long: its samples leave the grid (by more than 1e-9·dt) after 99 of them
        (0.001, 2000, {"controller": 10, "plant": 1}, "gauss-seidel", 0.01 + 1e-14, 990),
        (0.001, 2000, {"controller": 10, "plant": 1}, "jacobi", 0.01 + 1e-14, 990),
    ],
)
def test_fast_path_equals_the_general_loop_with_the_fmus(
    fmus: dict[str, Path],
    monkeypatch: pytest.MonkeyPatch,
    dt: float,
    n_steps: int,
    counts: dict[str, int],
    exchange: str,
    ts: float,
    hand_over: int,
) -> None:
    """The same FMI calls with the same arguments, so the same rows to the bit (the fast path is only faster)."""
    handed_over: list[int] = []
    run_on_grid = master._run_on_grid

    def spy(*args: object) -> int:  # the real fast loop; only its hand-over row is noted
        handed_over.append(run_on_grid(*args))
        return handed_over[-1]

    monkeypatch.setattr(master, "_run_on_grid", spy)
    fast = _simulate_directly(fmus, dt, n_steps, counts, exchange, ts)
    assert handed_over == [hand_over]
    monkeypatch.setattr(master, "_MAX_PATTERN", 0)  # no repeating schedule: the general loop throughout
    general = _simulate_directly(fmus, dt, n_steps, counts, exchange, ts)
    assert handed_over == [hand_over]  # not called again
    assert fast.status == general.status == "ok"
    np.testing.assert_array_equal(fast.data, general.data)
    assert fast.n_instance_steps == general.n_instance_steps
    assert fast.integers == general.integers


def test_fmu_errors_carry_their_instance(fmus: dict[str, Path]) -> None:
    with FmuInstance(fmus["plant"], "robot") as plant:
        with pytest.raises(FmuError, match=r"mc = -7\.0 is not allowed") as err:
            plant.initialize({"mc": -7.0}, 0.0, 1.0)
    assert err.value.instance == "robot"
