"""Tier (c): ``run.png`` drawn by the forked painter — the same figure, one-line failures, no child left."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.config import RunConfig
from cosim.experiment import RunResult, run
from cosim.painter import PLOTTED_COLUMNS, Painter, PlotError, plot_input
from cosim.plots import plot_run


@pytest.fixture(scope="module")
def result(fmus: dict[str, Path]) -> RunResult:
    # non-default onboard settings, so that the title and panels read more than the defaults
    parameters = {"controller": {"feedback": 1, "encoder_counts": 1024, "dac_bits": 10}, "plant": {"u_max": 1.2}}
    return run(RunConfig(stop_time=4.0, parameters=parameters), fmus)


def _no_children_left() -> bool:
    try:
        os.waitpid(-1, os.WNOHANG)
    except ChildProcessError:
        return True
    return False


def test_the_plotted_columns_are_all_the_figure_reads(result: RunResult, tmp_path: Path) -> None:
    trimmed = plot_input(result)
    assert trimmed.simulation.columns == list(PLOTTED_COLUMNS)
    assert len(result.simulation.columns) > 3 * len(PLOTTED_COLUMNS)  # it does leave most out
    plot_run(result, tmp_path / "full.png")
    plot_run(trimmed, tmp_path / "trimmed.png")
    assert (tmp_path / "full.png").read_bytes() == (tmp_path / "trimmed.png").read_bytes()


def test_the_painter_draws_the_same_figure(result: RunResult, tmp_path: Path) -> None:
    painter = Painter()
    painter.draw(result, tmp_path / "forked.png")
    plot_run(result, tmp_path / "here.png")
    assert (tmp_path / "forked.png").read_bytes() == (tmp_path / "here.png").read_bytes()
    assert _no_children_left()


def test_a_figure_that_cannot_be_written_is_one_line(result: RunResult, tmp_path: Path) -> None:
    painter = Painter()
    with pytest.raises(PlotError, match=r"^run.png could not be drawn: FileNotFoundError") as err:
        painter.draw(result, tmp_path / "missing" / "run.png")
    assert "\n" not in str(err.value)
    assert _no_children_left()


def test_a_painter_that_died_is_one_line(result: RunResult, tmp_path: Path) -> None:
    painter = Painter()
    assert painter._pid is not None
    os.kill(painter._pid, signal.SIGKILL)
    with pytest.raises(PlotError, match="the drawing process was killed by signal 9"):
        painter.draw(result, tmp_path / "run.png")
    assert list(tmp_path.iterdir()) == []  # neither the figure nor the child's partial file
    assert _no_children_left()


def test_a_stopped_painter_cannot_hold_the_run(result: RunResult, tmp_path: Path) -> None:
    # SIGSTOP: it reads no job and answers nothing; a stop request must still end the wait
    from cosim.master import Interrupted

    painter = Painter()
    assert painter._pid is not None
    os.kill(painter._pid, signal.SIGSTOP)
    asked = time.monotonic()
    with pytest.raises(Interrupted, match=r"while drawing run\.png"):
        painter.draw(result, tmp_path / "run.png", should_stop=lambda: time.monotonic() > asked + 0.3)
    assert _no_children_left()  # killed (SIGKILL reaches a stopped process) and reaped
    assert list(tmp_path.iterdir()) == []


def test_a_rejected_run_stops_its_painter(tmp_path: Path, fmus: dict[str, Path]) -> None:
    # bad input with the figure on: the CLI forked a painter first; it must not outlive the run
    assert main(["run", "--set", "plant.mc=-1", "--out", str(tmp_path / "x")]) == 2
    assert _no_children_left()
    assert list(tmp_path.iterdir()) == []
