"""Running a sweep's points on a Dask distributed cluster.

:class:`DaskExecutor` connects to a scheduler, sends the FMUs to every worker as
bytes once (``scatter(broadcast=True)``: no shared file system is assumed), and
submits one task per point, a bounded number ahead, the next as each one
finishes.  On the Dask worker the task writes the FMUs into the worker's own
folder once per content digest, and runs the point in a cosim worker child of
that Dask worker process (:class:`cosim.sweep.worker.WorkerProcess`, the same
process as :class:`~cosim.sweep.local.LocalExecutor` uses), kept between tasks and
recycled likewise: a segfault or a hang kills (or gets killed with) the child
only, never the Dask worker, and is reported as ``crashed`` or ``timeout``.
Results come back as they finish, in the calling thread.
"""

from __future__ import annotations

import atexit
import itertools
import os
import queue
import shutil
import threading
import uuid
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ConfigError
from .local import POLL_INTERVAL, check_settings
from .point import PointResult, PointTask
from .worker import FmuFile, WorkerProcess, file_digest

if TYPE_CHECKING:
    from distributed import Client, Future

__all__ = ["AHEAD_PER_THREAD", "DaskExecutor", "worker_children"]

#: Tasks in flight per worker thread of the cluster: one running, one queued on the worker (no idle gap).
AHEAD_PER_THREAD = 2
#: FMU files a Dask worker keeps (by content digest), the most recently used.
FILES_KEPT = 16


class DaskExecutor:
    """Points run on a Dask cluster, each isolated in a worker child of a Dask worker process.

    Connects when made (a CLI can refuse an unreachable scheduler before it writes
    anything); :meth:`close` (or ``with``) disconnects.

    Parameters
    ----------
    address : str
        The scheduler's address (``tcp://host:8786``).
    fmus : mapping
        Component name to its ``.fmu``; read (and sent to the workers) when :meth:`run` starts.
    point_timeout : float, optional
        Seconds a point may take in its worker child; past it the child is killed, the point is ``timeout``.
    connect_timeout : float, optional
        Seconds to wait for the scheduler (and, in :meth:`run`, for a first worker).
    recycle_after : int, optional
        Points a worker child runs before it is replaced by a fresh one.

    Raises
    ------
    ConfigError
        The scheduler cannot be reached within ``connect_timeout`` (one line naming the address).
    """

    def __init__(
        self,
        address: str,
        fmus: Mapping[str, Path],
        point_timeout: float | None = None,
        connect_timeout: float = 5.0,
        recycle_after: int = 200,
    ) -> None:
        check_settings(None, point_timeout, recycle_after)
        self.address = address
        self.fmus = {name: Path(path) for name, path in fmus.items()}
        self.point_timeout = point_timeout
        self.connect_timeout = connect_timeout
        self.recycle_after = recycle_after
        self.client: Client = _connect(address, connect_timeout)

    def close(self) -> None:
        """Disconnect from the scheduler."""
        self.client.close()

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(
        self,
        tasks: Iterable[PointTask],
        on_done: Callable[[PointResult], None],
        on_start: Callable[[int], None] | None = None,
        should_stop: Callable[[], bool] = lambda: False,
    ) -> None:
        """Run every task on the cluster; ``on_done(result)`` for each, in this thread, as each finishes.

        Parameters
        ----------
        tasks : iterable of PointTask
            Taken a few at a time (:data:`AHEAD_PER_THREAD` per worker thread in flight).
        on_done : callable
            Called with each point's result.
        on_start : callable, optional
            Called with a point's index when it is submitted to the cluster (it may wait there
            for a free worker thread).
        should_stop : callable, optional
            Asked at least every :data:`~cosim.sweep.local.POLL_INTERVAL` seconds; ``True``: the
            points in flight are cancelled and not reported, and ``run`` returns.  A point already
            running on a worker has its worker child killed there within about a second (see
            ``_cancelled``).

        Raises
        ------
        ConfigError
            The cluster has no worker within ``connect_timeout``.
        """
        from distributed import TimeoutError as DaskTimeout

        client = self.client
        try:
            client.wait_for_workers(1, timeout=self.connect_timeout)
        except (DaskTimeout, TimeoutError):
            raise ConfigError(
                f"the Dask scheduler at {self.address} has no workers (none came within {self.connect_timeout:g} s)",
                parameter="scheduler",
                value=self.address,
            ) from None
        data = {name: path.read_bytes() for name, path in self.fmus.items()}
        refs = {name: (file_digest(content), str(self.fmus[name])) for name, content in data.items()}
        scattered = client.scatter(data, broadcast=True, hash=False)
        threads = sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
        ahead = max(2, AHEAD_PER_THREAD * threads)
        done: queue.Queue[Future] = queue.Queue()
        inflight: dict[object, tuple[Future, int]] = {}
        pending = iter(tasks)
        sweep = uuid.uuid4().hex[:12]
        fmus = {name: (scattered[name], *refs[name]) for name in data}

        def submit() -> bool:
            task = next(pending, None)
            if task is None:
                return False
            future = client.submit(
                _run_on_worker,
                fmus,
                task,
                self.point_timeout,
                self.recycle_after,
                key=f"cosim-point-{sweep}-{task.index}-{uuid.uuid4().hex[:6]}",
                pure=False,
            )
            inflight[future.key] = (future, task.index)
            future.add_done_callback(done.put)  # in the client's thread: only hand it over
            if on_start is not None:
                on_start(task.index)
            return True

        try:
            more = True
            while more and len(inflight) < ahead:
                more = submit()
            while inflight:
                if should_stop():
                    return
                try:
                    future = done.get(timeout=POLL_INTERVAL)
                except queue.Empty:
                    continue
                entry = inflight.pop(future.key, None)
                if entry is None:
                    continue
                if more:
                    more = submit()
                on_done(_result(future, entry[1]))
        finally:
            if inflight:
                client.cancel([future for future, _ in inflight.values()])
            client.cancel(list(scattered.values()))


