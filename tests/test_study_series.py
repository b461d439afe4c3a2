"""docs/study/series.py: what it draws is what ``cosim run`` of the same configuration writes; bad arguments.

The script runs its configurations through :func:`cosim.run`; these tests run it on a short stop time,
then run each configuration again with the ``cosim run`` command, and compare the script's table (the
arrays its figure draws) with an error computed here from the run's ``results.csv`` and the paper's
formulas (5), (12) and (13), not with the script's or the project's own code.  The committed series
(``docs/study/full/series.json``) are checked against the committed sweep tables of the same
configurations.
"""

from __future__ import annotations

import csv
import functools
import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from cosim.sweep.table import read_rows

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "docs" / "study" / "series.py"
STOP = 1.0  # [s] a short run: the full plant's body swings from the first samples on
TS = 0.04  # [s] the controller's period of the short runs
E = 0.1  # [m] the paper's control point e (delta = 0): the controller's defaults, which the script keeps


@functools.cache
def _module() -> ModuleType:
    """The script as a module (registered, as its dataclass needs)."""
    spec = importlib.util.spec_from_file_location("study_series", SCRIPT)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _script(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=600)


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    names, body = rows[0], rows[1:]
    return {n: np.array([float(r[i]) if r[i] else math.nan for r in body]) for i, n in enumerate(names)}


def _reference(trajectory: str, t: np.ndarray) -> np.ndarray:
    """zeta_d(t) [m] as the paper writes (12) and (13): the figure, then its end point."""
    if trajectory == "circle":
        w, end = math.pi / 4, 24.0
        zd = np.column_stack((np.cos(w * t), np.sin(w * t)))
        zd[t >= end] = (math.cos(w * end), math.sin(w * end))
    else:
        end = 192.0
        zd = np.column_stack((np.cos(math.pi * t / 32) - 0.9, np.sin(math.pi * t / 16)))
        zd[t >= end] = (math.cos(math.pi * end / 32) - 0.9, math.sin(math.pi * end / 16))
    return zd


