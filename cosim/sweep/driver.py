"""A whole sweep: the output folder, the points to run, the table as they finish, then gates, figures, reports.

The folder of a sweep::

    study.json        the study (what ``--resume`` checks and replays) and the FMUs' digest
    points.csv        one row per point, valid after every row
    points.parquet    the same, at the end (when pyarrow is installed)
    superseded.csv    rows a resumed sweep no longer counts (their FMUs or configuration changed)
    sensitivity.json  Sobol' or Morris indices (--method sobol, morris)
    summary.md        points, gates, figures; also appended to $GITHUB_STEP_SUMMARY
    *.png             the figures
    runs/NNNN/        results.csv and metrics.json of point NNNN (--keep-runs)
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from ..errors import ConfigError
from ..mk_metrics import METRIC_NAMES
from .point import PointResult, PointTask
from .spec import Point, Study
from .table import (
    TABLE,
    TableWriter,
    append_superseded,
    columns_for,
    fmu_digest,
    point_digest,
    read_rows,
    rewrite,
    write_parquet,
)

__all__ = ["Outcome", "SweepFolder", "run_sweep"]

STUDY_FILE = "study.json"
#: The files a sweep writes into its folder (besides its figures, *.png, and runs/)
OWN_FILES = frozenset((STUDY_FILE, TABLE, "points.parquet", "superseded.csv", "sensitivity.json", "summary.md"))
_FORMAT = 1


class Executor(Protocol):
    def run(
        self,
        tasks: Sequence[PointTask],
        on_done: Callable[[PointResult], None],
        on_start: Callable[[int], None] | None = None,
        should_stop: Callable[[], bool] = ...,
    ) -> None: ...


@dataclass
class Outcome:
    """What a sweep did: rows (current, by point), the points it ran now, whether it was stopped, files written."""

    rows: list[dict[str, Any]]
    ran: int
    kept: int
    stopped: bool
    failures: list[Any] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    sensitivity: dict[str, Any] | None = None


class SweepFolder:
    """The output folder of a sweep: claimed new (or empty), or opened to resume (the same study only).

    Every check happens in the constructor, before anything is written; a new folder
    that turns out to be unusable is removed again.
    """

    def __init__(self, path: Path, study: Study, replay: dict[str, Any], *, resume: bool) -> None:
        self.path = Path(path)
        self.study = study
        self.resume = resume
        self._replay = replay
        if resume:
            self._open()
        else:
            self._check_new()

    def _check_new(self) -> None:
        p = self.path
        if p.exists() and not p.is_dir():
            raise ConfigError(f"--out {str(p)!r} is a file; give a new or empty folder")
        if p.is_dir() and any(p.iterdir()):
            raise ConfigError(
                f"--out {str(p)!r} is a folder that exists and is not empty; give a new or empty folder "
                f"(--resume {str(p)!r} continues a sweep)"
            )

    def _lock(self, fd: int) -> None:
        """Hold an exclusive lock on ``study.json`` for as long as this process runs the sweep."""
        import fcntl

        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ConfigError(f"{str(self.path)!r} is being written by another sweep right now") from None
        self._lock_fd = fd

    def _open(self) -> None:
        p = self.path
        document = read_study_file(p)
        if document.get("study_digest") != self.study.digest():
            raise ConfigError(
                f"--resume {str(p)!r} holds another study (its axes, draws or run options differ from these); "
                "give a new --out, or the same options"
            )
        if not (p / TABLE).is_file():
            raise ConfigError(f"--resume {str(p)!r} has no {TABLE}")
        columns, _, _ = _read_table(p / TABLE)
        inputs = [axis.name for axis in self.study.axes]
        if columns not in (columns_for(inputs), columns_for(inputs, predict=True)):
            raise ConfigError(f"--resume {str(p)!r}: {TABLE} has other columns than this study's")
        try:
            self._lock(os.open(p / STUDY_FILE, os.O_RDONLY))
        except OSError as err:
            raise ConfigError(f"--resume {str(p)!r}: {STUDY_FILE}: {err.strerror}") from None

    def create(self) -> None:
        """Make the folder and write ``study.json`` (a new sweep)."""
        self.path.mkdir(parents=True, exist_ok=True)
        document = {
            "format": _FORMAT,
            "study_digest": self.study.digest(),
            "study": self.study.identity(),
            "replay": self._replay,
        }
        try:  # exclusive: of two sweeps given the same new folder, one gets it
            fd = os.open(self.path / STUDY_FILE, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise ConfigError(f"--out {str(self.path)!r} is being written by another sweep right now") from None
        self._lock(fd)
        os.write(fd, (json.dumps(document, indent=2) + "\n").encode())


def read_study_file(folder: Path) -> dict[str, Any]:
    """``study.json`` of a sweep folder, or a ConfigError saying why it is not one."""
    path = Path(folder) / STUDY_FILE
    if not Path(folder).is_dir():
        raise ConfigError(f"--resume {str(folder)!r} is not a folder")
    try:
        document = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"--resume {str(folder)!r} is not a sweep folder (no {STUDY_FILE})") from None
    except (OSError, ValueError) as err:
        raise ConfigError(f"--resume {str(folder)!r}: {STUDY_FILE} cannot be read: {err}") from None
    if not isinstance(document, dict) or document.get("format") != _FORMAT:
        raise ConfigError(f"--resume {str(folder)!r}: {STUDY_FILE} is not of a sweep of this version")
    return document


def _row(point: Point, digest: str, result: PointResult, predict: bool = False) -> dict[str, Any]:
    from .predicted import PREDICTED_COLUMNS

    return {
        "point": point.index,
        "name": point.name,
        **point.inputs,
        "status": result.status,
        "reason": " ".join(result.reason.split()),  # one line
        "wall_time": round(result.wall_time, 6),
        "digest": digest,
        **dict.fromkeys(METRIC_NAMES),
        **dict.fromkeys(PREDICTED_COLUMNS if predict else ()),
        **result.metrics,
    }


def run_sweep(
    study: Study,
    folder: SweepFolder,
    fmus: Mapping[str, Path],
    executor: Executor,
    *,
    keep_runs: bool = False,
    predict: bool = False,
    should_stop: Callable[[], bool] = lambda: False,
    on_progress: Callable[[int, int, int, int], None] | None = None,
) -> Outcome:
    """Run the points of ``study`` that the folder's table lacks, appending a row as each finishes.

    ``on_progress(done, failed, running, total)`` is called as points start and finish.  ``predict``:
    each point also gets its linear prediction (:mod:`.predicted`); a row kept from before counts only
    if it carries one (its digest says so), and a table of the other columns is rewritten in these.
    """
    inputs = [axis.name for axis in study.axes]
    columns = columns_for(inputs, predict)
    fmus_digest = fmu_digest(fmus)
    digests = {p.index: point_digest(fmus_digest, p.config.digest(), study.window, predict) for p in study.points}
    path = folder.path / TABLE
    kept: dict[int, dict[str, Any]] = {}
    if folder.resume:
        old_columns, rows, cut = _read_table(path)
        if old_columns not in (columns_for(inputs), columns_for(inputs, predict=True)):
            raise ConfigError(f"--resume {str(folder.path)!r}: {TABLE} has other columns than this study's")
        stale = []
        for row in rows:
            index = row.get("point")
            if isinstance(index, int) and digests.get(index) == row.get("digest") and index not in kept:
                kept[index] = row
            else:
                stale.append(row)
        if stale or cut or len(kept) != len(rows) or old_columns != columns:  # cut: no row after a half line
            append_superseded(folder.path, old_columns, stale)
            rewrite(path, columns, sorted(kept.values(), key=lambda r: r["point"]))
    elif not (folder.path / STUDY_FILE).exists():
        folder.create()
    by_index = {p.index: p for p in study.points}
    todo = [p for p in study.points if p.index not in kept]
    tasks = [PointTask(p.index, p.config.to_dict(), keep=keep_runs, window=study.window, predict=predict) for p in todo]
    total = len(study.points)
    state = {"done": len(kept), "failed": sum(r["status"] != "ok" for r in kept.values()), "running": 0}
    rows_now = dict(kept)

    def report() -> None:
        if on_progress is not None:
            on_progress(state["done"], state["failed"], state["running"], total)

    def started(index: int) -> None:
        state["running"] += 1
        report()

    with TableWriter(path, columns, new=not folder.resume) as table:

        def done(result: PointResult) -> None:
            if result.status in ("crashed", "timeout") and should_stop():
                return  # killed by the stop itself (a signal to the process group, or our own kill): not a result
            point = by_index[result.index]
            row = _row(point, digests[point.index], result, predict)
            if result.files:
                run_dir = folder.path / "runs" / f"{point.index:04d}"
                run_dir.mkdir(parents=True, exist_ok=True)
                for name, data in result.files.items():
                    (run_dir / name).write_bytes(data)
            table.append(row)
            rows_now[point.index] = row
            state["done"] += 1
            state["running"] = max(0, state["running"] - 1)
            state["failed"] += result.status != "ok"
            if state["done"] + state["running"] >= total:  # else the next point starts at once: report then
                report()

        def stop_or_report() -> bool:
            report()  # throttled by the progress itself
            return should_stop()

        report()
        if tasks:
            executor.run(tasks, done, started, stop_or_report)
    stopped = should_stop() or len(rows_now) < total
    rows = [rows_now[i] for i in sorted(rows_now)]
    return Outcome(rows=rows, ran=len(rows_now) - len(kept), kept=len(kept), stopped=stopped)


def _read_table(path: Path) -> tuple[list[str], list[dict[str, Any]], bool]:
    try:
        return read_rows(path)
    except (OSError, ValueError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path} cannot be read as a sweep table: {err}") from None


def finish(
    study: Study,
    folder: SweepFolder,
    outcome: Outcome,
    *,
    gates: Sequence[Any],
    metrics: Sequence[str],
    plot: bool,
    junit: Path | None,
    predict_factor: float | None = None,
) -> None:
    """After the points: Parquet, sensitivity indices, figures, gates, the summary and the JUnit file.

    ``predict_factor``: the sweep ran with ``--predict``; the summary and the JUnit file compare
    simulation and prediction with this factor (:func:`.predicted.compare`).
    """
    from .gates import evaluate
    from .report import append_step_summary, junit_xml, markdown_summary

    inputs = [axis.name for axis in study.axes]
    columns = columns_for(inputs, predict_factor is not None)
    prediction = None
    if predict_factor is not None:
        from .report import PredictionReport

        prediction = PredictionReport(predict_factor, study.window is not None, point_settings(study))
    try:
        if write_parquet(folder.path / "points.parquet", columns, outcome.rows):
            outcome.files.append(folder.path / "points.parquet")
    except (OSError, ValueError) as err:  # pyarrow's own errors are of these kinds; points.csv has every row
        with contextlib.suppress(OSError, ValueError):
            print(f"cosim sweep: warning: no points.parquet: {' '.join(str(err).split())}", file=sys.stderr)
    if study.method in ("sobol", "morris") and not outcome.stopped:
        outcome.sensitivity = _sensitivity(study, outcome.rows, metrics[0])
        target = folder.path / "sensitivity.json"
        target.write_text(json.dumps(outcome.sensitivity, indent=2) + "\n")
        outcome.files.append(target)
    figures: list[Path] = []
    if plot and outcome.rows:
        from .figures import draw_figures

        for metric in metrics:
            indices = outcome.sensitivity if metric == metrics[0] else None  # computed for the first metric only
            figures += draw_figures(outcome.rows, study.axes, metric, folder.path, indices)
    outcome.files += figures
    outcome.failures = evaluate(gates, outcome.rows)
    title = f"cosim sweep: {study.name}"
    text = markdown_summary(
        outcome.rows,
        study.axes,
        gates,
        outcome.failures,
        figures,
        title,
        folder.path,
        metrics=metrics,
        prediction=prediction,
    )
    (folder.path / "summary.md").write_text(text)
    outcome.files.append(folder.path / "summary.md")
    # the job's summary page has no files beside it: no images there (they are in the output folder)
    append_step_summary(
        markdown_summary(
            outcome.rows,
            study.axes,
            gates,
            outcome.failures,
            [],
            title,
            folder.path,
            metrics=metrics,
            prediction=prediction,
        )
    )
    if junit is not None:
        data = junit_xml(outcome.rows, gates, outcome.failures, study.name, prediction=prediction)
        temporary = junit.with_name(f".{junit.name}.tmp")
        temporary.write_bytes(data)
        os.replace(temporary, junit)
        outcome.files.append(junit)


def point_settings(study: Study) -> dict[int, dict[str, Any]]:
    """Per point, the controller's settings that say whether quantisation enters (:func:`.predicted.reasons`)."""
    from fmu_src.mk_variables import FEEDBACK

    out = {}
    for point in study.points:
        c = point.config.values()["controller"]
        feedback = "odometry" if c.get("feedback") == FEEDBACK["odometry"] else "ideal"
        out[point.index] = {
            "encoder_counts": c.get("encoder_counts"),
            "dac_bits": c.get("dac_bits"),
            "feedback": feedback,
        }
    return out