def _probe(address: str, timeout: float) -> None:
    """Connect to ``address`` and hang up (OSError if it cannot be reached within ``timeout`` s).

    A :class:`distributed.Client` that fails to connect cannot be closed: it is left to its
    ``__del__``, which waits seconds for its event loop and prints a traceback at exit.  So
    the scheduler is tried first on a connection of our own, on an event loop of our own (in
    a thread: the caller may be running one).
    """
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from distributed.comm import connect

    async def knock() -> None:
        comm = await connect(address, timeout=timeout)
        await comm.close()

    async def knock_within() -> None:  # the handshake too: a server that accepts and never answers
        await asyncio.wait_for(knock(), timeout)

    with ThreadPoolExecutor(1, thread_name_prefix="cosim-probe") as pool:
        pool.submit(asyncio.run, knock_within()).result()


def _connect(address: str, timeout: float) -> Client:
    """A client of the scheduler at ``address``; ConfigError (one line) if it cannot be reached in ``timeout`` s."""
    try:
        from distributed import Client
    except ImportError:
        reason = "it needs Dask distributed: pip install 'mk-cosim[cluster]'"
        raise ConfigError(
            f"--scheduler {address}: {reason}", parameter="scheduler", value=address, reason=reason
        ) from None
    try:
        _probe(address, timeout)
        return Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError) as err:  # refused or silent: distributed retries until the timeout
        reason = f"no answer within {timeout:g} s"
        detail = " ".join(str(err).split())
        raise ConfigError(
            f"cannot reach the Dask scheduler at {address}: {reason}"
            + (f" ({detail})" if "Timed out" not in detail and detail else ""),
            parameter="scheduler",
            value=address,
            reason=reason,
        ) from None
    except ValueError as err:  # not an address distributed can parse (an unknown protocol, ...)
        reason = " ".join(str(err).split()) or "not an address"
        raise ConfigError(
            f"the Dask scheduler address {address!r} is not usable: {reason}",
            parameter="scheduler",
            value=address,
            reason=reason,
        ) from None
    except Exception as err:  # something answered, not as a scheduler (seen: a frame length of 3 EiB)
        reason = f"what answered is not a Dask scheduler ({type(err).__name__})"
        raise ConfigError(
            f"cannot use the Dask scheduler at {address}: {reason}", parameter="scheduler", value=address, reason=reason
        ) from None


class ClusterError(RuntimeError):
    """Dask lost a point's task, or the task itself failed (its worker process would not start, ...).

    Not a result of the point (a point that crashes its worker process comes back as a ``crashed``
    :class:`PointResult`): the sweep stops with the rows it has, and ``--resume`` retries the point.
    """


def _result(future: Future, index: int) -> PointResult:
    """The point's result; ClusterError if Dask has none (its worker gone, cancelled, the task failed)."""
    if future.status == "finished":
        result = future.result()
        assert isinstance(result, PointResult)
        return result
    try:
        error = future.exception(timeout=10)
    except Exception as err:  # cancelled, or the exception itself cannot be fetched
        error = err
    text = " ".join(str(error).split())
    raise ClusterError(f"point {index}: dask task {future.status}: {type(error).__name__}: {text}".rstrip(": "))


