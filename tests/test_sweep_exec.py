"""Running sweep points in worker processes: locally (LocalExecutor) and on Dask (DaskExecutor).

Real FMUs throughout (the session's ``fmus``), and a sabotaged build of them whose
controller segfaults or hangs in ``do_step`` for one value of ``K0_1``; Dask on a
real ``LocalCluster`` with two worker processes.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import HANG, SEGFAULT  # K0_1 values at which the sabotaged controller crashes or hangs

from cosim.config import RunConfig
from cosim.errors import ConfigError
from cosim.experiment import run
from cosim.fmu import ExtractedFmu
from cosim.mk_metrics import METRIC_NAMES, window_rms
from cosim.results import metrics_document, write_csv, write_json
from cosim.sweep.cluster import DaskExecutor
from cosim.sweep.local import LocalExecutor
from cosim.sweep.point import PointResult, PointTask, flatten

#: Small runs (2-4 s) that differ in what a sweep varies: the controller's period, the encoders, the exchange.
CONFIGS = [
    RunConfig(dt=0.01, stop_time=2.0),
    RunConfig(dt=0.005, stop_time=3.0, steps={"controller": 0.02}, parameters={"controller": {"encoder_counts": 256}}),
    RunConfig(
        dt=0.01,
        stop_time=4.0,
        steps={"controller": 0.05},
        parameters={"controller": {"encoder_counts": 1024, "K0_1": 12.0}},
        exchange="jacobi",
    ),
]
WINDOW = (1.0, 2.0)
#: diverges: gains so high and limits so wide that the torque overflows (as in tests/test_cli.py)
DIVERGING = {"controller": {"K1_1": 1e4, "K1_2": 1e4, "u_max": 1e300}, "plant": {"u_max": 1e300}}


def _task(index: int, stop_time: float = 1.0, keep: bool = False, **parameters: dict[str, float]) -> PointTask:
    config = RunConfig(dt=0.01, stop_time=stop_time, parameters=parameters)
    return PointTask(index, config.to_dict(), keep=keep)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """A real Dask cluster of two worker processes, one thread each: its scheduler's address."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None
    ) as local_cluster:
        yield local_cluster.scheduler_address


@pytest.fixture
def private_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temporary folder of this test's own for ``tempfile`` (to see that nothing is left in it)."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def _expected(config: RunConfig, fmus: dict[str, Path], window: tuple[float, float] | None) -> dict[str, object]:
    """The metrics of the point as ``cosim.experiment.run`` gives them in this process."""
    result = run(config, fmus)
    flat = flatten(result.metrics)
    metrics = {name: flat.get(name) for name in METRIC_NAMES}
    if window is not None:
        metrics["error_rms_window"] = window_rms(result.simulation, config.values(), *window)
    return metrics


def _collect(
    executor: LocalExecutor | DaskExecutor, tasks: list[PointTask], **kwargs: object
) -> dict[int, PointResult]:
    results: dict[int, PointResult] = {}

    def done(result: PointResult) -> None:
        assert result.index not in results, f"point {result.index} reported twice"
        results[result.index] = result

    executor.run(tasks, done, **kwargs)  # type: ignore[arg-type]
    return results


# -- the same numbers everywhere -----------------------------------------------------------------------


def test_an_extracted_fmu_serves_many_runs_and_is_removed_by_close(fmus: dict[str, Path], private_tmp: Path) -> None:
    config = CONFIGS[1]
    reference = run(config, fmus)  # each instance extracts its own copy, and removes it
    extracted = {name: ExtractedFmu(path) for name, path in fmus.items()}
    try:
        folders = [Path(fmu.folder) for fmu in extracted.values()]
        for _ in range(2):
            again = run(config, extracted)
            assert all(folder.is_dir() for folder in folders)  # the runs leave the extracted files
            assert np.array_equal(again.simulation.data, reference.simulation.data)
            assert again.fmus == reference.fmus  # same path, guid, model, module in metrics.json
    finally:
        for fmu in extracted.values():
            fmu.close()
    assert list(private_tmp.iterdir()) == []


