"""``cosim sweep --predict``: each point's linear prediction beside its co-simulation, on the real FMUs.

The prediction's own physics is ``tests/test_predict_robot.py``'s; here, a real sweep carries it: the
predicted column against the simulated one where linear theory holds (true-state feedback on the
Lissajous figure), the flag and its reason where it does not (256 counts/rev, fast sampling), the note
of a point the model does not describe (the full plant), the same columns on a Dask LocalCluster, the
line in the figures, ``--resume`` with and without the prediction, and bad input as one line.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest

from cosim.predict.config import PREDICTION_NAMES
from cosim.sweep.axes import Axis
from cosim.sweep.figures import build_figures
from cosim.sweep.predicted import PREDICTED_COLUMNS, QUANTISATION
from cosim.sweep.predicted import PREDICTION_NAMES as WRITTEN_NAMES
from cosim.sweep.table import columns_for, point_digest, read_rows

pytestmark = pytest.mark.pythonfmu_binary

#: True-state feedback (the default) on the Lissajous figure: Ts x delay, the window of the second period.
LINEAR = (
    *("--trajectory", "lissajous", "--grid", "controller.Ts=0.01,0.04", "--grid", "controller.delay=0,0.01"),
    *("--stop-time", "128", "--window", "64:128"),
)
#: Odometry on the circle at 2 ms: 256 counts/rev (saturates, quantisation) and a full plant (not modelled).
LEAVES = (
    *("--set", "controller.feedback=odometry", "--dt", "0.002", "--step", "controller=0.002"),
    *("--stop-time", "16", "--window", "8:16", "--zip", "controller.encoder_counts=256,0 plant.model=simplified,full"),
)


def _cosim(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "cosim.cli", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout, env=dict(os.environ))


def _sweep(out: Path, *args: str) -> list[dict[str, Any]]:
    proc = _cosim("sweep", *args, "--out", str(out), "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    _, rows, cut = read_rows(out / "points.csv")
    assert not cut
    return sorted(rows, key=lambda r: r["point"])


def test_the_written_names_are_the_predictions() -> None:
    assert WRITTEN_NAMES == PREDICTION_NAMES


@pytest.fixture(scope="module")
def linear(tmp_path_factory: pytest.TempPathFactory, fmus: dict[str, Path]) -> Path:
    out = tmp_path_factory.mktemp("linear") / "sweep"
    _sweep(out, *LINEAR, "--predict", "--junit", str(out.parent / "junit.xml"))
    return out


def test_the_predicted_column_is_the_cosimulation_where_the_loop_is_linear(linear: Path) -> None:
    """Tolerance 1e-3 (relative): the linearisation neglects terms of second order in the deviation
    (``cosim/predict/robot.py``: a relative error of order 1e-3; measured here at most 4e-7)."""
    columns, rows, _ = read_rows(linear / "points.csv")
    assert columns == columns_for(["controller.Ts", "controller.delay"], predict=True)
    assert len(rows) == 4
    for row in rows:
        assert row["status"] == "ok"
        assert row["predicted.note"] == ""
        assert row["predicted.stable"] is True
        assert row["predicted.saturates"] is False
        assert row["error_rms_window"] > 1e-6  # an error the comparison can see
        assert row["predicted.error_rms"] == pytest.approx(row["error_rms_window"], rel=1e-3)
    # the worker's prediction is what `cosim predict` says for the point's options, to the bit
    row = next(r for r in rows if (r["controller.Ts"], r["controller.delay"]) == (0.04, 0.01))
    proc = _cosim(
        *("predict", "--trajectory", "lissajous", "--step", "controller=0.04", "--set", "controller.delay=0.01"),
        *("--stop-time", "128", "--window", "64:128", "--json"),
    )
    assert proc.returncode == 0, proc.stderr
    expected = json.loads(proc.stdout)["prediction"]
    assert {name: row[f"predicted.{name}"] for name in PREDICTION_NAMES} == expected


def test_the_summary_and_junit_say_they_agree(linear: Path) -> None:
    summary = (linear / "summary.md").read_text()
    assert "## Prediction (`--predict`, factor 2)" in summary
    assert "4 agree within a factor 2, **0 differ**, 0 have no prediction" in summary
    assert "**4 points agree** within a factor 2" in summary
    cases = ET.parse(linear.parent / "junit.xml").getroot().iter("testcase")
    for case in cases:
        out = case.findtext("system-out") or ""
        assert "prediction: agrees within a factor 2" in out
        assert "predicted.error_rms = " in out
        assert case.find("failure") is None
        assert case.find("error") is None


def test_parquet_holds_the_same_prediction(linear: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    _, rows, _ = read_rows(linear / "points.csv")
    table = sorted(pq.read_table(linear / "points.parquet").to_pylist(), key=lambda r: r["point"])
    assert [{c: r[c] for c in PREDICTED_COLUMNS} for r in table] == [
        {c: r[c] for c in PREDICTED_COLUMNS} for r in sorted(rows, key=lambda r: r["point"])
    ]


def test_the_figures_draw_the_prediction_beside_the_simulation(linear: Path) -> None:
    _, rows, _ = read_rows(linear / "points.csv")
    axes = [Axis("controller.Ts", (0.01, 0.04)), Axis("controller.delay", (0.0, 0.01))]
    figures = dict(build_figures(rows, axes, "error_rms_window"))
    ax = figures["error_rms_window-vs-controller.Ts-by-controller.delay"].axes[0]
    simulated = [line for line in ax.get_lines() if line.get_gid() != "predicted" and line.get_marker() == "o"]
    predicted = [line for line in ax.get_lines() if line.get_gid() == "predicted"]
    assert len(simulated) == len(predicted) == 2  # one per delay
    assert [line.get_label() for line in predicted] == ["predicted", "_predicted"]  # one legend entry
    assert "predicted" in [t.get_text() for t in ax.get_legend().get_texts()]
    for sim, pred, delay in zip(simulated, predicted, (0.0, 0.01), strict=True):
        assert pred.get_linestyle() == "--"
        assert pred.get_color() == sim.get_color()
        on = sorted((r for r in rows if r["controller.delay"] == delay), key=lambda r: r["controller.Ts"])
        assert list(pred.get_xdata()) == [r["controller.Ts"] for r in on]
        assert list(pred.get_ydata()) == [r["predicted.error_rms"] for r in on]
    # another metric draws no prediction; nor does a sweep without it
    ax = dict(build_figures(rows, axes, "effort"))["effort-vs-controller.Ts-by-controller.delay"].axes[0]
    assert not [line for line in ax.get_lines() if line.get_gid() == "predicted"]
    plain = [{k: v for k, v in r.items() if not k.startswith("predicted.")} for r in rows]
    ax = dict(build_figures(plain, axes, "error_rms_window"))["error_rms_window-vs-controller.Ts-by-controller.delay"]
    assert not [line for line in ax.axes[0].get_lines() if line.get_gid() == "predicted"]


def test_a_dask_local_cluster_gives_the_same_predicted_columns(linear: Path, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        out = tmp_path / "dask"
        proc = _cosim("sweep", *LINEAR, "--predict", "--no-plot", "--scheduler", c.scheduler_address, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    _, here, _ = read_rows(linear / "points.csv")
    _, there, _ = read_rows(out / "points.csv")
    key = lambda r: r["point"]  # noqa: E731
    assert [{c: r[c] for c in PREDICTED_COLUMNS} for r in sorted(there, key=key)] == [
        {c: r[c] for c in PREDICTED_COLUMNS} for r in sorted(here, key=key)
    ]


def test_where_the_loop_leaves_linear_theory_the_summary_says_why(
    tmp_path: Path, fmus: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "sweep"
    step_summary = tmp_path / "step-summary.md"
    monkeypatch.setenv("GITHUB_STEP_SUMMARY", str(step_summary))
    rows = _sweep(out, *LEAVES, "--predict", "--predict-factor", "3", "--no-plot")
    coarse, full = rows
    assert (coarse["controller.encoder_counts"], full["plant.model"]) == (256, "full")
    # 256 counts/rev at 2 ms: saturated, far from the white-noise prediction
    assert coarse["saturation_fraction"] > 0.5
    assert coarse["error_rms_window"] > 3 * coarse["predicted.error_rms"]
    # the full plant: the note, no numbers
    assert full["status"] == "ok"
    assert full["predicted.note"].startswith("plant.model = 'full' is not modelled by the linear prediction")
    assert all(full[c] is None for c in PREDICTED_COLUMNS if c != "predicted.note")
    summary = (out / "summary.md").read_text().partition("## Prediction")[2]  # the prediction's section
    assert "0 agree within a factor 3, **1 differ**, 1 have no prediction" in summary
    line = next(s for s in summary.splitlines() if s.startswith("| controller.encoder_counts=256"))
    assert QUANTISATION in line
    assert "the run saturated" in line
    line = next(s for s in summary.splitlines() if s.startswith("| controller.encoder_counts=0"))
    assert "no prediction: plant.model = 'full' is not modelled" in line
    assert QUANTISATION not in line  # 0 counts: no quantisation to blame
    assert summary in step_summary.read_text()  # the job's summary page says the same (it has no figures)


def test_without_predict_the_digest_is_the_one_it_always_was() -> None:
    """The digest of a row without the prediction: the text it always hashed (a sweep before --predict resumes)."""
    text = json.dumps(["fmus", "config", [64.0, 128.0]])
    assert point_digest("fmus", "config", (64.0, 128.0)) == hashlib.sha256(text.encode()).hexdigest()[:16]
    assert point_digest("fmus", "config", (64.0, 128.0), predict=True) != point_digest("fmus", "config", (64.0, 128.0))
    assert not [c for c in columns_for(["x"]) if c.startswith("predicted")]


def test_resume_with_predict_runs_again_the_rows_without_it(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "sweep"
    small = ("--grid", "controller.Ts=0.01,0.02", "--stop-time", "16", "--window", "8:16", "--no-plot")
    before = _sweep(out, *small)
    assert "predicted.note" not in before[0]
    proc = _cosim("sweep", "--resume", str(out), "--predict")
    assert proc.returncode == 0, proc.stderr
    assert "2 run now" in proc.stdout
    columns, after, _ = read_rows(out / "points.csv")
    assert columns == columns_for(["controller.Ts"], predict=True)
    assert all(r["predicted.note"] == "" and r["predicted.error_rms"] is not None for r in after)
    assert [r["error_rms_window"] for r in sorted(after, key=lambda r: r["point"])] == [
        r["error_rms_window"] for r in before
    ]
    _, superseded, _ = read_rows(out / "superseded.csv")
    assert sorted(r["digest"] for r in superseded) == sorted(r["digest"] for r in before)
    # resumed again without --predict (study.json has the first sweep's options): a table that carries the
    # prediction keeps it, every row is current
    proc = _cosim("sweep", "--resume", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "0 run now" in proc.stdout
    assert "2 kept from before" in proc.stdout
    assert (out / "summary.md").read_text().count("## Prediction") == 1


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (("--predict-factor", "3"), "cosim sweep: error: --predict-factor '3' needs --predict"),
        (("--predict", "--predict-factor", "1"), "error: --predict-factor '1' must be a finite number > 1"),
        (("--predict", "--predict-factor", "0.5"), "--predict-factor '0.5' must be a finite number > 1"),
        (("--predict", "--predict-factor", "inf"), "--predict-factor 'inf' must be a finite number > 1"),
        (("--predict", "--predict-factor", "nan"), "--predict-factor 'nan' must be a finite number > 1"),
        (("--predict", "--predict-factor", "two"), "cosim sweep: error: --predict-factor 'two' is not a number"),
    ],
)
def test_a_bad_factor_is_one_line_exit_2_nothing_written(tmp_path: Path, args: tuple[str, ...], said: str) -> None:
    out = tmp_path / "sweep"
    proc = _cosim("sweep", "--grid", "controller.Ts=0.01,0.02", "--stop-time", "1", *args, "--out", str(out))
    assert proc.returncode == 2
    assert said in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_against_random_parameters_the_prediction_is_open_markers_of_the_same_colour() -> None:
    """The drawing alone (rows made here): beside each drawn point, its prediction; none where it has no number."""
    rows = [
        {"point": i, "name": f"draw {i}", "status": "ok", "plant.mc": mc, "error_rms": e, "predicted.error_rms": p}
        for i, (mc, e, p) in enumerate([(8.0, 1e-4, 1.1e-4), (8.5, 2e-4, None), (9.0, 3e-4, 2.9e-4)])
    ]
    figures = dict(build_figures(rows, [Axis("plant.mc", (), kind="random")], "error_rms"))
    ax = figures["error_rms-scatter"].axes[0]
    (simulated,) = [line for line in ax.get_lines() if line.get_label() == "finished"]
    (predicted,) = [line for line in ax.get_lines() if line.get_gid() == "predicted"]
    assert predicted.get_label() == "predicted"
    assert predicted.get_color() == simulated.get_color()
    assert predicted.get_markerfacecolor() == "none"
    assert list(predicted.get_xdata()) == [8.0, 9.0]
    assert list(predicted.get_ydata()) == [1.1e-4, 2.9e-4]


def test_a_superseded_table_of_other_columns_keeps_every_row(tmp_path: Path) -> None:
    """Rows superseded without the prediction, then with it: one superseded.csv of both columns, every row kept."""
    from cosim.sweep.table import append_superseded

    plain, predicted = columns_for(["x"]), columns_for(["x"], predict=True)
    append_superseded(tmp_path, plain, [{"point": 0, "name": "a", "x": 1.0, "status": "ok", "digest": "d0"}])
    row = {"point": 0, "name": "a", "x": 1.0, "status": "ok", "digest": "d1", "predicted.note": "why"}
    append_superseded(tmp_path, predicted, [row])
    columns, rows, cut = read_rows(tmp_path / "superseded.csv")
    assert not cut
    assert columns == predicted
    assert [(r["digest"], r["predicted.note"]) for r in rows] == [("d0", ""), ("d1", "why")]


@pytest.mark.parametrize(
    ("simulated", "predicted", "kind"),
    [
        *[(1.0, 1.0, "agrees"), (2.0, 1.0, "agrees"), (0.5, 1.0, "agrees")],
        *[(2.01, 1.0, "differs"), (0.49, 1.0, "differs"), (0.0, 1e-9, "differs"), (1e-9, 0.0, "differs")],
        *[(0.0, 0.0, "agrees"), (None, 1.0, "not compared")],
    ],
)
def test_the_factor_is_a_ratio_both_ways(simulated: float | None, predicted: float, kind: str) -> None:
    from cosim.sweep.predicted import compare

    row = {"status": "ok", "error_rms": simulated, "predicted.error_rms": predicted, "predicted.note": ""}
    assert compare(row, "error_rms", 2.0, None).kind == kind
    assert compare({**row, "status": "failed"}, "error_rms", 2.0, None).kind == "not compared"
