"""Tier (c): ``cosim run`` as a user runs it, in a subprocess, and its bad-input handling."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main

#: The FMUs check these values themselves (their parameter names, their bounds): a case needs them built.
NEEDS_FMUS = pytest.mark.pythonfmu_binary


def _cosim(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True, timeout=600)


def _load(out: Path) -> tuple[dict, dict[str, np.ndarray]]:
    metrics = json.loads((out / "metrics.json").read_text())
    with (out / "results.csv").open() as f:
        header = next(csv.reader(f))
    data = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1)
    return metrics, {name: data[:, i] for i, name in enumerate(header)}


@pytest.mark.pythonfmu_binary
@pytest.mark.parametrize(
    ("args", "stop", "hold"),
    [((), 32.0, 24.0), (("--trajectory", "lissajous"), 256.0, 192.0)],
    ids=["circle", "lissajous"],
)
def test_paper_runs(tmp_path: Path, args: tuple[str, ...], stop: float, hold: float) -> None:
    out = tmp_path / "run"
    proc = _cosim("run", "--dt", "0.01", *args, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert str(out) in proc.stdout
    assert "error_final" in proc.stdout
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "results.csv", "run.png"]
    assert (out / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    metrics, cols = _load(out)
    assert metrics["status"] == "ok"
    assert metrics["error_final"] < 1e-3  # the error settles after the hold
    assert metrics["final_time"] == stop
    assert metrics["rows"] == round(stop / 0.01) + 1
    np.testing.assert_allclose(cols["time"], np.arange(metrics["rows"]) * 0.01, rtol=0, atol=1e-12)
    assert cols["time"][0] == 0.0
    assert "plant.x" in cols
    assert "controller.u1" in cols
    assert set(metrics["fmus"]) == {"plant", "controller"}
    assert all(f["guid"] for f in metrics["fmus"].values())
    assert metrics["config"]["dt"] == 0.01
    for key in ("error_rms", "error_max", "saturation_fraction", "effort"):
        assert isinstance(metrics[key], float)
    first_seconds = cols["time"] < 2.0
    applied = np.maximum(np.abs(cols["plant.u1"]), np.abs(cols["plant.u2"]))
    # both start from rest (the circle 0.9 m off): the torques hit the 1.5 N·m limit at first
    assert applied[0] == 1.5
    assert (applied[first_seconds] == 1.5).mean() > (0.2 if stop == 32.0 else 0.01)
    assert metrics["saturation_fraction"] > 0.0
    assert np.abs(cols["plant.u1"]).max() <= 1.5


@pytest.mark.pythonfmu_binary
def test_the_full_plant_runs_the_circle(tmp_path: Path) -> None:
    """The simplified controller on the full plant: the run completes and the body stays bounded.

    Measured (h_max = 0.002, Ts = 0.01): alpha between -0.392 and +0.511 rad (the phase-1 numbers of the model
    alone), alpha_rms 0.188 rad, beyond 0.1 rad 62 % of the time; error_rms 0.182 m (0.187 on the simplified plant).
    """
    out = tmp_path / "full"
    proc = _cosim("run", "--no-plot", "--set", "plant.model=full", "--set", "plant.h_max=0.002", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    metrics, cols = _load(out)
    assert metrics["status"] == "ok"
    alpha = cols["plant.alpha_body"]
    assert np.all(np.isfinite(alpha))
    assert metrics["alpha_max"] == np.abs(alpha).max()
    assert 0.3 < metrics["alpha_max"] < 0.7  # swings, bounded well below pi/2: measured 0.511 rad
    assert alpha.min() < -0.3  # both ways: measured -0.392 rad
    assert 0.0 < metrics["alpha_rms"] < metrics["alpha_max"]
    assert 0.0 < metrics["alpha_beyond_fraction"] < 1.0
    # the share of time beyond 0.1 rad, each row standing for the step it starts
    assert metrics["alpha_beyond_fraction"] == pytest.approx(np.mean(np.abs(alpha[:-1]) > 0.1), rel=1e-12)
    assert np.abs(cols["plant.alpha_dot"]).max() > 0.0
    assert metrics["error_final"] < 0.05  # it still converges after the hold (measured 0.0074 m)


@pytest.mark.pythonfmu_binary
def test_cli_options_reach_the_fmus(tmp_path: Path) -> None:
    out = tmp_path / "r"
    code = main(
        [
            "run",
            "--dt",
            "0.002",
            "--step",
            "controller=0.01",
            "--stop-time",
            "2",
            "--no-plot",
            "--set",
            "plant.mc=7.5",
            "--set",
            "controller.e=0.15",
            "--exchange",
            "jacobi",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    metrics, cols = _load(out)
    assert metrics["config"] == {
        "dt": 0.002,
        "stop_time": 2.0,
        "steps": {"controller": 0.01},
        "parameters": {"plant": {"mc": 7.5}, "controller": {"e": 0.15}},
        "exchange": "jacobi",
    }
    assert metrics["control_point"]["e"] == 0.15
    assert metrics["controller_samples"] == 200
    assert not (out / "run.png").exists()
    u = cols["plant.u1"][:-1].reshape(-1, 5)
    assert (u == u[:, :1]).all()  # the torque is held over the controller's 5 base steps


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--dt", "0"], "dt = 0.0 is not allowed"),
        (["--dt", "-0.01"], "dt = -0.01 is not allowed"),
        (["--dt", "nan"], "dt = nan is not allowed"),
        (["--dt", "inf"], "dt = inf is not allowed"),
        (["--dt", "fast"], "dt = 'fast' is not a number"),
        (["--step", "controller=0.015"], "controller step = 0.015 s is not allowed"),
        (["--step", "controller=-0.01"], "controller step"),
        (["--step", "brain=0.01"], "unknown instance 'brain'"),
        (["--step", "controller"], "INSTANCE=SECONDS"),
        (["--stop-time", "0"], "stop time = 0.0 is not allowed"),
        (["--stop-time", "-3"], "stop time = -3.0 is not allowed"),
        (["--set", "robot.mc=7"], "unknown instance 'robot'"),
        pytest.param(
            ["--set", "plant.wheelbase=3"],
            "plant.wheelbase is not a parameter of MKRobotPlant; valid:",
            marks=NEEDS_FMUS,
        ),
        (["--set", "plant.mc=heavy"], "plant.mc = 'heavy' is not a number"),
        (["--set", "plant.mc"], "INSTANCE.PARAM=VALUE"),
        pytest.param(
            ["--set", "plant.mc=-7"],
            "plant.mc = -7.0 is not allowed: masses, lengths and radii must be > 0",
            marks=NEEDS_FMUS,
        ),
        pytest.param(["--set", "plant.R=0"], "plant.R = 0.0 is not allowed", marks=NEEDS_FMUS),
        pytest.param(
            ["--set", "plant.g=-1"], "plant.g = -1.0 is not allowed: it must be a finite number > 0", marks=NEEDS_FMUS
        ),
        pytest.param(
            ["--set", "plant.model=full", "--set", "plant.l=-0.1"], "plant.l = -0.1 is not allowed", marks=NEEDS_FMUS
        ),
        (
            ["--set", "plant.model=rigid"],
            "plant.model = 'rigid' is not a known model choice; choose one of: simplified, full",
        ),
        pytest.param(
            ["--set", "plant.model=full", "--set", "plant.mo=1e56"],
            "plant.mo = 1e+56 is not allowed: with model = full, the full model's mass matrix must be positive",
            marks=NEEDS_FMUS,
        ),
        pytest.param(["--set", "controller.d=-0.2"], "controller.d = -0.2 is not allowed", marks=NEEDS_FMUS),
        pytest.param(
            ["--set", "controller.e=0"],
            "controller.e = 0.0 is not allowed: the decoupling matrix H is singular",
            marks=NEEDS_FMUS,
        ),
        pytest.param(
            ["--set", "controller.delta=1.5707963267948966"], "singular for delta = pi/2 + k*pi", marks=NEEDS_FMUS
        ),
        pytest.param(
            ["--set", "controller.delta=-4.71238898038469"], "singular for delta = pi/2 + k*pi", marks=NEEDS_FMUS
        ),
        (["--trajectory", "square"], "'square' is not a known trajectory choice; choose one of: circle, lissajous"),
        (["--set", "controller.trajectory=figure8"], "'figure8' is not a known trajectory"),
        (["--exchange", "sideways"], "invalid choice: 'sideways'"),
    ],
)
def test_bad_input_is_one_line_exit_2_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], words: str
) -> None:
    out = tmp_path / "new" / "run"
    try:
        code = main(["run", "--no-plot", *args, "--out", str(out)])
    except SystemExit as exc:  # argparse's own checks (choices) exit from inside parse_args
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1, err
    assert words in err, err
    assert not (tmp_path / "new").exists()  # not even the parent folder is left


@pytest.mark.pythonfmu_binary
def test_bad_input_in_a_subprocess_has_no_traceback(tmp_path: Path) -> None:
    proc = _cosim("run", "--set", "controller.e=0", "--out", str(tmp_path / "x"))
    assert proc.returncode == 2
    assert proc.stderr.startswith("cosim run: error: controller.e = 0.0")
    assert proc.stderr.count("\n") == 1
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""
    assert not (tmp_path / "x").exists()


def test_existing_results_are_never_touched(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "done"
    out.mkdir()
    (out / "results.csv").write_text("precious\n")
    assert main(["run", "--no-plot", "--out", str(out)]) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["results.csv"]
    assert (out / "results.csv").read_text() == "precious\n"


@pytest.mark.pythonfmu_binary
def test_an_empty_output_folder_is_used(tmp_path: Path) -> None:
    out = tmp_path / "empty"
    out.mkdir()
    assert main(["run", "--no-plot", "--stop-time", "1", "--out", str(out)]) == 0
    assert (out / "metrics.json").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["empty"]  # no staging folder left


def test_unwritable_output_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["run", "--no-plot", "--out", str(blocker / "run")]) == 2
    err = capsys.readouterr().err
    assert "cannot be written" in err
    assert err.count("\n") == 1


@pytest.mark.pythonfmu_binary
def test_failed_simulation_keeps_rows_and_exits_1(tmp_path: Path) -> None:
    out = tmp_path / "boom"
    proc = _cosim(
        "run",
        "--out",
        str(out),
        "--set",
        "controller.K1_1=1e4",
        "--set",
        "controller.K1_2=1e4",
        "--set",
        "controller.u_max=1e300",
        "--set",
        "plant.u_max=1e300",
    )
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    metrics, cols = _load(out)
    assert metrics["status"] == "failed"
    assert "non-finite" in metrics["message"]
    assert len(cols["time"]) == metrics["rows"] < 3201
    assert (out / "run.png").exists()


def test_too_many_steps_is_bad_input(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["run", "--dt", "1e-310", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "is more than 10,000,000 steps of dt = 1e-310 s" in err
    assert err.count("\n") == 1


@pytest.mark.pythonfmu_binary
def test_concurrent_runs_claim_different_default_folders(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "cosim.cli", "run", "--stop-time", "2", "--no-plot"]
    procs = [subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(3)]
    assert [p.wait(timeout=300) for p in procs] == [0, 0, 0]
    folders = sorted((tmp_path / "results").iterdir())
    assert len(folders) == 3  # started within a second: the same stamp, then -2, -3
    assert all((f / "metrics.json").exists() for f in folders)


def test_sigterm_leaves_no_folder_behind(tmp_path: Path, fmus: dict[str, Path]) -> None:
    import signal
    import time

    out = tmp_path / "long"
    cmd = [sys.executable, "-m", "cosim.cli", "run", "--trajectory", "lissajous", "--dt", "0.0005", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while not (out / ".cosim-partial").exists():
        assert time.monotonic() < deadline
        assert proc.poll() is None
        time.sleep(0.05)
    time.sleep(1.5)  # well into the 512,000 steps (the fmus fixture has built the FMUs)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 128 + signal.SIGTERM
    err = proc.stderr.read().decode() if proc.stderr else ""
    assert "interrupted by signal 15 (stopped at t = " in err  # inside the run, between two steps
    assert list(tmp_path.iterdir()) == []  # neither the claimed folder nor the staging one
