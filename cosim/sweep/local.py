"""Running a sweep's points in worker processes on this machine.

:class:`LocalExecutor` keeps up to ``workers`` worker processes
(:mod:`cosim.sweep.worker`), feeds each idle one the next point, and reports each
result as it comes, in the calling thread.  A worker is replaced by a fresh one
after ``recycle_after`` points (PythonFMU leaks about 5 KB per instantiation),
when it dies during a point (the point is ``crashed``) and when a point runs past
``point_timeout`` (the worker is killed, the point is ``timeout``).  Every worker
is reaped and its folder removed when :meth:`LocalExecutor.run` returns or raises.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from multiprocessing.connection import wait
from pathlib import Path

from ..errors import ConfigError
from . import worker as worker_module
from .point import PointResult, PointTask
from .worker import FmuFile, WorkerDied, WorkerProcess, timeout_reason

__all__ = ["POLL_INTERVAL", "LocalExecutor", "check_settings"]

#: Longest time [s] between two calls of ``should_stop`` (and two looks at the deadlines).
POLL_INTERVAL = 0.2


def check_settings(workers: int | None = None, point_timeout: float | None = None, recycle_after: int = 1) -> None:
    """Refuse a number of workers, point timeout or recycling count that cannot be used (ConfigError, one line)."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"workers = {workers!r} is not allowed: it must be an integer >= 1", parameter="workers")
    if point_timeout is not None:
        ok = not isinstance(point_timeout, bool) and isinstance(point_timeout, (int, float))
        if not (ok and math.isfinite(point_timeout) and point_timeout > 0):
            raise ConfigError(
                f"point timeout = {point_timeout!r} s is not allowed: it must be a finite number > 0",
                parameter="point_timeout",
                value=point_timeout,
            )
    if isinstance(recycle_after, bool) or not isinstance(recycle_after, int) or recycle_after < 1:
        raise ConfigError(
            f"recycle_after = {recycle_after!r} is not allowed: it must be an integer >= 1",
            parameter="recycle_after",
            value=recycle_after,
        )


class _Slot:
    """One of the executor's places for a worker: its worker (if started) and the point it holds."""

    def __init__(self) -> None:
        self.worker: WorkerProcess | None = None
        self.task: PointTask | None = None
        self.sent = 0.0  # perf_counter when the task was given to the worker (0: not yet)
        self.born = 0.0  # perf_counter when its worker was started


class LocalExecutor:
    """Points run in worker processes of this machine, each point isolated in its worker.

    Parameters
    ----------
    fmus : mapping
        Component name to its ``.fmu`` (``{"plant": path, "controller": path}``); their
        content is digested when :meth:`run` starts, and a worker refuses a file that changed since.
    workers : int, optional
        Worker processes at most (default: the number of CPUs).
    point_timeout : float, optional
        Seconds a point may take in its worker (from when it was given to it); past it the
        worker is killed (SIGKILL) and the point is ``timeout``.  Default: no limit.
    recycle_after : int, optional
        Points a worker runs before it is replaced by a fresh one.

    Attributes
    ----------
    points_by_pid : dict
        After (or during) :meth:`run`: process id of each worker that was given points, to how many.
    """

    def __init__(
        self,
        fmus: Mapping[str, Path],
        workers: int | None = None,
        point_timeout: float | None = None,
        recycle_after: int = 200,
    ) -> None:
        check_settings(workers, point_timeout, recycle_after)
        self.fmus = {name: Path(path) for name, path in fmus.items()}
        self.workers = workers if workers is not None else (os.cpu_count() or 1)
        self.point_timeout = point_timeout
        self.recycle_after = recycle_after
        self.points_by_pid: dict[int, int] = {}

    def run(
        self,
        tasks: Iterable[PointTask],
        on_done: Callable[[PointResult], None],
        on_start: Callable[[int], None] | None = None,
        should_stop: Callable[[], bool] = lambda: False,
    ) -> None:
        """Run every task; ``on_done(result)`` for each, in this thread, as each finishes.

        Parameters
        ----------
        tasks : iterable of PointTask
            Taken one at a time, as a worker becomes free.
        on_done : callable
            Called with each point's result (``ok``, ``failed``, ``rejected``, ``crashed``, ``timeout``).
        on_start : callable, optional
            Called with a point's index when it is given to a worker.
        should_stop : callable, optional
            Asked at least every :data:`POLL_INTERVAL` seconds; ``True``: the running points are
            abandoned (their workers killed, the points not reported) and ``run`` returns.

        Raises
        ------
        WorkerDied
            A worker process could not start (the environment, not a point: nothing more is run).
        """
        fmus = {name: FmuFile.of(path) for name, path in self.fmus.items()}
        self.points_by_pid = {}
        root = Path(tempfile.mkdtemp(prefix="cosim-sweep-"))
        run = _Run(self, fmus, iter(tasks), root, on_done, on_start)
        finished = False
        try:
            finished = run.loop(should_stop)
        finally:
            run.end(graceful=finished)
            shutil.rmtree(root, ignore_errors=True)