@pytest.fixture(scope="module")
def short(fmus: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("series") / "out"
    done = _script("--out", str(out), "--stop-time", f"{STOP:g}", "--periods", f"{TS:g}")
    assert done.returncode == 0, done.stderr
    return out


CONFIGS = [(t, p, f) for t in ("circle", "lissajous") for p in ("simplified", "full") for f in ("ideal", "odometry")]


@pytest.mark.parametrize(("trajectory", "plant", "feedback"), CONFIGS)
def test_what_it_draws_is_what_cosim_run_writes(
    short: Path, tmp_path: Path, trajectory: str, plant: str, feedback: str
) -> None:
    table = _read_csv(short / f"series-{trajectory}-{TS * 1e3:g}ms.csv")
    run = tmp_path / "run"
    options = [f"--set=plant.model={plant}", "--set=plant.h_max=0.002", f"--set=controller.feedback={feedback}"]
    if feedback == "odometry":
        options.append("--set=controller.encoder_counts=4096")
    command = [sys.executable, "-m", "cosim.cli", "run", "--trajectory", trajectory, "--dt", "0.01"]
    command += ["--step", f"controller={TS:g}", "--stop-time", f"{STOP:g}", *options, "--out", str(run), "--no-plot"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    rows = _read_csv(run / "results.csv")
    t = rows["time"]
    np.testing.assert_array_equal(table["time"], t)  # the same rows: one per base step of 10 ms
    zeta = np.column_stack(
        (rows["plant.x"] + E * np.cos(rows["plant.theta"]), rows["plant.y"] + E * np.sin(rows["plant.theta"]))
    )
    error = np.hypot(*(zeta - _reference(trajectory, t)).T)
    # the same doubles in, two ways of writing (5) and the reference: they round apart by a few ulps of the
    # positions (about 1 m, 2.2e-16 m an ulp), far below the 1e-4 m the four runs' errors differ by (below;
    # measured: at least 4.0e-4 m)
    np.testing.assert_allclose(table[f"{plant}/{feedback}/error"], error, rtol=0, atol=1e-12)
    # alpha is the plant's output, written with 17 significant digits by both: equal to the bit
    np.testing.assert_array_equal(table[f"{plant}/{feedback}/alpha"], rows["plant.alpha_body"])
    # the check tells the runs apart: every other run of the figure is farther than the tolerance from this one
    for other in ("simplified/ideal", "simplified/odometry", "full/ideal", "full/odometry"):
        if other != f"{plant}/{feedback}":
            assert np.max(np.abs(table[f"{other}/error"] - error)) > 1e-4, other


def test_the_figure_draws_the_table(short: Path) -> None:
    series = _module()
    for trajectory in ("circle", "lissajous"):
        stem = short / f"series-{trajectory}-{TS * 1e3:g}ms"
        assert stem.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        table = _read_csv(stem.with_suffix(".csv"))
        fig = series.figure(table, "t", series.WINDOWS[trajectory])
        axes = fig.axes  # row by row: the errors of each plant, then the alphas
        for j, plant in enumerate(series.PLANTS):
            error, alpha = axes[j], axes[len(series.PLANTS) + j]
            assert error.get_title() == f"{plant} plant"
            assert [line.get_label() for line in error.get_lines()[:2]] == [f[2] for f in series.FEEDBACKS]
            for i, (feedback, *_) in enumerate(series.FEEDBACKS):
                drawn = error.get_lines()[i]
                np.testing.assert_array_equal(drawn.get_xdata(), table["time"])
                np.testing.assert_array_equal(drawn.get_ydata(), np.maximum(table[f"{plant}/{feedback}/error"], 1e-15))
                np.testing.assert_array_equal(alpha.get_lines()[i].get_ydata(), table[f"{plant}/{feedback}/alpha"])


def test_its_summary_names_every_run(short: Path) -> None:
    runs = json.loads((short / "series.json").read_text())["runs"]
    assert [(r["trajectory"], r["plant"], r["feedback"]) for r in runs] == CONFIGS
    assert all(r["status"] == "ok" and r["Ts"] == TS and r["config"]["stop_time"] == STOP for r in runs)
    # a 1 s run ends before the window of the metrics opens (10 s): none, rather than a number of the start-up
    assert all(r["metrics"]["error_rms_window"] is None for r in runs)


def test_swing_on_signals_of_known_frequency() -> None:
    series = _module()
    time = np.arange(0, 3201) * 0.01  # the 32 s circle's rows at dt = 10 ms
    omega = 3.0  # [rad/s]
    alpha = 0.3 * np.sin(omega * time + 0.1) + 0.02  # a swing about a tilt
    u1 = np.where(np.arange(time.size) // 4 % 2 == 0, 1.0, -1.0)  # alternating at every 40 ms sample
    got = series.swing(time, alpha, u1, 0.04, (10.0, 24.0))
    # crossings are found to a row (10 ms) at each end of a span of 13 s: 2 x 0.01 / 13 = 0.15 % of omega
    assert got["alpha_frequency"] == pytest.approx(omega, rel=2e-3)
    assert got["torque_reversals"] == 1.0
    assert got["alpha_envelope"][0][:2] == [0.0, 2.0]
    assert len(got["alpha_envelope"]) == 16
    assert all(e[2] == pytest.approx(0.32, abs=1e-3) for e in got["alpha_envelope"])  # 0.3 + 0.02, sampled
    assert [s[:2] for s in got["torque_reversal_spans"]] == [e[:2] for e in got["alpha_envelope"]]
    assert {s[2] for s in got["torque_reversal_spans"]} == {1.0}
    held = series.swing(time, alpha, np.ones(time.size), 0.04, (10.0, 24.0))
    assert held["torque_reversals"] == 0.0
    assert {s[2] for s in held["torque_reversal_spans"]} == {0.0}
    # alternating only before the window (t < 10 s): no sample of the window reverses, all of the first five spans do
    switched = series.swing(time, alpha, np.where(time < 10.0, u1, 1.0), 0.04, (10.0, 24.0))
    assert switched["torque_reversals"] == 0.0
    assert [s[2] for s in switched["torque_reversal_spans"]][:6] == [1.0] * 5 + [0.0]


@pytest.mark.parametrize(
    ("args", "says"),
    [
        ([], "the following arguments are required: --out"),
        (["--periods", "0"], "'0' is not allowed; it must be a finite number > 0"),
        (["--periods", "0.01,x"], "'x' is not a number"),
        (["--periods", "0.015"], "controller step"),
        (["--stop-time", "-1"], "'-1' is not allowed"),
        (["--stop-time", "1.005"], "stop time"),
        (["--trajectories", "square"], "'square' is not a trajectory"),
        (["--periods", "0.01,0.01"], "each value once"),
        (["--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(tmp_path: Path, args: list[str], says: str) -> None:
    out = tmp_path / "out"
    done = _script("--out", str(out), *args) if args else _script()
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    assert done.stderr.startswith("series.py: "), done.stderr
    assert says in done.stderr
    assert not out.exists()  # nothing made, nothing run


def test_an_out_that_is_a_file_is_one_line(tmp_path: Path) -> None:
    out = tmp_path / "file"
    out.write_text("mine")
    done = _script("--out", str(out))
    assert (done.returncode, done.stderr) == (2, f"series.py: --out {str(out)!r} is not a folder\n")
    assert out.read_text() == "mine"


def _sweep_row(sweep: str, run: dict[str, Any]) -> dict[str, Any]:
    _, rows, cut = read_rows(ROOT / "docs" / "study" / sweep / "points.csv")
    assert not cut
    (row,) = [
        r
        for r in rows
        if (r["controller.Ts"], r["plant.model"], r["controller.feedback"], r["controller.K0_1"])
        == (run["Ts"], run["plant"], run["feedback"], 10.0)
    ]
    return row


def test_the_committed_series_are_the_sweeps_points() -> None:
    """Each committed series run has the metrics of the sweep's point of the same configuration (paper's gains)."""
    folder = ROOT / "docs" / "study" / "full"
    runs = json.loads((folder / "series.json").read_text())["runs"]
    assert {(r["trajectory"], r["Ts"]) for r in runs} == {
        (t, ts) for t in ("circle", "lissajous") for ts in (0.01, 0.04)
    }
    for run in runs:
        assert (folder / run["figure"]).is_file()
        row = _sweep_row({"circle": "gains", "lissajous": "lissajous"}[run["trajectory"]], run)
        # the same configuration on the same 10 ms grid (the script sets no encoders for the true state, which
        # reads none): the same run, its metrics numpy's means over the same rows, within a few ulps (as in
        # test_study: numpy versions differ in the last bits)
        for key in ("error_rms_window", "error_rms", "alpha_max", "alpha_rms", "alpha_beyond_fraction"):
            assert run["metrics"][key] == pytest.approx(row[key], rel=4 * 2.0**-52, abs=0), key