def test_local_and_dask_give_the_metrics_of_run_to_the_bit(
    fmus: dict[str, Path], cluster: str, tmp_path: Path, private_tmp: Path
) -> None:
    tasks = [PointTask(i, c.to_dict(), keep=(i == 0), window=WINDOW if i != 1 else None) for i, c in enumerate(CONFIGS)]
    local = _collect(LocalExecutor(fmus, workers=2), tasks)
    with DaskExecutor(cluster, fmus) as executor:
        dask = _collect(executor, tasks)
    for i, config in enumerate(CONFIGS):
        expected = _expected(config, fmus, tasks[i].window)
        for results in (local, dask):
            assert results[i].status == "ok", results[i].reason
            assert list(results[i].metrics) == list(METRIC_NAMES)
            for name in METRIC_NAMES:  # every metric, exactly: the same code on the same FMUs
                assert results[i].metrics[name] == expected[name], (i, name)
    assert expected["error_rms_window"] is not None
    # the kept files are what `cosim run` writes (metrics.json names the FMUs by the paths given)
    reference = run(CONFIGS[0], fmus)
    write_csv(tmp_path / "results.csv", reference)
    write_json(tmp_path / "metrics.json", metrics_document(reference))
    for results in (local, dask):
        assert set(results[0].files) == {"results.csv", "metrics.json"}
        for name, data in results[0].files.items():
            assert data == (tmp_path / name).read_bytes(), name
        assert results[1].files == {}
    assert list(private_tmp.iterdir()) == []


# -- failures, each with its reason --------------------------------------------------------------------


def _hostile_tasks() -> list[PointTask]:
    return [
        _task(0),
        _task(1, controller={"K0_1": SEGFAULT}),
        _task(2, controller={"K0_1": HANG}),
        _task(3, stop_time=2.0, **DIVERGING),
        _task(4, plant={"mc": -7.0}),
        PointTask(5, {"dt": 0.01, "stop_time": 1.0, "no such key": 1}),
        _task(6),
        _task(7, controller={"K0_1": 12.0}),
    ]


def _check_hostile(results: dict[int, PointResult], timeout: float) -> None:
    assert sorted(results) == list(range(8))
    status = {i: r.status for i, r in results.items()}
    assert status == {
        0: "ok",
        1: "crashed",
        2: "timeout",
        3: "failed",
        4: "rejected",
        5: "rejected",
        6: "ok",
        7: "ok",
    }, {i: (r.status, r.reason) for i, r in results.items()}
    assert results[1].reason == "worker died: signal 11 (SIGSEGV)"
    assert results[2].reason == f"ran past the point timeout of {timeout:g} s; worker killed"
    assert results[2].wall_time >= timeout
    assert "non-finite" in results[3].reason
    assert results[3].metrics["final_time"] is not None
    assert results[3].metrics["final_time"] < 2.0
    assert results[4].reason.startswith("plant.mc = -7.0 is not allowed")
    assert "unknown configuration key 'no such key'" in results[5].reason
    for i in (1, 2, 4, 5):
        assert results[i].metrics == {}
    for i in (0, 6, 7):
        assert results[i].reason == ""
        assert set(results[i].metrics) == set(METRIC_NAMES)
    assert results[0].metrics == results[6].metrics  # same point, different workers (one after a crash)


TIMEOUT = 2.0  # s; a point here takes ~0.05 s (1-2 s of simulated time), a fresh worker is timed from its "ready"


def test_local_records_a_segfault_a_hang_a_divergence_and_goes_on(
    sabotaged: dict[str, Path], private_tmp: Path
) -> None:
    executor = LocalExecutor(sabotaged, workers=2, point_timeout=TIMEOUT)
    started: list[int] = []
    results = _collect(executor, _hostile_tasks(), on_start=started.append)
    _check_hostile(results, TIMEOUT)
    assert sorted(started) == list(range(8))
    assert len(executor.points_by_pid) >= 3  # the crashed and the killed worker were replaced
    assert not any(_alive(pid) for pid in executor.points_by_pid)
    assert list(private_tmp.iterdir()) == []


def test_dask_records_them_too_and_its_workers_survive(sabotaged: dict[str, Path], cluster: str) -> None:
    from distributed import Client

    with Client(cluster, set_as_default=False) as client:
        before = client.run(os.getpid)
        with DaskExecutor(cluster, sabotaged, point_timeout=TIMEOUT) as executor:
            results = _collect(executor, _hostile_tasks())
        _check_hostile(results, TIMEOUT)
        assert client.run(os.getpid) == before  # the same two Dask worker processes, alive


# -- worker life cycle ---------------------------------------------------------------------------------


def test_a_worker_is_recycled_after_its_points(fmus: dict[str, Path], private_tmp: Path) -> None:
    executor = LocalExecutor(fmus, workers=1, recycle_after=2)
    results = _collect(executor, [_task(i, stop_time=0.1) for i in range(5)])
    assert all(r.status == "ok" for r in results.values())
    assert sorted(executor.points_by_pid.values()) == [1, 2, 2]  # 3 processes: 2 + 2 + 1 points
    assert not any(_alive(pid) for pid in executor.points_by_pid)
    assert list(private_tmp.iterdir()) == []