class _Run:
    """The state of one :meth:`LocalExecutor.run`."""

    def __init__(
        self,
        executor: LocalExecutor,
        fmus: dict[str, FmuFile],
        tasks: Iterator[PointTask],
        root: Path,
        on_done: Callable[[PointResult], None],
        on_start: Callable[[int], None] | None,
    ) -> None:
        self.executor = executor
        self.fmus = fmus
        self.tasks = tasks
        self.root = root
        self.on_done = on_done
        self.on_start = on_start
        self.slots = [_Slot() for _ in range(executor.workers)]
        self.retiring: list[WorkerProcess] = []  # asked to exit, not reaped yet
        self.started = 0
        self.exhausted = False

    # -- workers --------------------------------------------------------------------------------------

    def _start(self) -> WorkerProcess:
        self.started += 1
        return WorkerProcess(self.root / f"w{self.started}")

    def _gone(self, worker: WorkerProcess) -> None:
        """A reaped worker: remove its folder."""
        shutil.rmtree(worker.folder, ignore_errors=True)

    def _give(self, slot: _Slot) -> None:
        """Give the slot's task to its ready worker."""
        assert slot.worker is not None
        assert slot.task is not None
        try:
            slot.worker.submit(self.fmus, slot.task)
        except WorkerDied:  # it died while idle: not this point's doing; the point goes to a fresh worker
            self._gone(slot.worker)
            slot.worker = None
            return
        pid = slot.worker.pid
        self.executor.points_by_pid[pid] = self.executor.points_by_pid.get(pid, 0) + 1
        slot.sent = time.perf_counter()
        if self.on_start is not None:
            self.on_start(slot.task.index)

    def _finish(self, slot: _Slot, result: PointResult) -> None:
        """The slot's point is over: free the slot (recycling its worker if due), then report."""
        slot.task, slot.sent = None, 0.0
        worker = slot.worker
        if worker is not None and worker.points >= self.executor.recycle_after:
            worker.ask_exit()
            self.retiring.append(worker)
            slot.worker = None
        self.on_done(result)

    # -- the loop -------------------------------------------------------------------------------------

    def _fill(self) -> None:
        """Give every free slot the next task (starting its worker if it has none)."""
        for slot in self.slots:
            if slot.task is None and not self.exhausted:
                slot.task = next(self.tasks, None)
                if slot.task is None:
                    self.exhausted = True
            if slot.task is not None and not slot.sent:
                if slot.worker is None:
                    slot.worker = self._start()
                    slot.born = time.perf_counter()
                elif slot.worker.ready:
                    self._give(slot)

    def loop(self, should_stop: Callable[[], bool]) -> bool:
        """Run until every task is done (True) or ``should_stop()`` (False)."""
        timeout = self.executor.point_timeout
        while True:
            if should_stop():
                return False
            self._fill()
            busy = [slot for slot in self.slots if slot.task is not None]
            if not busy and self.exhausted:
                return True
            now = time.perf_counter()
            wait_for = POLL_INTERVAL
            if timeout is not None:
                for slot in busy:
                    if slot.sent:
                        wait_for = min(wait_for, max(0.0, slot.sent + timeout - now))
            by_connection = {slot.worker.connection: slot for slot in busy if slot.worker is not None}
            for connection in wait(list(by_connection), wait_for):
                self._read(by_connection[connection])  # type: ignore[index]
            now = time.perf_counter()
            for slot in busy:  # a worker stuck in its imports (a hung file system): not a point's doing
                if slot.worker is not None and not slot.worker.ready and now - slot.born > worker_module.START_TIMEOUT:
                    slot.worker.kill()
                    self._gone(slot.worker)
                    slot.worker = None
                    raise WorkerDied(f"a sweep worker process did not start within {worker_module.START_TIMEOUT:g} s")
            if timeout is not None:
                for slot in busy:
                    if slot.task is not None and slot.sent and now - slot.sent > timeout:
                        self._time_out(slot, timeout, now)
            self._reap_retiring()

    def _read(self, slot: _Slot) -> None:
        """The slot's worker has something to say: that it is ready, a result, or that it died."""
        worker, task = slot.worker, slot.task
        assert worker is not None
        assert task is not None
        if not worker.ready:
            try:
                worker.take_ready()
            except WorkerDied as err:
                self._gone(worker)
                slot.worker = None
                raise WorkerDied(f"a sweep worker process could not start ({err})") from None
            self._give(slot)
            return
        try:
            result = worker.result()
        except WorkerDied as err:
            self._gone(worker)
            slot.worker = None
            result = PointResult(task.index, "crashed", str(err), wall_time=time.perf_counter() - slot.sent)
        self._finish(slot, result)

    def _time_out(self, slot: _Slot, timeout: float, now: float) -> None:
        worker, task = slot.worker, slot.task
        assert worker is not None
        assert task is not None
        worker.kill()
        self._gone(worker)
        slot.worker = None
        self._finish(slot, PointResult(task.index, "timeout", timeout_reason(timeout), wall_time=now - slot.sent))

    def _reap_retiring(self) -> None:
        for worker in list(self.retiring):
            if worker.exited():
                self.retiring.remove(worker)
                self._gone(worker)

    def end(self, *, graceful: bool) -> None:
        """Reap every worker: idle ones asked to exit (``graceful``), else (or past the exit timeout) killed."""
        workers = [slot.worker for slot in self.slots if slot.worker is not None] + self.retiring
        for slot in self.slots:
            slot.worker = None
        self.retiring = []
        try:
            if graceful:
                for worker in workers:
                    worker.ask_exit()
                for worker in workers:
                    worker.close()
        finally:  # also when interrupted while closing: kill (a no-op for a worker reaped already)
            for worker in workers:
                worker.kill()
                self._gone(worker)
