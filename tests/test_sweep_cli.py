"""``cosim sweep`` end to end, in subprocesses, on the real FMUs: the table against ``cosim run``, locally and on a
Dask LocalCluster; a sweep killed half-way and resumed; a changed FMU; gates, JUnit; every bad input as one line.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from cosim.build import ensure_fmus, source_dir
from cosim.mk_metrics import METRIC_NAMES
from cosim.sweep.point import flatten
from cosim.sweep.table import read_rows

pytestmark = pytest.mark.pythonfmu_binary

#: Four short points (4 s of the circle): two controller periods x two encoder resolutions.
SMALL = (
    "--grid",
    "controller.Ts=0.01,0.02",
    "--grid",
    "controller.encoder_counts=0,256",
    "--set",
    "controller.feedback=odometry",
    "--stop-time",
    "4",
    "--no-plot",
)


def _cosim(*args: str, env: dict[str, str] | None = None, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def _rows(folder: Path) -> list[dict[str, Any]]:
    _, rows, cut = read_rows(folder / "points.csv")
    assert not cut
    return rows


def _run_metrics(tmp: Path, name: str, *args: str) -> dict[str, Any]:
    out = tmp / name
    proc = _cosim("run", "--no-plot", "--out", str(out), *args)
    assert proc.returncode in (0, 1), proc.stderr
    metrics = flatten(json.loads((out / "metrics.json").read_text()))
    return {k: metrics.get(k) for k in METRIC_NAMES if k != "error_rms_window"}


def _same_as_cosim_run(rows: list[dict[str, Any]], tmp: Path, fmus: dict[str, Path]) -> None:
    assert sorted((r["controller.Ts"], r["controller.encoder_counts"]) for r in rows) == [
        (0.01, 0),
        (0.01, 256),
        (0.02, 0),
        (0.02, 256),
    ]
    for r in rows:
        assert r["status"] == "ok", r
        ts, counts = r["controller.Ts"], r["controller.encoder_counts"]
        expected = _run_metrics(
            tmp,
            f"run-{ts}-{counts}",
            *("--step", f"controller={ts!r}", "--set", f"controller.encoder_counts={counts}"),
            *("--set", "controller.feedback=odometry", "--stop-time", "4"),
        )
        got = {k: r[k] for k in expected}
        assert got == expected  # metric for metric, to the bit (the table writes repr: it round-trips)


def test_a_small_sweep_equals_cosim_run_point_by_point(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "sweep"
    proc = _cosim("sweep", *SMALL, "--workers", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    rows = _rows(out)
    _same_as_cosim_run(rows, tmp_path, fmus)
    assert len({r["digest"] for r in rows}) == 4
    study = json.loads((out / "study.json").read_text())
    assert study["study_digest"]
    assert (out / "summary.md").is_file()
    assert (out / "points.parquet").is_file()
    import pyarrow.parquet as pq

    table = pq.read_table(out / "points.parquet").to_pylist()
    assert sorted(table, key=lambda r: r["point"]) == sorted(rows, key=lambda r: r["point"])


def test_the_same_sweep_on_a_dask_local_cluster(tmp_path: Path, fmus: dict[str, Path]) -> None:
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        out = tmp_path / "sweep"
        proc = _cosim("sweep", *SMALL, "--scheduler", cluster.scheduler_address, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    _same_as_cosim_run(_rows(out), tmp_path, fmus)


def _slow_sweep(out: Path, *extra: str) -> subprocess.Popen[str]:
    """Eight points of about 0.3 s each on one worker (8 s of the circle at a 1 ms base step)."""
    args = ["--grid", "controller.encoder_counts=0:7:8", "--dt", "0.001", "--stop-time", "8", "--no-plot"]
    return subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "sweep", *args, "--workers", "1", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )


def _wait_rows(table: Path, n: int, proc: subprocess.Popen[str], limit: float = 120.0) -> None:
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if table.exists() and table.read_bytes().count(b"\n") > n:  # the header and n rows
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"{table}: fewer than {n} rows after {limit} s")


@pytest.mark.parametrize(
    ("signum", "group"),
    [(signal.SIGTERM, False), (signal.SIGINT, True), (signal.SIGTERM, True), (signal.SIGKILL, False)],
)
def test_killed_half_way_and_resumed(tmp_path: Path, fmus: dict[str, Path], signum: int, group: bool) -> None:
    """SIGTERM to the sweep; Ctrl-C (SIGINT to the whole process group, workers too, as a terminal sends it);
    SIGTERM to the group (a CI runner or batch system stopping a job); SIGKILL to the sweep alone."""
    out = tmp_path / "sweep"
    proc = _slow_sweep(out, "--out", str(out))
    _wait_rows(out / "points.csv", 3, proc)
    if group:
        os.killpg(proc.pid, signum)
    else:
        proc.send_signal(signum)
    _stdout, stderr = proc.communicate(timeout=60)
    if signum != signal.SIGKILL:
        assert proc.returncode == 128 + signum, stderr
        assert "--resume" in stderr
        assert "Traceback" not in stderr
    else:
        assert proc.returncode == -signum
    before = _rows(out)  # the CSV parses, whole rows only
    assert 3 <= len(before) < 8
    assert {r["status"] for r in before} == {"ok"}  # the point the stop cut short is not a "crash"
    time.sleep(0.5)  # a worker of the killed sweep exits when its pipe closes
    resumed = _cosim("sweep", "--resume", str(out))
    assert resumed.returncode == 0, resumed.stderr
    after = _rows(out)
    assert sorted(r["point"] for r in after) == list(range(8))  # none lost, none twice
    assert after[: len(before)] == before  # the finished ones were kept, not run again
    assert f"{8 - len(before)} run now" in resumed.stdout
    assert f"{len(before)} kept from before" in resumed.stdout

    # one FMU source changed: other digests, every point runs again; the old rows are kept aside
    src = tmp_path / "fmu_src"
    shutil.copytree(source_dir(), src)
    (src / "mk_controller.py").write_text((src / "mk_controller.py").read_text() + "\n# changed\n")
    changed = ensure_fmus(tmp_path / "changed", src=src)
    again = _cosim(
        "sweep",
        "--resume",
        str(out),
        "--fmu",
        f"plant={changed['plant']}",
        "--fmu",
        f"controller={changed['controller']}",
    )
    assert again.returncode == 0, again.stderr
    rerun = _rows(out)
    assert sorted(r["point"] for r in rerun) == list(range(8))
    assert not {r["digest"] for r in rerun} & {r["digest"] for r in after}
    assert "8 run now" in again.stdout
    _, superseded, _ = read_rows(out / "superseded.csv")
    assert sorted(r["digest"] for r in superseded) == sorted(r["digest"] for r in after)
    assert [r["error_rms"] for r in rerun] == [r["error_rms"] for r in after]  # a comment changes no number


def test_gates_exit_codes_and_junit(tmp_path: Path, fmus: dict[str, Path]) -> None:
    import xmlschema

    out = tmp_path / "hold"
    ok = _cosim("sweep", *SMALL, "--fail-if", "error_rms>1", "--junit", str(tmp_path / "hold.xml"), "--out", str(out))
    assert ok.returncode == 0, ok.stderr
    rows = _rows(out)
    bound = sorted(r["error_final"] for r in rows)[1]  # two of the four points are above it
    out = tmp_path / "fail"
    junit = tmp_path / "fail.xml"
    failing = _cosim(
        "sweep",
        *SMALL,
        "--fail-if",
        f"error_final>{bound!r}",
        "--fail-if",
        "error_rms>0.5 when controller.Ts<=0.01",
        "--junit",
        str(junit),
        "--out",
        str(out),
    )
    assert failing.returncode == 1, failing.stderr
    above = [r["name"] for r in rows if r["error_final"] > bound]
    assert len(above) == 2
    for name in above:
        assert name in failing.stdout
    for r in rows:
        if r["name"] not in above:
            assert f"FAIL {r['name']}" not in failing.stdout
    xmlschema.XMLSchema(str(Path(__file__).parent / "data" / "junit-jenkins.xsd")).validate(junit)
    assert junit.read_text().count("<testcase") == 4


BAD = [
    (["--grid", "plant.nope=1,2"], "not a parameter of MKRobotPlant"),
    (["--grid", "controller.Ts=0.01:0.02"], "START:STOP:COUNT"),
    (["--grid", "controller.Ts="], "no values"),
    (["--grid", "plant.mc=1:2:0"], "count"),
    (["--draw", "plant.mc=gaussian(1,2)", "--samples", "4"], "plant.mc"),
    (["--draw", "plant.mc=uniform(2,1)", "--samples", "4"], "plant.mc"),
    (["--grid", "plant.mc=4,5", "--metric", "error_rmss"], "not a metric"),
    (["--grid", "plant.mc=4,5", "--fail-if", "error_rmss>1"], "error_rmss"),
    (["--grid", "plant.mc=4,5", "--fail-if", "error_rms>>1"], "error_rms>>1"),
    (["--grid", "plant.mc=4,5", "--scheduler", "tcp://127.0.0.1:1"], "127.0.0.1:1"),
    (["--grid", "plant.mc=4,5", "--workers", "0"], "--workers"),
    (["--grid", "plant.mc=4,5", "--point-timeout", "-1"], "--point-timeout"),
]


@pytest.mark.parametrize(("args", "match"), BAD)
def test_bad_input_is_one_line_exit_2_nothing_written(
    tmp_path: Path, fmus: dict[str, Path], args: list[str], match: str
) -> None:
    out = tmp_path / "out"
    start = time.monotonic()
    proc = _cosim("sweep", *args, "--stop-time", "1", "--out", str(out), timeout=60)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert time.monotonic() - start < 30  # an unreachable scheduler is said within a few seconds, never a hang
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert match in lines[0]
    assert not out.exists()


def test_bad_study_file_and_a_resume_of_another_study(tmp_path: Path, fmus: dict[str, Path]) -> None:
    study = tmp_path / "study.toml"
    study.write_text('[grid]\n"plant.mc" = [4, 5]\n[run]\nstop_time = 1\nspeed = 3\n')
    proc = _cosim("sweep", str(study), "--out", str(tmp_path / "a"))
    assert proc.returncode == 2
    assert "unknown key 'speed'" in proc.stderr
    assert not (tmp_path / "a").exists()
    out = tmp_path / "b"
    first = _cosim("sweep", "--grid", "plant.mc=4,5", "--stop-time", "1", "--no-plot", "--out", str(out))
    assert first.returncode == 0, first.stderr
    table = (out / "points.csv").read_bytes()
    other = _cosim("sweep", "--grid", "plant.mc=4,6", "--stop-time", "1", "--resume", str(out))
    assert other.returncode == 2
    assert "another study" in other.stderr
    assert len(other.stderr.strip().splitlines()) == 1
    assert (out / "points.csv").read_bytes() == table  # untouched
    not_empty = _cosim("sweep", "--grid", "plant.mc=4,5", "--stop-time", "1", "--out", str(out))
    assert not_empty.returncode == 2
    assert "not empty" in not_empty.stderr


def test_a_segfault_a_hang_and_a_divergence_are_recorded_and_reported(
    tmp_path: Path, sabotaged: dict[str, Path]
) -> None:
    """With the sabotaged controller (tests/conftest.py): K0_1 = 666 segfaults, 777 hangs; K1 = 1e4 diverges."""
    from conftest import HANG, SEGFAULT

    out, junit = tmp_path / "hostile", tmp_path / "hostile.xml"
    zipped = f"controller.K0_1=10,{SEGFAULT},{HANG},10 controller.K1_1=5,5,5,1e4 controller.K1_2=5,5,5,1e4"
    proc = _cosim(
        "sweep",
        "--zip",
        zipped,
        *("--set", "controller.u_max=1e300", "--set", "plant.u_max=1e300", "--stop-time", "1"),
        *("--fmu", f"plant={sabotaged['plant']}", "--fmu", f"controller={sabotaged['controller']}"),
        *("--point-timeout", "3", "--workers", "2", "--fail-if", "error_rms>1", "--junit", str(junit)),
        *("--out", str(out)),
    )
    assert proc.returncode == 1, proc.stderr
    rows = {r["controller.K0_1"] if r["controller.K1_1"] == 5 else "diverged": r for r in _rows(out)}
    assert rows[10.0]["status"] == "ok"
    assert rows[SEGFAULT]["status"] == "crashed"
    assert "SIGSEGV" in rows[SEGFAULT]["reason"]
    assert rows[HANG]["status"] == "timeout"
    assert "3 s" in rows[HANG]["reason"]
    assert rows["diverged"]["status"] == "failed"
    assert "non-finite" in rows["diverged"]["reason"]
    for key in (SEGFAULT, HANG, "diverged"):
        assert f"FAIL {rows[key]['name']}" in proc.stdout
    assert f"FAIL {rows[10.0]['name']}" not in proc.stdout
    text = junit.read_text()
    assert text.count("<testcase") == 4
    assert text.count("<error") == 3
    assert "SIGSEGV" in text
    summary = (out / "summary.md").read_text()
    assert summary.index("crashed") < summary.index("| ok")  # failures first


def test_sobol_indices_of_a_metric_that_depends_on_one_drawn_parameter(tmp_path: Path, fmus: dict[str, Path]) -> None:
    """The plant's torque limit, drawn far above the controller's own (1.5 N·m), clips nothing: it cannot
    change a single bit of any run, so its Sobol' indices are exactly 0, and the body mass explains all of
    the variance (S1 = ST = 1 within SALib's 95 % interval)."""
    out = tmp_path / "sobol"
    draws = ("--draw", "plant.mc=±10%", "--draw", "plant.u_max=uniform(1e6,2e6)")
    proc = _cosim("sweep", *draws, "--method", "sobol", "--samples", "64", "--stop-time", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    rows = _rows(out)
    assert len(rows) == 64 * (2 + 2)  # Saltelli without second order: N (D + 2)
    s = json.loads((out / "sensitivity.json").read_text())
    assert s["parameters"] == ["plant.mc", "plant.u_max"]
    assert s["metric"] == "error_rms"
    assert s["S1"][1] == 0.0
    assert s["ST"][1] == 0.0
    for index in ("S1", "ST"):
        assert abs(s[index][0] - 1.0) <= s[f"{index}_conf"][0], s
        assert s[f"{index}_conf"][0] < 0.5  # the interval says something at N = 64
    assert (out / "sensitivity-sobol-error_rms.png").is_file()


def test_random_draws_are_seeded_and_keep_runs_are_cosim_runs(tmp_path: Path, fmus: dict[str, Path]) -> None:
    """The plant's masses ±10 % (the controller keeps its nominal model): the same seed gives the same table;
    a kept run is the same files as ``cosim run`` of that point."""
    args = ("--draw", "plant.mc=±10%", "--draw", "plant.mo=uniform(-10%,10%)", "--samples", "3", "--stop-time", "2")
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert _cosim("sweep", *args, "--seed", "7", "--keep-runs", "--no-plot", "--out", str(a)).returncode == 0
    assert _cosim("sweep", *args, "--seed", "7", "--no-plot", "--out", str(b)).returncode == 0
    assert _cosim("sweep", *args, "--seed", "8", "--no-plot", "--out", str(c)).returncode == 0

    def key(rows: list[dict[str, Any]]) -> list[tuple[Any, ...]]:
        return sorted((r["point"], r["plant.mc"], r["plant.mo"], r["error_rms"]) for r in rows)

    assert key(_rows(a)) == key(_rows(b))
    assert [k[1] for k in key(_rows(a))] != [k[1] for k in key(_rows(c))]
    for r in _rows(a):
        assert 6.3 <= r["plant.mc"] <= 7.7
        kept = a / "runs" / f"{r['point']:04d}"
        metrics = json.loads((kept / "metrics.json").read_text())
        assert metrics["config"]["parameters"]["plant"] == {"mc": r["plant.mc"], "mo": r["plant.mo"]}
        assert "controller" not in metrics["config"]["parameters"]  # the controller's model: nominal
        mine = tmp_path / f"run-{r['point']}"
        proc = _cosim(
            "run", "--no-plot", "--stop-time", "2", "--out", str(mine),
            "--set", f"plant.mc={r['plant.mc']!r}", "--set", f"plant.mo={r['plant.mo']!r}",
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        assert (kept / "results.csv").read_bytes() == (mine / "results.csv").read_bytes()


def test_categorical_axes_and_the_step_summary(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out, summary = tmp_path / "cat", tmp_path / "step-summary.md"
    summary.write_text("earlier step\n")
    proc = _cosim(
        "sweep",
        *("--grid", "exchange=gauss-seidel,jacobi", "--grid", "trajectory=circle,lissajous", "--stop-time", "2"),
        *("--fail-if", "error_rms>1 when trajectory==circle", "--out", str(out)),
        env={"GITHUB_STEP_SUMMARY": str(summary)},
    )
    assert proc.returncode == 0, proc.stderr
    rows = _rows(out)
    assert sorted((r["exchange"], r["trajectory"]) for r in rows) == [
        ("gauss-seidel", "circle"),
        ("gauss-seidel", "lissajous"),
        ("jacobi", "circle"),
        ("jacobi", "lissajous"),
    ]
    text = summary.read_text()
    assert text.startswith("earlier step\n")  # appended, not replaced
    assert "cosim sweep" in text
    assert "](" not in text.split("earlier step\n", 1)[1]  # no image links: the job summary has no files
    assert any(p.suffix == ".png" for p in out.iterdir())


def test_a_sweep_being_written_is_not_resumed_or_reused_by_another(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "busy"
    proc = _slow_sweep(out, "--out", str(out))
    try:
        _wait_rows(out / "points.csv", 1, proc)
        other = _cosim("sweep", "--resume", str(out), timeout=60)
        assert other.returncode == 2
        assert "being written by another sweep" in other.stderr
        assert len(other.stderr.strip().splitlines()) == 1
        again = _cosim("sweep", "--grid", "plant.mc=4,5", "--out", str(out), timeout=60)
        assert again.returncode == 2
        assert "not empty" in again.stderr
    finally:
        proc.terminate()
        proc.communicate(timeout=60)
    assert sorted(r["point"] for r in _rows(out)) == sorted({r["point"] for r in _rows(out)})  # no row twice


@pytest.mark.parametrize("example", ["github-actions.yml", "gitlab-ci.yml"])
def test_the_ci_examples_command_runs_and_its_gate_holds(tmp_path: Path, fmus: dict[str, Path], example: str) -> None:
    """The `cosim sweep` line of each example CI job in docs/ci, run as the job would (in a fresh folder)."""
    import re
    import shlex

    text = (Path(__file__).resolve().parents[1] / "docs" / "ci" / example).read_text()
    match = re.search(r"cosim sweep(?:\n\s+--[^\n]+)+|cosim sweep [^\n]+", text)
    assert match is not None
    args = shlex.split(match.group(0))[2:]
    assert "--junit" in args
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "sweep", *args], cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr
    junit = tmp_path / args[args.index("--junit") + 1]
    assert junit.read_text().count("<testcase") == 3
    assert (tmp_path / args[args.index("--out") + 1] / "summary.md").is_file()


#: Found by trying the sweep as a hostile user: each failed before its fix (a traceback, a hang, an option
#: silently dropped, or a sweep that ran to the end before saying no).
HOSTILE = [
    (["--grid", "controller.encoder_counts=0:1024:³"], "count"),
    (["--fmu", "plant=/etc/passwd"], "not an FMU that can be read"),
    (["--grid", "plant.mc=4", "--grid", "plant.mc=5"], "given twice"),
    (["--set", "plant.mc=5", "--set", "plant.mc=6"], "given twice"),
    (["--step", "plant=0.01", "--step", "plant=0.02"], "given twice"),
    (["--draw", "plant.mc=±10%", "--draw", "plant.mc=±50%", "--samples", "2"], "given twice"),
    (["--grid", "trajectory=circle", "--grid", "controller.trajectory=lissajous"], "given twice"),
    (["--grid", "exchange=jacobi,gauss-seidel", "--fail-if", "error_rms>100 when exchange<3"], "exchange"),
    (["--window", "5:10"], "starts at or after the stop time 1 s"),
]


@pytest.mark.parametrize(("args", "match"), HOSTILE)
def test_hostile_input_is_one_line_exit_2_before_anything_runs(
    tmp_path: Path, fmus: dict[str, Path], args: list[str], match: str
) -> None:
    out = tmp_path / "out"
    proc = _cosim("sweep", *args, "--stop-time", "1", "--out", str(out), timeout=60)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert match in lines[0]
    assert not out.exists()


def test_the_wrong_fmu_and_junit_over_the_sweeps_own_files(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "out"
    wrong = _cosim("sweep", "--fmu", f"plant={fmus['controller']}", "--stop-time", "1", "--out", str(out))
    assert wrong.returncode == 2
    assert "is it the plant's FMU?" in wrong.stderr
    for name in ("points.csv", "study.json", "summary.md"):
        proc = _cosim("sweep", "--stop-time", "1", "--out", str(out), "--junit", str(out / name))
        assert proc.returncode == 2, proc.stderr
        assert "a file the sweep writes itself" in proc.stderr
    assert not out.exists()
    # the common CI layout: the JUnit file in the new output folder
    ok = _cosim("sweep", "--stop-time", "1", "--no-plot", "--out", str(out), "--junit", str(out / "junit.xml"))
    assert ok.returncode == 0, ok.stderr
    assert (out / "junit.xml").read_text().count("<testcase") == 1
    # a gate and a metric given when resuming judge the saved study (no "another study")
    resumed = _cosim("sweep", "--resume", str(out), "--fail-if", "error_rms>1e-9", "--metric", "error_max")
    assert resumed.returncode == 1, resumed.stderr
    assert "FAIL base" in resumed.stdout
    assert "0 run now" in resumed.stdout


def test_a_scheduler_that_accepts_and_never_answers_is_one_line_in_seconds(tmp_path: Path) -> None:
    import socket
    import threading

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    held: list[Any] = []
    threading.Thread(target=lambda: held.extend(server.accept() for _ in range(8)), daemon=True).start()
    address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
    start = time.monotonic()
    proc = _cosim("sweep", "--scheduler", address, "--stop-time", "1", "--out", str(tmp_path / "x"), timeout=60)
    assert time.monotonic() - start < 30
    assert proc.returncode == 2
    assert address in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()
    server.close()


def test_a_resume_after_a_cut_line_leaves_whole_rows(tmp_path: Path, fmus: dict[str, Path]) -> None:
    """A machine crash can leave half a row; resuming drops it and must not append to it."""
    out = tmp_path / "cut"
    first = _cosim("sweep", "--grid", "plant.mc=4,5,6", "--stop-time", "1", "--no-plot", "--out", str(out))
    assert first.returncode == 0, first.stderr
    table = out / "points.csv"
    data = table.read_bytes()
    table.write_bytes(data[: data.rstrip(b"\n").rfind(b"\n") + 20])  # the last row cut after 19 bytes
    for _ in range(2):  # the second resume reads what the first wrote
        resumed = _cosim("sweep", "--resume", str(out))
        assert resumed.returncode == 0, resumed.stderr
    assert sorted(r["point"] for r in _rows(out)) == [0, 1, 2]
    assert "0 run now" in resumed.stdout


def test_fmus_rebuilt_from_the_same_sources_are_the_same_fmus_to_resume(tmp_path: Path, fmus: dict[str, Path]) -> None:
    """PythonFMU writes a new GUID and time at every build: neither makes a point run again."""
    out = tmp_path / "same"
    first = _cosim("sweep", "--grid", "plant.mc=4,5", "--stop-time", "1", "--no-plot", "--out", str(out))
    assert first.returncode == 0, first.stderr
    again = ensure_fmus(tmp_path / "rebuilt")  # the same sources, another build
    assert again["plant"].read_bytes() != fmus["plant"].read_bytes()
    fmu_options = ("--fmu", f"plant={again['plant']}", "--fmu", f"controller={again['controller']}")
    resumed = _cosim("sweep", "--resume", str(out), *fmu_options)
    assert resumed.returncode == 0, resumed.stderr
    assert "0 run now" in resumed.stdout
    assert not (out / "superseded.csv").exists()


@pytest.mark.parametrize(
    ("module", "args", "says"),
    [
        ("distributed", ["--scheduler", "tcp://127.0.0.1:8786"], "pip install 'mk-cosim[cluster]'"),
        ("SALib", ["--draw", "plant.mc=±10%", "--method", "sobol", "--samples", "4"], "mk-cosim[sensitivity]"),
    ],
)
def test_an_extra_that_is_not_installed_is_one_line(tmp_path: Path, module: str, args: list[str], says: str) -> None:
    """Without the extra (its import fails as it does when the package is missing): exit 2, nothing written."""
    out = tmp_path / "x"
    code = f"import sys; sys.modules[{module!r}] = None; from cosim.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.run(
        [sys.executable, "-c", code, "sweep", *args, "--stop-time", "1", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert says in proc.stderr
    assert not out.exists()
