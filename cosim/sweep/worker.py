"""A sweep's worker process: runs many points, one at a time, reusing its extracted FMUs.

The worker is a fresh interpreter, ``python -m cosim.sweep.worker`` started with
:class:`subprocess.Popen` (spawn semantics: nothing is inherited by ``fork``, no
module state, no threads, no FMU library already loaded).  Not
:mod:`multiprocessing`: a Dask worker process is daemonic, and multiprocessing
forbids a daemonic process children; a plain subprocess it allows.  One process
per running point isolates what an FMU can do to its host: a segfault, an abort,
a hang in C code kill (or are killed with) the worker only, never the sweep.

The protocol is two pipes (the child's ends passed with ``pass_fds``), one each
way, carrying pickled messages (:class:`multiprocessing.connection.Connection`,
so that the parent can ``wait`` on many workers with a timeout):

- child -> parent: ``("ready", pid)`` once its imports are done, then one
  ``("result", PointResult)`` per point;
- parent -> child: ``(fmus, PointTask)`` to run a point (``fmus``: component name to
  :class:`FmuFile`), ``None`` to exit.

The child's standard output is ``/dev/null`` (FMUs may print; the protocol has
pipes of its own), its standard error the parent's.  It ignores SIGINT (a Ctrl-C
in a terminal reaches the whole process group: the parent decides what becomes
of the running points, the child must not turn it into a failed point), and exits
when its parent is gone (the pipe ends, or its parent process changes).

Per FMU path and content digest, the child extracts the FMU once and reads its
model description once (:class:`cosim.fmu.ExtractedFmu`, in the folder the parent
gave it, which the parent removes after the child is reaped, even after a
SIGKILL); a point then costs the instantiation, initialisation and freeing of the
two FMUs and its metrics (about 4.5 ms, measured by ``benchmarks/bench_sweep.py``) beyond its simulation;
with ``--predict`` (``PointTask.predict``) also the point's linear prediction after its run
(:func:`cosim.sweep.predicted.point_prediction`: about as long as the co-simulation for a worker's first
point, 0.06-0.21 times it once the worker has the nominal motion of the reference, same benchmark).
"""

from __future__ import annotations

import argparse
import hashlib
import math
import numbers
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .point import PointResult, PointTask, flatten

if TYPE_CHECKING:
    from ..fmu import ExtractedFmu

__all__ = [
    "FmuFile",
    "WorkerDied",
    "WorkerProcess",
    "death_reason",
    "file_digest",
    "main",
    "run_point",
    "timeout_reason",
]

#: Extracted FMUs a worker keeps (least recently used dropped first): a Dask worker's child may serve many sweeps.
CACHED_FMUS = 8
#: Seconds a worker has to start (import numpy, fmpy, cosim) and send ``ready``.
START_TIMEOUT = 120.0
#: Seconds a worker asked to exit has before it is killed.
EXIT_TIMEOUT = 10.0
#: Seconds between two calls of :meth:`WorkerProcess.run`'s ``abandoned``.
ABANDON_POLL = 0.5
_WATCH_PARENT = 0.5  # seconds between two looks of the child at its parent process


def file_digest(data: bytes) -> str:
    """SHA-256 of an FMU's bytes, in hex: the key of a worker's cache (with the path)."""
    return hashlib.sha256(data).hexdigest()


@dataclass(frozen=True)
class FmuFile:
    """An FMU as a worker is told of it: its file, the digest of its content, the path runs report."""

    path: str
    digest: str
    shown_path: str

    @classmethod
    def of(cls, path: Path) -> FmuFile:
        """The FMU at ``path``, its content digested now."""
        return cls(str(path), file_digest(Path(path).read_bytes()), str(path))


class WorkerDied(RuntimeError):
    """The worker process ended while it ran a point, or before it was ready; the message says how."""


def death_reason(returncode: int) -> str:
    """``worker died: signal 11 (SIGSEGV)`` or ``worker died: exit code 3``."""
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            return f"worker died: signal {-returncode}"
        return f"worker died: signal {-returncode} ({name})"
    return f"worker died: exit code {returncode}"


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _error_text(err: BaseException) -> str:
    """An exception as one line, its type named (``ZeroDivisionError: division by zero``)."""
    text = _one_line(str(err))
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _number(value: Any) -> float | int | None:
    """A metric as a Python number (int for integers), None as None."""
    if value is None:
        return None
    if isinstance(value, numbers.Integral):
        return int(value)
    return float(value)


