"""Tier (c): ``cosim run`` against a hostile user and machine — the output folder, signals, pipes, odd values.

Every case runs the real CLI in a subprocess (as a user does) with the real FMUs,
and checks the documented outcome: exit 0 with complete results, or one line on
stderr with exit 2 (bad input, or a folder that cannot hold the results) or
128 + signal, and nothing half-written or left behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from cosim.results import STAGING

SHORT = ("--stop-time", "0.5", "--no-plot")
#: A run long enough to be caught while writing: 60,001 rows (3 blocks of CSV, about 0.9 s at 15 µs a row).
LONG = ("--trajectory", "lissajous", "--dt", "0.001", "--stop-time", "60")


def _cosim(*args: str, cwd: Path | None = None, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", *args],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=cwd,
        **kw,  # type: ignore[arg-type]
    )


def _one_line(proc: subprocess.CompletedProcess[str], code: int, words: str) -> None:
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert proc.stderr.count("\n") == 1, proc.stderr
    assert words in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def _complete(folder: Path, plot: bool = False) -> None:
    names = sorted(p.name for p in folder.iterdir())
    assert names == (["metrics.json", "results.csv", "run.png"] if plot else ["metrics.json", "results.csv"])
    assert json.loads((folder / "metrics.json").read_text())["status"] == "ok"


def _wait_for(path: Path, proc: subprocess.Popen[bytes], timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.005)


def _start_long(out: Path, **kw: object) -> subprocess.Popen[str]:
    """A :data:`LONG` run without the figure into ``out``, started in the background (text pipes)."""
    return subprocess.Popen(  # type: ignore[call-overload]
        [sys.executable, "-m", "cosim.cli", "run", "--no-plot", *LONG, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


# -- 2. the output folder is really claimed -----------------------------------------------------------


def test_an_existing_empty_folder_is_kept_itself(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    out.chmod(0o751)
    before = out.stat()
    _cosim(*SHORT, "--out", str(out)).check_returncode()
    after = out.stat()
    # the same folder: a shell standing in it still sees the results
    assert (after.st_ino, after.st_dev, after.st_mode, after.st_uid) == (
        before.st_ino,
        before.st_dev,
        before.st_mode,
        before.st_uid,
    )
    _complete(out)


def test_out_dot_writes_into_the_current_folder(tmp_path: Path, fmus: dict[str, Path]) -> None:
    here = tmp_path / "here"
    here.mkdir()
    inode = here.stat().st_ino
    proc = _cosim(*SHORT, "--out", ".", cwd=here)
    assert proc.returncode == 0, proc.stderr
    assert here.stat().st_ino == inode
    _complete(here)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["here"]  # nothing beside it


def test_a_symlink_to_an_empty_folder_stays_a_symlink(tmp_path: Path, fmus: dict[str, Path]) -> None:
    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "link"
    link.symlink_to(real)
    _cosim(*SHORT, "--out", str(link)).check_returncode()
    assert link.is_symlink()
    assert link.resolve() == real
    _complete(real)


def test_a_broken_symlink_is_refused(tmp_path: Path) -> None:
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "nowhere")
    _one_line(_cosim(*SHORT, "--out", str(link)), 2, "symbolic link to a missing folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link"]


@contextlib.contextmanager
def _tmpfs(where: Path, size: str) -> Iterator[Path]:
    """A real, small file system mounted at ``where`` (needs root; the test skips without it)."""
    where.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.decode().strip() or proc.returncode}")
    try:
        yield where
    finally:
        subprocess.run(["umount", str(where)], check=True)


def test_a_mount_point_is_used_as_a_folder(tmp_path: Path, fmus: dict[str, Path]) -> None:
    with _tmpfs(tmp_path / "mnt", "64m") as mnt:
        dev = mnt.stat().st_dev
        _cosim(*SHORT, "--out", str(mnt)).check_returncode()
        assert mnt.stat().st_dev == dev
        assert os.path.ismount(mnt)
        _complete(mnt)


def test_a_full_disk_is_one_line_and_nothing_half_written(tmp_path: Path, fmus: dict[str, Path]) -> None:
    # results.csv of the 32 s circle is about 2.4 MB: it cannot fit in 256 KiB
    with _tmpfs(tmp_path / "small", "256k") as mnt:
        out = mnt / "run"
        proc = _cosim("--no-plot", "--out", str(out))
        _one_line(proc, 2, "No space left on device")
        assert list(mnt.iterdir()) == []  # neither the folder nor its staging folder


def test_a_full_temporary_folder_is_one_line(tmp_path: Path, fmus: dict[str, Path]) -> None:
    # the FMUs are extracted into TMPDIR at every run: 64 KiB does not hold one
    with _tmpfs(tmp_path / "tmp", "64k") as tmp:
        proc = _cosim(*SHORT, "--out", str(tmp_path / "run"), env={**os.environ, "TMPDIR": str(tmp)})
        _one_line(proc, 2, "cannot extract MKRobotPlant.fmu into")
        assert "No space left on device" in proc.stderr
        assert list(tmp.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tmp"]


@pytest.mark.parametrize("length", [200, 255])
def test_a_name_at_the_file_name_limit_works(tmp_path: Path, fmus: dict[str, Path], length: int) -> None:
    out = tmp_path / ("n" * length)  # NAME_MAX is 255 bytes on Linux file systems
    _cosim(*SHORT, "--out", str(out)).check_returncode()
    _complete(out)


def test_a_name_over_the_limit_is_one_line(tmp_path: Path) -> None:
    _one_line(_cosim(*SHORT, "--out", str(tmp_path / ("n" * 256))), 2, "File name too long")
    assert list(tmp_path.iterdir()) == []


def test_a_path_with_dotdot(tmp_path: Path, fmus: dict[str, Path]) -> None:
    # read as a path: missing/../run is run, and no folder 'missing' is made
    proc = _cosim(*SHORT, "--out", "missing/../run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    _complete(tmp_path / "run")


def test_two_runs_on_one_folder_the_second_is_refused_at_once(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "shared"
    first = _start_long(out)
    try:
        _wait_for(out / STAGING, first)
        second = _cosim(*SHORT, "--out", str(out))
        assert first.poll() is None  # refused while the first is still running, not after a whole run
        _one_line(second, 2, "is being written by another run")
        assert first.wait(timeout=300) == 0
    finally:
        if first.poll() is None:
            first.kill()
    _complete(out)


def test_a_folder_left_by_a_killed_run_is_refused_with_the_way_out(tmp_path: Path) -> None:
    out = tmp_path / "old"
    (out / STAGING).mkdir(parents=True)
    _one_line(_cosim(*SHORT, "--out", str(out)), 2, f"then remove {str(out / STAGING)!r}")


def test_empty_out_is_refused(tmp_path: Path) -> None:
    _one_line(_cosim(*SHORT, "--out", "", cwd=tmp_path), 2, "--out '' is empty")
    assert list(tmp_path.iterdir()) == []


# -- 3. signals until the end; a closed stdout ----------------------------------------------------------


@pytest.mark.parametrize(
    ("sig", "plot", "moment", "wait_for"),
    [
        (signal.SIGTERM, False, "while writing results.csv", "results.csv"),
        (signal.SIGINT, False, "while writing results.csv", "results.csv"),
        (signal.SIGTERM, True, "while drawing run.png", "metrics.json"),
    ],
    ids=["sigterm-csv", "sigint-csv", "sigterm-figure"],
)
def test_a_signal_while_writing_discards_the_run(
    tmp_path: Path, fmus: dict[str, Path], sig: int, plot: bool, moment: str, wait_for: str
) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "cosim.cli", "run", *LONG, "--out", str(out)] + ([] if plot else ["--no-plot"])
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _wait_for(out / STAGING / wait_for, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + sig, err
    assert f"interrupted by signal {sig} ({moment}); nothing written" in err.decode()
    assert list(tmp_path.iterdir()) == []  # nothing committed, nothing left behind


def _closed_early(tmp_path: Path, lines_read: int) -> tuple[int, str, Path]:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "run", *SHORT, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    assert proc.stderr is not None
    for _ in range(lines_read):
        proc.stdout.readline()
    proc.stdout.close()  # the reader goes away, like `| head -1`
    err = proc.stderr.read()
    return proc.wait(timeout=300), err, out


@pytest.mark.parametrize("lines_read", [0, 1])
def test_a_reader_that_exits_early_does_not_break_a_finished_run(
    tmp_path: Path, fmus: dict[str, Path], lines_read: int
) -> None:
    code, err, out = _closed_early(tmp_path, lines_read)
    assert code == 0, err
    assert err == ""  # no traceback, no "Exception ignored ... BrokenPipeError"
    _complete(out)


# -- 5, 6. odd values, repeated options -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "code", "words"),
    [
        (["--set", "controller.feedback=²"], 2, "is not a known feedback choice"),
        (["--set", "controller.seed=³"], 2, "is not a number"),
        (["--set", "controller.feedback=١"], 2, "is not a known feedback choice"),  # an Arabic-Indic one
        (["--dt", "０.０１"], 2, "is not a number"),  # full-width digits
        (["--set", "plant.mc=١٫٥"], 2, "is not a number"),
        (["--step", "controller=0.01\u00a0"], 0, ""),  # a no-break space around a value is whitespace
        (["--set", "plant.mc=\t7.5\u2003"], 0, ""),
        (["--set", "plant.mc=7_5"], 2, "is not a number"),  # float() reads it as 75: a typo
        (["--dt", "1_0"], 2, "is not a number"),
        (["--step", "\u2009controller=0.01"], 0, ""),
        (["--set", "controller.feedback=\u00a0odometry"], 0, ""),
        (["--trajectory", "circle\u200b"], 2, "is not a known trajectory"),  # a zero-width space is not
        (["--trajectory", "1" * 5000], 2, "is not a known trajectory"),  # past int()'s 4300-digit limit
        (["--set", "plant.mc=7.5\x00"], None, ""),  # argv cannot hold a NUL: the OS refuses it
    ],
)
def test_odd_characters_in_values(
    tmp_path: Path, fmus: dict[str, Path], args: list[str], code: int | None, words: str
) -> None:
    out = tmp_path / "run"
    if code is None:
        with pytest.raises(ValueError, match="null byte"):
            _cosim(*SHORT, *args, "--out", str(out))
        return
    proc = _cosim(*SHORT, *args, "--out", str(out))
    if code == 0:
        assert proc.returncode == 0, proc.stderr
        _complete(out)
    else:
        _one_line(proc, code, words)
        assert list(tmp_path.iterdir()) == []


def test_a_path_that_is_not_text_is_printed(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = os.fsencode(tmp_path) + b"/\xff\xfe"  # not UTF-8: Python sees surrogates
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", *SHORT, "--out", out], capture_output=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr
    assert b"written to" in proc.stdout
    _complete(Path(os.fsdecode(out)))


@pytest.mark.parametrize(
    "args",
    [
        ["--dt", "0.01", "--dt", "0.02"],
        ["--stop-time", "1", "--stop-time", "2"],
        ["--trajectory", "circle", "--trajectory", "lissajous"],
        ["--exchange", "jacobi", "--exchange", "gauss-seidel"],
        ["--out", "a", "--out", "b"],
        ["--no-plot", "--no-plot"],
    ],
    ids=lambda a: a[0],
)
def test_a_scalar_option_given_twice_is_an_error(tmp_path: Path, args: list[str]) -> None:
    proc = _cosim(*args, cwd=tmp_path)
    _one_line(proc, 2, f"{args[0]} is given twice")
    assert list(tmp_path.iterdir()) == []


# -- what a run says about itself ----------------------------------------------------------------------


def test_a_coarse_grid_is_warned_about_and_stated(tmp_path: Path, fmus: dict[str, Path]) -> None:
    coarse = _cosim("--no-plot", "--dt", "0.1", "--out", str(tmp_path / "coarse"))
    assert coarse.returncode == 0, coarse.stderr
    assert coarse.stderr.count("\n") == 1
    assert "warning: error_rms is sampled every dt = 0.1 s, coarser than the transient" in coarse.stderr
    fine = _cosim("--no-plot", "--dt", "0.01", "--out", str(tmp_path / "fine"))
    assert fine.returncode == 0
    assert fine.stderr == ""
    m_coarse = json.loads((tmp_path / "coarse" / "metrics.json").read_text())
    m_fine = json.loads((tmp_path / "fine" / "metrics.json").read_text())
    assert (m_coarse["grid_step"], m_fine["grid_step"]) == (0.1, 0.01)


def test_progress_on_a_terminal_only(tmp_path: Path, fmus: dict[str, Path]) -> None:
    import pty

    # 80,000 steps: about 3 s, past the 2 s of quiet (for both runs: the piped one would show it by then)
    args = [sys.executable, "-m", "cosim.cli", "run", "--no-plot", "--trajectory", "lissajous", "--dt", "0.0005"]
    args += ["--stop-time", "40"]
    leader, follower = pty.openpty()
    proc = subprocess.Popen([*args, "--out", str(tmp_path / "tty")], stdout=follower, stderr=subprocess.PIPE)
    os.close(follower)
    seen = b""
    with contextlib.suppress(OSError):  # EIO once the child has closed the terminal
        while chunk := os.read(leader, 4096):
            seen += chunk
    os.close(leader)
    assert proc.wait(timeout=300) == 0
    text = seen.decode()
    assert "steps/s, ETA" in text
    assert "t = " in text
    assert "written to" in text
    piped = subprocess.run([*args, "--out", str(tmp_path / "pipe")], capture_output=True, text=True, timeout=300)
    assert piped.returncode == 0
    assert "ETA" not in piped.stdout
    assert "\r" not in piped.stdout


# -- what a hostile tester found after the first fixes (each reproduced first, then fixed) ---------------


def test_a_full_stdout_does_not_undo_a_committed_run(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "run"
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [sys.executable, "-m", "cosim.cli", "run", *SHORT, "--out", str(out)],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            timeout=300,
        )
    assert proc.returncode == 0, proc.stderr  # was 2, "No space left on device; nothing written"
    assert proc.stderr == ""
    _complete(out)


@pytest.mark.parametrize("closed", [1, 2], ids=["stdout", "stderr"])
def test_a_closed_standard_stream_still_gets_the_figure(tmp_path: Path, fmus: dict[str, Path], closed: int) -> None:
    # a pipe opened later must not land on the closed descriptor (the painter's did, and run.png was lost)
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", "--stop-time", "0.5", "--out", str(out)],
        pass_fds=(),
        preexec_fn=lambda: os.close(closed),
        timeout=300,
    )
    assert proc.returncode == 0
    _complete(out, plot=True)


def test_a_fifo_in_place_of_an_fmu_is_rebuilt(tmp_path: Path, fmus: dict[str, Path]) -> None:
    folder = tmp_path / "fmus"
    folder.mkdir()
    (folder / "MKRobotController.fmu").write_bytes(fmus["controller"].read_bytes())
    os.mkfifo(folder / "MKRobotPlant.fmu")  # opening it for reading would wait for a writer forever
    env = {**os.environ, "MK_COSIM_FMU_DIR": str(folder)}
    proc = _cosim(*SHORT, "--out", str(tmp_path / "run"), env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == f"cosim: {folder / 'MKRobotPlant.fmu'} is damaged (not a regular file); rebuilding\n"
    assert (folder / "MKRobotPlant.fmu").is_file()


def test_rows_that_do_not_fit_in_memory_are_one_line(tmp_path: Path, fmus: dict[str, Path]) -> None:
    import resource

    def limit() -> None:  # 1.2 GB of address space: enough to start, not for 10^7 rows of 41 columns (3.3 GB)
        resource.setrlimit(resource.RLIMIT_AS, (1_200_000_000, 1_200_000_000))

    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", "--no-plot", "--stop-time", "100000", "--out", str(out)],
        capture_output=True,
        text=True,
        preexec_fn=limit,
        timeout=300,
    )
    _one_line(proc, 2, "not enough memory for the 10,000,001 rows of this run; nothing written")
    assert list(tmp_path.iterdir()) == []


def test_a_user_file_that_appears_during_the_run_is_kept(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "run"
    proc = _start_long(out)
    _wait_for(out / STAGING, proc)
    (out / "results.csv").write_text("mine\n")
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2, err
    assert "results.csv" in err
    assert "nothing written" in err
    assert sorted(p.name for p in out.iterdir()) == ["results.csv"]  # no staging folder left
    assert (out / "results.csv").read_text() == "mine\n"


@pytest.mark.parametrize("how", ["renamed", "replaced"])
def test_the_folder_renamed_or_replaced_during_the_run(tmp_path: Path, fmus: dict[str, Path], how: str) -> None:
    out = tmp_path / "run"
    proc = _start_long(out)
    _wait_for(out / STAGING, proc)
    if how == "renamed":
        out.rename(tmp_path / "moved")
    else:  # deleted and made again, empty, by the user: it is theirs now
        (out / STAGING).rmdir()
        out.rmdir()
        out.mkdir()
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2, err
    kept = tmp_path / ("moved" if how == "renamed" else "run")
    assert kept.is_dir()  # the user's folder is not removed
    assert list(kept.iterdir()) == []  # and the run left nothing in it


def test_a_broken_symlink_on_the_way_is_refused(tmp_path: Path) -> None:
    (tmp_path / "link").symlink_to(tmp_path / "nowhere")
    _one_line(_cosim(*SHORT, "--out", str(tmp_path / "link" / "sub")), 2, "is a symbolic link to a missing folder")
    assert not (tmp_path / "nowhere").exists()  # its target was made before


def test_sighup_stops_the_run_like_sigterm(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "run"
    # from a terminal, SIGHUP is not ignored: whatever this test runs under (nohup makes it ignored, and an
    # ignored signal stays ignored, tested below with SIGINT)
    proc = _start_long(out, preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_DFL))
    _wait_for(out / STAGING, proc)
    proc.send_signal(signal.SIGHUP)  # the terminal closed
    assert proc.wait(timeout=300) == 128 + signal.SIGHUP
    assert list(tmp_path.iterdir()) == []


def test_a_signal_after_the_commit_never_kills_the_process(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", *SHORT, "--out", str(out)])
    deadline = time.monotonic() + 120
    while not (out / "metrics.json").exists() and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.001)
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(signal.SIGTERM)
    # 128 + 15 if it came before main() returned; 0 if it came while the interpreter exits
    assert proc.wait(timeout=300) in (0, 128 + signal.SIGTERM)
    _complete(out)


def test_an_ignored_sigint_stays_ignored(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "run"
    proc = _start_long(out, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))  # as nohup does
    _wait_for(out / STAGING, proc)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=300) == 0
    _complete(out)


def test_a_damaged_fmu_in_a_read_only_folder_is_one_line(tmp_path: Path, fmus: dict[str, Path]) -> None:
    with _tmpfs(tmp_path / "ro", "8m") as folder:
        for name in ("plant", "controller"):
            (folder / fmus[name].name).write_bytes(fmus[name].read_bytes())
        damaged = bytearray((folder / "MKRobotPlant.fmu").read_bytes())
        damaged[5000] ^= 0xFF  # inside a member's data: its CRC no longer matches
        (folder / "MKRobotPlant.fmu").write_bytes(bytes(damaged))
        subprocess.run(["mount", "-o", "remount,ro", str(folder)], check=True)
        proc = _cosim(*SHORT, "--out", str(tmp_path / "run"), env={**os.environ, "MK_COSIM_FMU_DIR": str(folder)})
        _one_line(proc, 2, "MKRobotPlant.fmu is damaged (bad CRC in ")  # was two lines: "rebuilding", then the error
        assert "and cannot be rebuilt: cannot write the FMU folder" in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ro"]


def test_a_figure_that_does_not_fit_on_the_disk_is_one_line(tmp_path: Path, fmus: dict[str, Path]) -> None:
    # the CSV and JSON of 0.5 s fit in 64 KiB, the 90 kB figure does not: all or nothing
    with _tmpfs(tmp_path / "small", "64k") as mnt:
        proc = _cosim("--stop-time", "0.5", "--out", str(mnt / "run"))
        _one_line(proc, 2, "run.png could not be drawn")
        assert "No space left on device" in proc.stderr
        assert list(mnt.iterdir()) == []


def test_a_backend_setting_does_not_stop_the_figure(tmp_path: Path, fmus: dict[str, Path]) -> None:
    out = tmp_path / "run"
    proc = _cosim("--stop-time", "0.5", "--out", str(out), env={**os.environ, "MPLBACKEND": "nonexistent"})
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    _complete(out, plot=True)