def _sensitivity(study: Study, rows: Sequence[Mapping[str, Any]], metric: str) -> dict[str, Any]:
    import numpy as np

    from .sampling import indices

    values: dict[int, Any] = {r["point"]: r.get(metric) if r["status"] == "ok" else None for r in rows}
    y = np.array([math.nan if values.get(i) is None else float(values[i]) for i in range(len(study.points))])
    result = indices(list(study.draws), study.method, study.samples, study.seed, study.design, y)
    return {"metric": metric, **result}


class Progress:
    """On a terminal, a bar redrawn in place (done, failed, running, ETA); otherwise a plain line every few seconds."""

    _EVERY_TTY = 0.2
    _EVERY_LOG = 5.0

    def __init__(self, stream: Any, *, tty: bool | None = None) -> None:
        self._stream = stream
        self._tty = bool(stream is not None and stream.isatty()) if tty is None else tty
        self._start = time.monotonic()
        self._last = -math.inf
        self._first_done: int | None = None
        self._shown = False

    def __call__(self, done: int, failed: int, running: int, total: int) -> None:
        now = time.monotonic()
        if self._first_done is None:
            self._first_done = done  # rows kept from before a resume do not count in the rate
        if now - self._last < (self._EVERY_TTY if self._tty else self._EVERY_LOG):
            return
        self._last = now
        ran = done - self._first_done
        elapsed = now - self._start
        eta = f"ETA {(total - done) * elapsed / ran:.0f} s" if ran and done < total else ""
        text = f"{done}/{total} done, {failed} failed, {running} running"
        if self._stream is None:
            return
        try:
            if self._tty:
                width = 24
                filled = int(width * done / total) if total else width
                self._stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {text} {eta}".ljust(79))
                self._shown = True
            elif done:
                self._stream.write(f"cosim sweep: {text}{', ' + eta if eta else ''} ({elapsed:.0f} s)\n")
            self._stream.flush()
        except (OSError, ValueError):
            pass

    def close(self) -> None:
        if self._shown and self._stream is not None:
            try:
                self._stream.write("\r" + " " * 79 + "\r")
                self._stream.flush()
            except (OSError, ValueError):
                pass