def test_should_stop_abandons_the_running_points(sabotaged: dict[str, Path], private_tmp: Path) -> None:
    executor = LocalExecutor(sabotaged, workers=2)  # no point timeout: the hangs would run forever
    tasks = [_task(0, stop_time=0.1)] + [_task(i, controller={"K0_1": HANG}) for i in range(1, 6)]
    done: list[PointResult] = []
    stop_at: list[float] = []

    def should_stop() -> bool:
        if len(executor.points_by_pid) == 2 and not stop_at and done:  # both workers busy, one point done
            stop_at.append(time.monotonic() + 0.5)
        return bool(stop_at) and time.monotonic() >= stop_at[0]

    executor.run(tasks, done.append, should_stop=should_stop)
    returned = time.monotonic()
    assert stop_at, "the sweep ended before it was stopped"
    # polled every 0.2 s, then two SIGKILLs and their reaping: well within 1 s
    assert returned - stop_at[0] < 1.0
    assert [r.index for r in done] == [0]  # the abandoned (hanging) points are not reported
    assert not any(_alive(pid) for pid in executor.points_by_pid)
    assert list(private_tmp.iterdir()) == []


def test_an_exception_in_the_callback_reaps_every_worker(fmus: dict[str, Path], private_tmp: Path) -> None:
    executor = LocalExecutor(fmus, workers=2)

    def on_done(result: PointResult) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        executor.run([_task(i, stop_time=0.5) for i in range(4)], on_done)
    assert executor.points_by_pid
    assert not any(_alive(pid) for pid in executor.points_by_pid)
    assert list(private_tmp.iterdir()) == []


# -- Dask: streaming, stopping, no scheduler -----------------------------------------------------------


def test_dask_should_stop_cancels_what_is_pending(fmus: dict[str, Path], cluster: str) -> None:
    done: list[PointResult] = []
    with DaskExecutor(cluster, fmus) as executor:
        t0 = time.monotonic()
        executor.run([_task(i, stop_time=8.0) for i in range(40)], done.append, should_stop=lambda: len(done) >= 2)
        elapsed = time.monotonic() - t0
    # 4 in flight at most (2 per worker thread): the rest were never submitted, the others cancelled
    assert 2 <= len(done) <= 4
    assert all(r.status == "ok" for r in done)
    assert elapsed < 10.0  # the 40 points take ~4 s of both workers; 2 of them well under 1 s


@pytest.mark.parametrize(
    ("address", "says"),
    [("tcp://127.0.0.1:1", "cannot reach the Dask scheduler at tcp://127.0.0.1:1"), ("foo://x:1", "'foo://x:1'")],
)
def test_an_unreachable_scheduler_is_one_line_within_seconds(fmus: dict[str, Path], address: str, says: str) -> None:
    t0 = time.monotonic()
    with pytest.raises(ConfigError) as caught:
        DaskExecutor(address, fmus, connect_timeout=1.0)
    assert time.monotonic() - t0 < 4.0  # the connect timeout (1 s) and the client's start-up
    assert says in str(caught.value)
    assert "\n" not in str(caught.value)


_KILLED_PARENT = """
import sys
from pathlib import Path
from cosim.config import RunConfig
from cosim.sweep.local import LocalExecutor
from cosim.sweep.point import PointTask

fmus = {"plant": Path(sys.argv[1]), "controller": Path(sys.argv[2])}
config = RunConfig(dt=0.01, stop_time=1.0, parameters={"controller": {"K0_1": float(sys.argv[3])}})
executor = LocalExecutor(fmus, workers=2)
started = []

def on_start(index):
    started.append(index)
    if len(started) == 2:
        print(*executor.points_by_pid, flush=True)

executor.run([PointTask(i, config.to_dict()) for i in range(4)], print, on_start=on_start)
"""


def test_workers_of_a_killed_sweep_exit_and_remove_their_folders(sabotaged: dict[str, Path], tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys

    folder = tmp_path / "tmp"
    folder.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-c", _KILLED_PARENT, str(sabotaged["plant"]), str(sabotaged["controller"]), str(HANG)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "TMPDIR": str(folder)},
    )
    try:
        assert proc.stdout is not None
        pids = [int(pid) for pid in proc.stdout.readline().split()]  # both workers hang in a point now
        assert len(pids) == 2
        assert all(_alive(pid) for pid in pids)
        assert len(list(folder.iterdir())) == 1  # the sweep's folder, with the workers' in it
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()  # type: ignore[union-attr]
    deadline = time.monotonic() + 5.0  # each worker looks at its parent every 0.5 s
    while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(pid) for pid in pids)
    assert list(folder.iterdir()) == []


