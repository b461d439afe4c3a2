"""``cosim predict``: the linear prediction of the run its options describe, through the CLI.

The prediction's own physics is ``tests/test_predict_robot.py``'s (against the co-simulation, finite
differences, a Monte-Carlo).  Here: the options reach the prediction as they reach a run (the
predicted error against a co-simulation of the same options), bad input is what ``cosim run`` says,
in the same words, and what the linear model does not describe is one line naming the setting.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.config import RunConfig
from cosim.experiment import run
from cosim.mk_metrics import window_rms

pytestmark = pytest.mark.pythonfmu_binary


def _cosim(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True, timeout=600)


def _predicted(*args: str) -> dict:
    done = _cosim("predict", *args, "--json")
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    return json.loads(done.stdout)


#: Options away from every default the prediction reads: the Lissajous figure, a 40 ms controller on a
#: 10 ms grid, a delay, a heavier plant than the controller's model, other gains and control point.
OPTIONS = (
    "--trajectory", "lissajous", "--stop-time", "192", "--step", "controller=0.04",
    "--set", "controller.delay=0.01", "--set", "plant.mc=7.5", "--set", "controller.K0_1=6",
    "--set", "controller.K1_2=4", "--set", "controller.e=0.15",
)  # fmt: skip


def test_the_prediction_is_the_cosimulation_of_the_same_options(fmus: dict[str, Path]) -> None:
    """Measured: 1.2106016e-4 m predicted, 1.2105953e-4 m in the co-simulation's window: 5.2e-6 apart (relative).

    The tolerance, 1e-3 relative: the linearisation neglects terms of second order in the deviation
    (the deviation is ~1e-3 of the motion here, ``cosim/predict/robot.py``); the plant's RK4 error at
    h = 0.01 s is below 1e-8 m.
    """
    document = _predicted(*OPTIONS, "--window", "64:128")
    assert document["window"] == [64.0, 128.0]
    assert document["Ts"] == 0.04
    assert document["delay"] == 0.01
    predicted = document["prediction"]
    assert predicted["stable"] is True
    assert predicted["saturates"] is False
    parameters = {
        "controller": {"trajectory": 2, "delay": 0.01, "K0_1": 6.0, "K1_2": 4.0, "e": 0.15},
        "plant": {"mc": 7.5},
    }
    config = RunConfig(dt=0.01, stop_time=192.0, steps={"controller": 0.04}, parameters=parameters)
    result = run(config, fmus)
    simulated = window_rms(result.simulation, config.values(), 64.0, 128.0)
    assert simulated is not None
    assert predicted["error_rms"] == pytest.approx(simulated, rel=1e-3)
    assert simulated > 1e-5  # an error the comparison can see (the circle's is ~1e-15)


def test_jacobi_is_one_sample_of_delay() -> None:
    """The Jacobi exchange delays the torque by one controller step (equal to the bit in the FMUs)."""
    jacobi = _predicted("--trajectory", "lissajous", "--exchange", "jacobi", "--step", "controller=0.02")
    delayed = _predicted("--trajectory", "lissajous", "--set", "controller.delay=0.02", "--step", "controller=0.02")
    assert jacobi["delay"] == 0.02
    assert jacobi["prediction"] == delayed["prediction"]
    plain = _predicted("--trajectory", "lissajous", "--step", "controller=0.02")
    assert plain["prediction"]["error_rms"] < jacobi["prediction"]["error_rms"]


@pytest.mark.parametrize(
    "args",
    [
        ("--set", "controller.delay=0.02"),
        ("--set", "plant.mc=-7"),
        ("--set", "controller.gyro_bias=0.1"),
        ("--set", "plant.l=-1"),
        ("--set", "controller.nonsense=1"),
        ("--dt", "0"),
        ("--stop-time", "-1"),
        ("--trajectory", "square"),
        ("--exchange", "jacobi", "--set", "controller.delay=0.001"),
        ("--set", "controller.Ts=0.03"),
        ("--step", "controller=0.015"),
        ("--set", "controller.feedback=odometry", "--set", "controller.velocity_window=1"),
    ],
)
def test_bad_input_is_what_cosim_run_says(args: tuple[str, ...], tmp_path: Path) -> None:
    ran = _cosim("run", *args, "--out", str(tmp_path / "out"), "--no-plot")
    predicted = _cosim("predict", *args)
    assert ran.returncode == predicted.returncode == 2
    said = ran.stderr.strip().splitlines()
    assert len(said) == 1
    assert said[0].startswith("cosim run: error: ")
    assert predicted.stderr == ran.stderr.replace("cosim run: error: ", "cosim predict: error: ", 1)
    assert predicted.stdout == ""
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--set", "plant.model=full"), "plant.model = 'full' is not modelled by the linear prediction"),
        (
            ("--set", "controller.jitter=0.002", "--set", "controller.feedback=odometry"),
            "controller.jitter = 0.002 is not modelled",
        ),
        (("--set", "controller.arithmetic=fixed"), "controller.arithmetic = 'fixed' is not modelled"),
        (
            (
                "--set",
                "controller.feedback=odometry",
                "--set",
                "controller.body_rate=gyro",
                "--set",
                "controller.gyro_bias=0.01",
            ),
            "controller.gyro_bias = 0.01 is not modelled",
        ),
        (("--step", "plant=0.02", "--step", "controller=0.02"), "plant step 0.02 s is not modelled"),
        (
            ("--step", "controller=0.03", "--stop-time", "30"),
            "controller.Ts = 0.03 is not modelled by the linear prediction: it must divide",
        ),
        (("--window", "5:30"), "window 5.0:30.0 is not allowed: the prediction needs 0 <= START < STOP <= 24.0 s"),
        (("--window", "abc"), "--window 'abc' is not START:STOP in seconds"),
        (
            ("--stop-time", "10"),
            "the default window 8.0:16.0 (the circle's second period) does not fit in the run, which stops at 10 s: "
            "give --window START:STOP with STOP <= 10.0 s",
        ),
        (("--window", "9:8"), "window 9.0:8.0 is not allowed"),
    ],
)
def test_what_the_linear_model_does_not_describe_is_one_line(args: tuple[str, ...], words: str) -> None:
    done = _cosim("predict", *args)
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"cosim predict: error: {words}"), lines[0]


def test_saturation_is_said() -> None:
    """The circle starts 0.9 m off at u_max = 1.5; with u_max = 0.1 even its steady torques (0.19 N·m) saturate."""
    done = _cosim("predict", "--set", "controller.u_max=0.1", "--set", "plant.u_max=0.1")
    assert done.returncode == 0
    assert "the torques saturate, and the prediction does not hold" in done.stderr


def test_the_odometry_options_reach_the_prediction() -> None:
    """The rate estimator and its window, the encoders: each changes the predicted error (white quantisation)."""
    base = ("--trajectory", "lissajous", "--set", "controller.feedback=odometry")
    backward = _predicted(*base)["prediction"]
    squares = _predicted(*base, "--set", "controller.velocity_estimator=least_squares")["prediction"]
    wider = _predicted(
        *base, "--set", "controller.velocity_estimator=least_squares", "--set", "controller.velocity_window=8"
    )["prediction"]
    coarse = _predicted(*base, "--set", "controller.encoder_counts=1024")["prediction"]
    assert len({backward["error_rms"], squares["error_rms"], wider["error_rms"], coarse["error_rms"]}) == 4
    assert backward["error_rms_stochastic"] == 0.0  # ideal encoders: no quantisation noise
    assert coarse["error_rms_stochastic"] > 0.0


def test_jitter_and_the_rate_estimate_error_reach_the_prediction() -> None:
    """The controller's jitter and its distribution change the prediction; odometry gives a rate estimate error.

    The prediction is the library's for the same loop (``cosim.predict.robot``): equal to the last digit
    that JSON keeps; true-state feedback reads the rates themselves (0 error), odometry lags behind them.
    """
    from cosim.predict.robot import Loop, predict

    base = ("--trajectory", "lissajous", "--step", "controller=0.04", "--window", "16:80")
    periodic = _predicted(*base)["prediction"]
    uniform = _predicted(*base, "--set", "controller.jitter=0.02")["prediction"]
    normal = _predicted(*base, "--set", "controller.jitter=0.02", "--set", "controller.jitter_distribution=normal")[
        "prediction"
    ]
    assert periodic["error_rms"] < normal["error_rms"] < uniform["error_rms"]  # the uniform's spread is wider
    direct = predict(Loop(Ts=0.04, dt=0.001, window=(16.0, 80.0), jitter=0.02))
    assert uniform["error_rms"] == pytest.approx(direct.error_rms, rel=1e-12)
    assert periodic["rate_error_rms"] == 0.0
    odometry = _predicted(*base, "--set", "controller.feedback=odometry")["prediction"]
    assert odometry["rate_error_rms"] > 0.0


def test_the_text_names_the_jitter_and_the_rate_estimate_error() -> None:
    jittered = _cosim("predict", "--trajectory", "lissajous", "--set", "controller.jitter=0.004")
    assert jittered.returncode == 0, jittered.stderr
    assert "jitter = 0.004 s (uniform)" in jittered.stdout.splitlines()[0]
    assert "rate_error_rms" not in jittered.stdout  # true-state feedback: no estimate
    odometry = _cosim("predict", "--trajectory", "lissajous", "--set", "controller.feedback=odometry")
    assert odometry.returncode == 0, odometry.stderr
    (line,) = [x for x in odometry.stdout.splitlines() if x.split()[0] == "rate_error_rms"]
    document = _predicted("--trajectory", "lissajous", "--set", "controller.feedback=odometry")
    assert float(line.split()[1]) == pytest.approx(document["prediction"]["rate_error_rms"], rel=1e-5)  # %.6g