# -- on the Dask worker ---------------------------------------------------------------------------------


class _WorkerState:
    """What one Dask worker process keeps between tasks: the FMU files by digest, idle worker children."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.lock = threading.Lock()
        self.files: dict[str, Path] = {}  # digest -> the FMU written here
        self.idle: list[WorkerProcess] = []
        self.busy: set[WorkerProcess] = set()
        self.numbers = itertools.count(1)
        atexit.register(self.close)

    def file(self, data: bytes, digest: str, shown: str) -> FmuFile:
        """The FMU ``data`` (of ``digest``) as a file of this worker's, written at its first use.

        The :data:`FILES_KEPT` most recently used are kept; older ones are removed (a long-lived
        cluster sees every FMU version of every sweep).  A worker child has extracted what it
        runs, and a file asked for again is written again.
        """
        with self.lock:
            path = self.files.pop(digest, None)
            if path is not None:
                self.files[digest] = path  # the most recently used last
            if path is None:
                while len(self.files) >= FILES_KEPT:  # the least recently used first
                    shutil.rmtree(self.files.pop(next(iter(self.files))).parent, ignore_errors=True)
                if file_digest(data) != digest:
                    raise RuntimeError(f"{shown} arrived damaged (its content digest differs)")
                folder = self.folder / "fmus" / digest[:16]
                folder.mkdir(parents=True, exist_ok=True)
                path = folder / Path(shown).name
                part = path.with_name(path.name + ".part")
                part.write_bytes(data)
                os.replace(part, path)
                self.files[digest] = path
        return FmuFile(str(path), digest, shown)

    def take(self) -> WorkerProcess:
        with self.lock:
            worker = self.idle.pop() if self.idle else None
            if worker is None:
                worker = WorkerProcess(self.folder / f"w{next(self.numbers)}")
            self.busy.add(worker)
        return worker

    def give_back(self, worker: WorkerProcess, recycle_after: int) -> None:
        with self.lock:
            self.busy.discard(worker)
            keep = worker.alive and worker.points < recycle_after
            if keep:
                self.idle.append(worker)
        if not keep:
            if worker.alive:
                worker.close()
            else:
                worker.kill()  # reaps it (a no-op for one reaped already)
            shutil.rmtree(worker.folder, ignore_errors=True)

    def close(self) -> None:
        with self.lock:
            workers, self.idle, self.busy = [*self.idle, *self.busy], [], set()
        for worker in workers:
            worker.kill()
            shutil.rmtree(worker.folder, ignore_errors=True)


def worker_children() -> dict[str, list[int]]:
    """On a Dask worker: the process ids of its cosim worker children, ``busy`` and ``idle`` (for tests)."""
    state = _STATE
    if state is None:
        return {"busy": [], "idle": []}
    with state.lock:
        return {"busy": sorted(w.pid for w in state.busy), "idle": sorted(w.pid for w in state.idle)}


_STATE: _WorkerState | None = None
_STATE_LOCK = threading.Lock()


def _state() -> _WorkerState:
    global _STATE
    with _STATE_LOCK:
        if _STATE is None:
            from distributed import get_worker

            _STATE = _WorkerState(Path(get_worker().local_directory) / "cosim")
        return _STATE


def _run_on_worker(
    fmus: Mapping[str, tuple[bytes, str, str]], task: PointTask, point_timeout: float | None, recycle_after: int
) -> PointResult:
    """The Dask task of one point: ``fmus`` is component name to (bytes, digest, the client's path)."""
    state = _state()
    refs = {name: state.file(data, digest, shown) for name, (data, digest, shown) in fmus.items()}
    worker = state.take()
    try:
        return worker.run(refs, task, point_timeout, abandoned=_cancelled())
    finally:
        state.give_back(worker, recycle_after)


def _cancelled() -> Callable[[], bool]:
    """Whether the running task was cancelled by its client (so that its worker child is killed).

    Dask does not stop a running task when the client cancels it: the worker keeps the task
    in the state ``cancelled`` (or forgets it) and lets its thread run on.  That state is read
    from the worker's ``state.tasks`` (distributed's worker state machine, 2022.08 and later);
    where that cannot be read, a cancelled point runs on to its end or its timeout.
    """
    try:
        from distributed import get_worker

        worker = get_worker()
        key = worker.get_current_task()
        tasks = worker.state.tasks
    except Exception:  # not on a Dask worker, or another distributed: no way to know
        return lambda: False

    def cancelled() -> bool:
        task = tasks.get(key)
        return task is None or task.state in ("cancelled", "released", "forgotten")

    return cancelled
