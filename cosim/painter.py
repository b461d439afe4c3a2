"""``run.png`` drawn by a forked process that imports matplotlib while the run simulates.

Importing matplotlib costs about 0.3 s, most of what drawing ``run.png`` costs
(benchmarks/bench_plot.py) and nearly as much as the default run itself.  The
CLI forks a :class:`Painter` before it loads anything heavy; the child imports
:mod:`cosim.plots` on the second core while the parent simulates, then waits for
the run's result on a pipe and draws it.  The parent waits for the figure before
it commits, so ``run.png`` is part of the results like the other files.

The child ignores SIGINT (Ctrl-C reaches the whole process group: the parent
decides what it means) and exits when the parent closes the pipe without
sending a job, so it never outlives the run.  It never prints: a failure comes
back as one line.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import select
import signal
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .experiment import RunResult

__all__ = ["PLOTTED_COLUMNS", "Painter", "PlotError", "plot_input"]

#: The columns :func:`cosim.plots.build_figure` reads (tested: the figure is the same from these alone).
PLOTTED_COLUMNS = ("time", "plant.x", "plant.y", "plant.theta", "plant.u1", "plant.u2")


class PlotError(RuntimeError):
    """The figure could not be drawn; the message is one line."""


def plot_input(result: RunResult) -> RunResult:
    """``result`` with only :data:`PLOTTED_COLUMNS`: what the painter needs, a fraction of the rows' memory."""
    import numpy as np

    sim = result.simulation
    keep = [sim.columns.index(c) for c in PLOTTED_COLUMNS]
    trimmed = replace(sim, columns=list(PLOTTED_COLUMNS), data=np.ascontiguousarray(sim.data[:, keep]))
    return replace(result, simulation=trimmed)


class Painter:
    """A child process ready to draw one ``run.png``: :meth:`draw` it, or :meth:`cancel`."""

    def __init__(self) -> None:
        job_read, self._job = os.pipe()
        self._answer, answer_write = os.pipe()
        self._pid: int | None = os.fork()
        if self._pid == 0:  # the child: never returns
            os.close(self._job)
            os.close(self._answer)
            _child(job_read, answer_write)
        os.close(job_read)
        os.close(answer_write)

    def draw(self, result: RunResult, path: Path, should_stop: Callable[[], bool] | None = None) -> None:
        """Have the child draw ``result`` into ``path``; returns when the file is complete.

        The child writes a hidden file beside ``path`` and renames it when the
        figure is whole, so ``path`` never holds half a PNG.  ``should_stop`` is
        asked while waiting (every 0.1 s): ``True`` kills the child and raises
        :class:`cosim.master.Interrupted` — a stopped or stuck child cannot hold
        the run.

        Raises
        ------
        PlotError
            The child failed or died (its reason in one line); nothing is left at ``path``.
        """
        from .master import Interrupted

        job = pickle.dumps((plot_input(result), Path(path)), protocol=pickle.HIGHEST_PROTOCOL)
        reply = b""
        try:
            os.set_blocking(self._job, False)
            sent = 0
            while sent < len(job):  # a pipe holds 64 KiB: write as the child reads
                if should_stop is not None and should_stop():
                    raise Interrupted("while drawing run.png")
                _, ready, _ = select.select([], [self._job], [], 0.1)
                if ready:
                    try:
                        sent += os.write(self._job, job[sent : sent + 65536])
                    except BrokenPipeError:
                        break  # the child died: its exit status says why
            os.close(self._job)
            self._job = -1
            while True:
                if should_stop is not None and should_stop():
                    raise Interrupted("while drawing run.png")
                ready, _, _ = select.select([self._answer], [], [], 0.1)
                if ready:
                    chunk = os.read(self._answer, 4096)
                    if not chunk:
                        break
                    reply += chunk
        except BaseException:
            self.cancel()
            _remove(_partial(Path(path)))
            raise
        os.close(self._answer)
        self._answer = -1
        status = self._reap()
        text = reply.decode("utf-8", "replace")
        if text != "ok":
            _remove(_partial(Path(path)))
            raise PlotError(text or f"run.png could not be drawn: the drawing process {_ended(status)}")

    def cancel(self) -> None:
        """Stop the child (if it is still there) without a figure."""
        for fd in (self._job, self._answer):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._job = self._answer = -1
        if self._pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self._pid, signal.SIGKILL)  # SIGKILL: a stopped child takes no other signal
            self._reap()

    def _reap(self) -> int:
        pid, self._pid = self._pid, None
        if pid is None:
            return 0
        try:
            return os.waitpid(pid, 0)[1]
        except ChildProcessError:
            return 0


def _partial(path: Path) -> Path:
    """Where the child writes the figure before it is complete."""
    return path.with_name(f".{path.name}.partial")


def _remove(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()


def _ended(status: int) -> str:
    code = os.waitstatus_to_exitcode(status)
    return f"was killed by signal {-code}" if code < 0 else f"ended with exit code {code}"


def _child(job_read: int, answer_write: int) -> None:
    """Import matplotlib, wait for the job, draw it, answer ``ok`` or why not; then exit."""
    code = 0
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)  # nothing the child or matplotlib says reaches the user
        os.dup2(devnull, 2)
        import warnings

        warnings.simplefilter("ignore")
        os.environ.pop("MPLBACKEND", None)  # the figure uses the Agg canvas itself: no backend is chosen
        from .plots import plot_run

        with os.fdopen(job_read, "rb") as job:
            data = job.read()
        if data:  # no job: the run ended without a figure
            result, path = pickle.loads(data)
            try:
                plot_run(result, _partial(path))
                os.replace(_partial(path), path)  # whole, or not there at all
                reply = "ok"
            except Exception as err:  # the parent words it in one line
                reply = f"run.png could not be drawn: {type(err).__name__}: {err}".replace("\n", " ")[:500]
            os.write(answer_write, reply.encode())
    except BaseException:
        code = 1
    finally:
        os._exit(code)  # no atexit handlers, no flushing of buffers copied from the parent
