"""Tier (c): a process that ran the FMUs exits cleanly — no heap corruption at exit.

PythonFMU's binary frees its interpreter state twice at process exit (an
``std::shared_ptr`` destroyed by an exit handler, then assigned to by the
library's ELF destructor): valgrind sees an invalid read through the FMU
binary on every run, and with some memory layouts the process aborted with
code 134 after a complete run.  ``cosim.fmu`` releases that state itself before
unloading the library; these tests hold it to that.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

VALGRIND = shutil.which("valgrind")
# A valgrind error report starts with one of these headlines (memcheck's "illegal access" kinds).
_ACCESS = re.compile(r"^==\d+== (Invalid (read|write|free)|Mismatched free|Source and destination overlap)")
_FMU_FRAME = re.compile(r"binaries/linux64/\w+\.so")


def _access_errors_through_fmus(log: str) -> list[str]:
    """Valgrind error reports of illegal memory access with a frame or block in an FMU binary."""
    reports, current = [], None
    for line in log.splitlines():
        if _ACCESS.match(line):
            current = [line]
            reports.append(current)
        elif current is not None:
            if re.match(r"^==\d+== ?$", line):  # a blank line ends the report
                current = None
            else:
                current.append(line)
    return ["\n".join(r) for r in reports if any(_FMU_FRAME.search(line) for line in r)]


def _env(tmp_path: Path) -> dict[str, str]:
    """The environment of a normal install: bytecode caches written and read (in a private folder)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(tmp_path / "pycache")
    return env


def test_the_parser_finds_an_access_error_in_an_fmu() -> None:
    # the report valgrind gave for the unfixed teardown (trimmed), and one of glibc's own
    log = """==5133== Invalid read of size 4
==5133==    at 0x10888865: finalizePythonInterpreter (in /tmp/mk-plant-uh_d5f78/binaries/linux64/MKRobotPlant.so)
==5133==    by 0x4001129: _dl_call_fini (dl-call_fini.c:43)
==5133==  Address 0xed479e8 is 8 bytes inside a block of size 128 free'd
==5133==
==5133== Invalid read of size 8
==5133==    at 0x4023C6C: strncmp (strcmp-sse2.S:160)
==5133==    by 0x4004BEE: is_dst (dl-load.c:216)
==5133==
"""
    found = _access_errors_through_fmus(log)
    assert len(found) == 1
    assert "finalizePythonInterpreter" in found[0]


@pytest.mark.valgrind
@pytest.mark.parametrize(
    "program",
    [
        ["-m", "cosim.cli", "run", "--stop-time", "0.1", "--no-plot", "--out", "{out}"],
        # a sweep worker: several runs in one process, two instances of one FMU alive at once
        [
            "-c",
            "from cosim.config import RunConfig; from cosim.experiment import run; from cosim.fmu import FmuInstance;"
            "from cosim.build import ensure_fmus; p = ensure_fmus()['plant'];"
            "a, b = FmuInstance(p, 'a'), FmuInstance(p, 'b'); a.close();"
            "[run(RunConfig(stop_time=0.1)) for _ in range(2)]; b.close()",
        ],
    ],
    ids=["cli", "in-process"],
)
def test_no_invalid_access_through_an_fmu_binary_under_valgrind(
    tmp_path: Path, fmus: dict[str, Path], program: list[str]
) -> None:
    assert VALGRIND is not None
    log = tmp_path / "valgrind.log"
    args = [a.replace("{out}", str(tmp_path / "run")) for a in program]
    env = _env(tmp_path) | {"PYTHONMALLOC": "malloc"}  # valgrind must see every allocation
    proc = subprocess.run(
        [VALGRIND, "--error-limit=no", f"--log-file={log}", sys.executable, *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    text = log.read_text()
    assert "ERROR SUMMARY" in text  # valgrind ran to the end
    assert _access_errors_through_fmus(text) == []


def test_many_short_runs_in_fresh_processes_all_exit_zero(tmp_path: Path, fmus: dict[str, Path]) -> None:
    # Which runs aborted depended on the memory layout, which the output path's length changes;
    # bytecode caches (written by the first run, read by the others) change it too.
    env = _env(tmp_path)

    def one(i: int) -> tuple[int, int, str]:
        out = tmp_path / "runs" / ("x" * (1 + 7 * i % 180)) / str(i)
        proc = subprocess.run(
            [sys.executable, "-m", "cosim.cli", "run", "--stop-time", "0.5", "--no-plot", "--out", str(out)],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        return i, proc.returncode, proc.stderr

    one(-1)  # writes the caches
    with ThreadPoolExecutor(max_workers=2) as pool:
        failed = [(i, code, err[-300:]) for i, code, err in pool.map(one, range(24)) if code != 0]
    assert failed == []