def run_point(task: PointTask, fmus: Mapping[str, ExtractedFmu], scratch: Path) -> PointResult:
    """Run one point with extracted FMUs, in this process; every exception becomes the result.

    Parameters
    ----------
    task : PointTask
        The point: its configuration (:meth:`cosim.config.RunConfig.to_dict`), window and ``keep``.
    fmus : mapping
        Component name to its FMU, extracted (:class:`cosim.fmu.ExtractedFmu`).
    scratch : Path
        A folder for ``results.csv``/``metrics.json`` while they are read back (``task.keep``).

    Returns
    -------
    PointResult
        ``rejected`` (a :class:`~cosim.errors.ConfigError` or :class:`~cosim.fmu.FmuError` before the
        first step: nothing ran), ``failed`` (the simulation failed; or any other exception, named
        with its type) or ``ok``; every name of :data:`~cosim.mk_metrics.METRIC_NAMES` in ``metrics``
        once the run started.  ``wall_time`` is left 0 (the caller times the point).
    """
    from ..config import RunConfig
    from ..errors import ConfigError
    from ..experiment import run
    from ..fmu import FmuError
    from ..mk_metrics import METRIC_NAMES, window_rms
    from ..results import metrics_document, write_csv, write_json

    try:
        try:
            config = RunConfig.from_dict(task.config)
            result = run(config, fmus)
        except (ConfigError, FmuError) as err:  # raised before the first step (a step's error is the run's)
            return PointResult(task.index, "rejected", _one_line(str(err)))
        flat = flatten(result.metrics)
        metrics: dict[str, Any] = {name: _number(flat.get(name)) for name in METRIC_NAMES}
        if task.window is not None:
            start, stop = task.window
            metrics["error_rms_window"] = _number(window_rms(result.simulation, config.values(), start, stop))
        if task.predict:
            from .predicted import point_prediction

            metrics.update(point_prediction(config, task.window))
        files: dict[str, bytes] = {}
        if task.keep:
            for name, write in (
                ("results.csv", lambda path: write_csv(path, result)),
                ("metrics.json", lambda path: write_json(path, metrics_document(result))),
            ):
                path = scratch / name
                try:
                    write(path)
                    files[name] = path.read_bytes()
                finally:
                    path.unlink(missing_ok=True)
    except Exception as err:  # a bug, a full disk, MemoryError: this point's result, not the worker's end
        return PointResult(task.index, "failed", _error_text(err))
    sim = result.simulation
    reason = "" if result.ok else _one_line(sim.message or "the simulation failed")
    return PointResult(task.index, "ok" if result.ok else "failed", reason, metrics, files=files)


