"""Hostile tests of ``cosim predict``: what a user can give it must end in a result or one line.

Each test was seen failing before the fix it names (branch hostile11).
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time

import pytest

COSIM = [sys.executable, "-m", "cosim.cli", "predict"]


def _limit_memory() -> None:  # in the child: 1.5 GB of address space (the circle at Ts = dt = 1e-5 s needs > 5.7 GB)
    resource.setrlimit(resource.RLIMIT_AS, (1_500_000_000, 1_500_000_000))


def test_not_enough_memory_is_one_line_exit_2() -> None:
    done = subprocess.run(
        [*COSIM, "--dt", "1e-5", "--step", "controller=1e-5"],
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=_limit_memory,
    )
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    assert "memory" in done.stderr
    assert done.stdout == ""


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_during_the_prediction_stops_it(signum: int) -> None:
    # jitter on the Lissajous figure at Ts = 10 ms: some seconds of prediction (3.9 s measured on 2 cores)
    child = subprocess.Popen(
        [*COSIM, "--trajectory", "lissajous", "--step", "controller=0.01", "--set", "controller.jitter=0.005"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    time.sleep(1.5)  # past the imports (the handlers are installed within some 50 ms) and into the prediction
    child.send_signal(signum)
    out, err = child.communicate(timeout=120)
    assert child.returncode == 128 + signum, (out, err)
    assert out == ""
    assert "Traceback" not in err
    assert err.count("\n") == 1, err
    assert "interrupted" in err


@pytest.mark.parametrize("gain", ["1e300", "1e8"])
def test_gains_too_stiff_for_the_nominal_motion_are_one_line(gain: str) -> None:
    # 1e300: DOP853 gave up with a traceback (exit 1); 1e8: it ran for minutes (10+ min seen) and grew to 3 GB
    sets = [arg for name in ("K0_1", "K0_2", "K1_1", "K1_2") for arg in ("--set", f"controller.{name}={gain}")]
    done = subprocess.run([*COSIM, *sets], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    assert "Warning" not in done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    assert "nominal motion" in done.stderr


def test_the_saturation_warning_gives_the_number_that_exceeds_u_max() -> None:
    # a 2-bit DAC: the mean torque 0.189 N.m is below u_max = 1.5; its noise (3 sigma) is what reaches u_max.
    # The warning said "commands 0.189 N.m, beyond u_max = 1.5 N.m".
    done = subprocess.run([*COSIM, "--set", "controller.dac_bits=2"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    line = done.stderr.strip()
    assert "saturate" in line
    assert "0.189 N.m, beyond" not in line, line
    assert "3 sigma" in line, line