def test_dask_should_stop_kills_the_running_points_on_the_workers(sabotaged: dict[str, Path], cluster: str) -> None:
    from distributed import Client

    from cosim.sweep.cluster import worker_children

    done: list[PointResult] = []
    t0 = time.monotonic()
    with DaskExecutor(cluster, sabotaged) as executor:  # no point timeout: the hangs would run forever
        tasks = [_task(i, controller={"K0_1": HANG}) for i in range(6)]
        executor.run(tasks, done.append, should_stop=lambda: time.monotonic() > t0 + 2.0)
    assert done == []
    with Client(cluster, set_as_default=False) as client:
        deadline = time.monotonic() + 5.0  # the workers look every 0.5 s whether their task was cancelled
        while time.monotonic() < deadline:
            busy = [pid for children in client.run(worker_children).values() for pid in children["busy"]]
            if not busy:
                break
            time.sleep(0.1)
        assert busy == []


@pytest.mark.filterwarnings("ignore:Port .* is already in use:UserWarning")  # distributed's, of its dashboard
def test_dask_losing_the_machinery_is_no_result_of_the_point(fmus: dict[str, Path]) -> None:
    """Dask workers whose cosim worker process cannot start (a broken Python for it): the executor raises
    ClusterError (the sweep stops; ``--resume`` retries) rather than recording the points as crashes."""
    distributed = pytest.importorskip("distributed")
    from cosim.sweep.cluster import ClusterError

    with (
        distributed.LocalCluster(
            n_workers=1,
            processes=True,
            threads_per_worker=1,
            dashboard_address=None,
            env={"PYTHONHOME": "/nonexistent"},
        ) as broken,
        DaskExecutor(broken.scheduler_address, fmus, point_timeout=60) as executor,
    ):
        got: list[PointResult] = []
        with pytest.raises(ClusterError, match="WorkerDied"):
            executor.run([_task(0), _task(1)], got.append)
    assert got == []


def test_a_worker_that_never_starts_is_said_not_waited_for(
    fmus: dict[str, Path], private_tmp: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A worker stuck before it is ready (here its interpreter sleeps in sitecustomize, as on a hung file
    system): the executor gives up after START_TIMEOUT (1 s here, 120 s as shipped) with WorkerDied."""
    from cosim.sweep import worker as worker_module
    from cosim.sweep.worker import WorkerDied

    slow = private_tmp / "slow"
    slow.mkdir()
    (slow / "sitecustomize.py").write_text("import time\ntime.sleep(60)\n")
    monkeypatch.setenv("PYTHONPATH", str(slow))
    monkeypatch.setattr(worker_module, "START_TIMEOUT", 1.0)
    start = time.monotonic()
    with pytest.raises(WorkerDied, match="did not start within 1 s"):
        LocalExecutor(fmus, workers=1).run([_task(0)], lambda result: None)
    assert time.monotonic() - start < 20


def test_a_dask_worker_keeps_only_the_fmu_files_used_last(tmp_path: Path) -> None:
    """Every FMU version of every sweep reaches a long-lived Dask worker: only FILES_KEPT stay on its disk."""
    from cosim.sweep.cluster import FILES_KEPT, _WorkerState
    from cosim.sweep.worker import file_digest

    state = _WorkerState(tmp_path)
    blobs = [f"fmu {i}".encode() for i in range(FILES_KEPT + 5)]
    first = state.file(blobs[0], file_digest(blobs[0]), "/client/plant.fmu")
    for i, blob in enumerate(blobs[1:], 1):
        state.file(blob, file_digest(blob), "/client/plant.fmu")
        if i % 4 == 0:  # used again: kept
            assert state.file(blobs[0], file_digest(blobs[0]), "/client/plant.fmu").path == first.path
    on_disk = sorted(tmp_path.glob("fmus/*/plant.fmu"))
    assert len(on_disk) == FILES_KEPT
    assert Path(first.path).read_bytes() == blobs[0]
    assert {p.read_bytes() for p in on_disk} == {blobs[0], *blobs[-(FILES_KEPT - 1) :]}
    state.close()