class _Cache:
    """The child's extracted FMUs by (path, digest, shown path), least recently used dropped beyond CACHED_FMUS."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._entries: OrderedDict[FmuFile, ExtractedFmu] = OrderedDict()
        self._made = 0

    def get(self, fmus: Mapping[str, FmuFile]) -> dict[str, ExtractedFmu]:
        from ..fmu import ExtractedFmu

        found = {}
        for name, ref in fmus.items():
            entry = self._entries.get(ref)
            if entry is None:
                data = Path(ref.path).read_bytes()
                if file_digest(data) != ref.digest:
                    raise RuntimeError(f"{ref.path} changed since the sweep started (its content digest differs)")
                self._made += 1
                entry = ExtractedFmu(Path(ref.path), self.folder / f"fmu{self._made}", shown_path=ref.shown_path)
                self._entries[ref] = entry
                while len(self._entries) > CACHED_FMUS:
                    self._entries.popitem(last=False)[1].close()
            self._entries.move_to_end(ref)
            found[name] = entry
        return found

    def close(self) -> None:
        while self._entries:
            self._entries.popitem()[1].close()


def _orphaned(folder: Path) -> None:
    """The parent is gone and cannot remove the child's folder: the child does, and exits.

    Also the folder above it, if that is left empty (a local sweep's, when this is its last worker).
    """
    shutil.rmtree(folder, ignore_errors=True)
    try:
        folder.parent.rmdir()
    except OSError:
        pass  # not empty: other workers' folders, or not ours
    os._exit(70)  # EX_SOFTWARE; nobody is left to tell


def _watch_parent(parent: int, folder: Path) -> None:
    """Exit the child when its parent process is gone, even in the middle of a point (a hang)."""
    while True:
        time.sleep(_WATCH_PARENT)
        if os.getppid() != parent:
            _orphaned(folder)


def _serve(receive: Connection, send: Connection, folder: Path) -> bool:
    """Run points until told to exit (True) or until the parent is gone (False)."""
    cache = _Cache(folder)
    try:
        while True:
            try:
                message = receive.recv()
            except (EOFError, OSError):  # the parent closed its end, or is gone
                return False
            if message is None:
                return True
            fmus, task = message
            t0 = time.perf_counter()
            try:
                result = run_point(task, cache.get(fmus), folder)
            except Exception as err:  # an FMU that cannot be read or extracted
                result = PointResult(task.index, "failed", _error_text(err))
            result.wall_time = time.perf_counter() - t0
            try:
                send.send(("result", result))
            except OSError:  # BrokenPipeError: the parent is gone
                return False
    finally:
        cache.close()


def main(argv: list[str] | None = None) -> int:
    """The worker process: ``python -m cosim.sweep.worker --receive FD --send FD --folder DIR``."""
    parser = argparse.ArgumentParser(prog="python -m cosim.sweep.worker", description=__doc__.splitlines()[0])
    parser.add_argument("--receive", type=int, required=True, help="file descriptor of the pipe from the parent")
    parser.add_argument("--send", type=int, required=True, help="file descriptor of the pipe to the parent")
    parser.add_argument("--folder", type=Path, required=True, help="a folder of this worker's (the parent removes it)")
    args = parser.parse_args(argv)
    # The stop signals a terminal, a CI runner or a batch system sends to the whole process group are the
    # sweep's to handle (it abandons the running points and kills its workers): a worker killed by one
    # first would be recorded as a crash.  A worker whose sweep is gone exits by itself (_watch_parent).
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        signal.signal(getattr(signal, name), signal.SIG_IGN)
    watch = threading.Thread(target=_watch_parent, args=(os.getppid(), args.folder), daemon=True, name="watch-parent")
    watch.start()
    receive, send = Connection(args.receive, writable=False), Connection(args.send, readable=False)
    from .. import experiment, results  # noqa: F401  (the imports, before the worker says it is ready)

    try:
        send.send(("ready", os.getpid()))
    except OSError:
        _orphaned(args.folder)
    if not _serve(receive, send, args.folder):
        _orphaned(args.folder)
    return 0


def _environment() -> dict[str, str]:
    """The parent's environment, with the folder that holds this ``cosim`` first on ``PYTHONPATH``."""
    env = dict(os.environ)
    here = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join([here, *filter(None, [env.get("PYTHONPATH")])])
    return env


class WorkerProcess:
    """The parent's handle of one worker process: start it, give it points, reap it.

    Parameters
    ----------
    folder : Path
        A new folder for the worker's extracted FMUs; removed by the owner of this
        handle after :meth:`kill` or :meth:`close` (the child may be killed before it could).

    Attributes
    ----------
    pid : int
        The worker's process id.
    points : int
        Points it was given.
    connection : Connection
        Readable when the worker has sent a message or has died (for :func:`multiprocessing.connection.wait`).
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.points = 0
        self.ready = False
        from_parent, to_child = os.pipe()  # (read end, write end)
        from_child, to_parent = os.pipe()
        try:
            self._process = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "cosim.sweep.worker",
                    "--receive",
                    str(from_parent),
                    "--send",
                    str(to_parent),
                    "--folder",
                    str(self.folder),
                ],
                pass_fds=(from_parent, to_parent),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                env=_environment(),
            )
        except BaseException:
            for fd in (to_child, from_child):
                os.close(fd)
            raise
        finally:
            os.close(from_parent)
            os.close(to_parent)
        self.pid = self._process.pid
        self._send = Connection(to_child, readable=False)
        self.connection = Connection(from_child, writable=False)

    def __repr__(self) -> str:
        return f"WorkerProcess(pid={self.pid}, points={self.points})"

    def _died(self) -> WorkerDied:
        return WorkerDied(death_reason(self._reap()))

    def _reap(self) -> int:
        """Wait for the process (killing it if it does not end), close the pipes; its return code."""
        try:
            code = self._process.wait(EXIT_TIMEOUT)
        except subprocess.TimeoutExpired:  # closed its end but lives on: not ours to wait for
            self._process.kill()
            code = self._process.wait()
        self._send.close()
        self.connection.close()
        return code

    def wait_ready(self, timeout: float = START_TIMEOUT) -> None:
        """Block until the worker says it is ready; :class:`WorkerDied` if it ends (or is silent) first."""
        if self.ready:
            return
        if not self.connection.poll(timeout):
            self.kill()
            raise WorkerDied(f"worker did not start within {timeout:g} s")
        self.take_ready()

    def take_ready(self) -> None:
        """Read the worker's ``ready`` (the connection is readable); :class:`WorkerDied` if it ended instead."""
        try:
            kind, _ = self.connection.recv()
        except (EOFError, OSError):
            raise self._died() from None
        assert kind == "ready", kind
        self.ready = True

    def submit(self, fmus: Mapping[str, FmuFile], task: PointTask) -> None:
        """Give the (ready, idle) worker a point; :class:`WorkerDied` if it is gone."""
        self.points += 1
        try:
            self._send.send((dict(fmus), task))
        except OSError:  # BrokenPipeError: it died since its last result
            raise self._died() from None

    def result(self) -> PointResult:
        """The result of the point given (the connection is readable); :class:`WorkerDied` if it died instead."""
        try:
            kind, result = self.connection.recv()
        except (EOFError, OSError):
            raise self._died() from None
        assert kind == "result", kind
        return result  # type: ignore[no-any-return]

    def run(
        self,
        fmus: Mapping[str, FmuFile],
        task: PointTask,
        timeout: float | None = None,
        abandoned: Callable[[], bool] | None = None,
    ) -> PointResult:
        """Run one point and wait for it: a result, or ``crashed``/``timeout`` (then the worker is gone).

        ``abandoned`` is asked every :data:`ABANDON_POLL` seconds while the point runs; ``True``
        kills the worker (the point's result, ``crashed``, is for nobody: its caller has gone).
        """
        self.wait_ready()
        t0 = time.perf_counter()
        deadline = math.inf if timeout is None else t0 + timeout
        try:
            self.submit(fmus, task)
            while True:
                left = deadline - time.perf_counter()
                if left <= 0.0:
                    self.kill()
                    return PointResult(
                        task.index, "timeout", timeout_reason(timeout), wall_time=time.perf_counter() - t0
                    )
                if self.connection.poll(left if abandoned is None else min(left, ABANDON_POLL)):
                    return self.result()
                if abandoned is not None and abandoned():
                    self.kill()
                    return PointResult(task.index, "crashed", "abandoned", wall_time=time.perf_counter() - t0)
        except WorkerDied as err:
            return PointResult(task.index, "crashed", str(err), wall_time=time.perf_counter() - t0)

    @property
    def alive(self) -> bool:
        """Whether the process has not ended (nor been reaped)."""
        return self._process.poll() is None

    def kill(self) -> None:
        """SIGKILL the worker and reap it."""
        if self._process.poll() is None:
            self._process.kill()
        self._reap()

    def close(self, timeout: float = EXIT_TIMEOUT) -> None:
        """Ask the worker to exit and reap it; kill it past ``timeout`` [s]."""
        self.ask_exit()
        try:
            self._process.wait(timeout)
        except subprocess.TimeoutExpired:
            self._process.kill()
        self._reap()

    def ask_exit(self) -> None:
        """Ask the worker to exit after its current point (no wait): see :meth:`exited`."""
        try:
            self._send.send(None)
        except OSError:
            pass  # already gone

    def exited(self) -> bool:
        """Whether a worker asked to exit has ended; then it is reaped."""
        if self._process.poll() is None:
            return False
        self._reap()
        return True


def timeout_reason(timeout: float | None) -> str:
    """The reason of a point that ran past the point timeout."""
    return f"ran past the point timeout of {timeout:g} s; worker killed"


if __name__ == "__main__":
    sys.exit(main())
