"""Cost of one linear prediction (``cosim.predict``) of the double integrator per axis, in one run.

    python benchmarks/bench_predict.py [--repeat N] [--calls N]

Prints, side by side, the cost per point [µs] — what ``cosim sweep --predict`` would add to each
point — of the double integrator under the sampled PD law (the paper's gains, Ts = 10 ms, all
four noises on):

* ``build``: the model's records alone (``double_integrator_loop``: plant, controller, timing);
* ``periodic``: build and ``predict``, no delay;
* ``delay 0.4 Ts``: build and ``predict`` with a computation delay inside the period;
* ``delay 1.3 Ts``: beyond one period (one more input in the state);
* ``jitter, 3 delays``: the delay drawn from {0, 0.5, 1} Ts each period (a Markov jump linear system);
* ``jitter + forcing``: the same with a deterministic forcing of a cycle of 4 periods;
* ``tracking, Lissajous x``: ``double_integrator_tracking`` on the Lissajous figure's first axis
  (cos(πt/32): a cycle of 64 s, 6400 periods), its acceleration held from each sample;
* ``time-varying, 640 periods``: a 5-state, 2-input loop whose plant and gains vary over a cycle of
  640 periods (the shape of a loop linearised along a periodic reference), one mode and three delays.

The last three cost far more than a point; they run ``max(1, calls // 100)`` calls per repetition.

Each variant runs ``--calls`` calls per repetition, the variants interleaved, ``--repeat``
repetitions; the minimum is the stablest figure on a noisy machine.  The BLAS threads matter for
matrices this small: run with ``OPENBLAS_NUM_THREADS=1`` (a sweep's worker processes run one
point each) and without, and compare; the setting is printed.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable

import numpy as np

from cosim.predict import (
    Controller,
    Forcing,
    Plant,
    Timing,
    double_integrator,
    double_integrator_loop,
    double_integrator_tracking,
    pd_controller,
    predict,
)

K0, K1, TS = 10.0, 5.0, 0.01
NOISE = {"accel_noise": 1e-4, "position_noise": 1e-8, "rate_noise": 1e-6, "w_noise": 1e-4}


def forced() -> float:
    """The jittered loop with a forcing ``ë = w + r0``, ``ṙ0 = r1`` (a ramp inside each period), 4 periods."""
    plant = double_integrator(accel_noise=NOISE["accel_noise"], forcing=[1.0, 0.0], forcing_dynamics=[[0, 1], [0, 0]])
    controller = pd_controller(K0, K1, NOISE["position_noise"], NOISE["rate_noise"], NOISE["w_noise"])
    timing = Timing.delays(TS, [0.0, TS / 2, TS], [0.3, 0.5, 0.2])
    values = np.array([[0.1, 1.0], [-0.2, 0.0], [0.05, -0.5], [0.0, 0.3]])
    return predict(plant, controller, timing, Forcing(values)).rms([1.0, 0.0]).total


def time_varying(N: int, delays: list[float], probabilities: list[float]) -> Callable[[], float]:
    """A 5-state loop (two double integrators with drag, a coupled fifth state) varying over ``N`` periods."""
    A0 = np.array([[0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [0, 0, -0.1, 0, 0], [0, 0, 0, -0.1, 0], [0, 0, 0.1, -0.1, -0.5]])
    B0 = np.array([[0, 0], [0, 0], [1, 0], [0, 1], [0.1, 0.1]])
    K0 = np.array([[10, 0, 5, 0, 0], [0, 10, 0, 5, 0]])
    plants, controllers = [], []
    for k in range(N):
        phase = 2 * np.pi * k / N
        A = A0.astype(float)
        A[4, 0] = 0.1 * np.cos(phase)
        plants.append(Plant(A, B0, R1c=np.diag([0, 0, 1e-4, 1e-4, 0]), Q1=np.diag([1, 1, 0, 0, 0])))
        controllers.append(Controller(np.eye(5), -K0 * (1 + 0.1 * np.sin(phase)), R2=np.eye(5) * 1e-8))
    timing = Timing.delays(TS, delays, probabilities)
    return lambda: predict(plants, controllers, timing).rms(np.eye(5)[:2]).total


def tracking() -> float:
    """The Lissajous figure's first axis, cos(πt/32), its acceleration held from each sample: 6400 periods."""
    loop = double_integrator_tracking(K0, K1, TS, [(1.0, math.pi / 32, 0.0)], round(64 / TS), **NOISE)
    return predict(*loop).rms([1.0, 0.0]).total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--calls", type=int, default=200)
    args = parser.parse_args()

    def point(tau: float | list[float], probabilities: list[float] | None = None) -> Callable[[], float]:
        def call() -> float:
            loop = double_integrator_loop(K0, K1, TS, tau=tau, probabilities=probabilities, **NOISE)
            return predict(*loop).rms([1.0, 0.0]).total

        return call

    variants: dict[str, Callable[[], object]] = {
        "build": lambda: double_integrator_loop(K0, K1, TS, tau=0.004, **NOISE),
        "periodic": point(0.0),
        "delay 0.4 Ts": point(0.4 * TS),
        "delay 1.3 Ts": point(1.3 * TS),
        "jitter, 3 delays": point([0.0, TS / 2, TS], [0.3, 0.5, 0.2]),
        "jitter + forcing": forced,
        "tracking, Lissajous x": tracking,
        "time-varying, 640 periods": time_varying(640, [0.4 * TS], [1.0]),
        "the same, 3 delays": time_varying(640, [0.0, TS / 2, TS], [0.3, 0.5, 0.2]),
    }
    heavy = {"tracking, Lissajous x", "time-varying, 640 periods", "the same, 3 delays"}
    best = dict.fromkeys(variants, math.inf)
    for _ in range(args.repeat):
        for name, call in variants.items():
            calls = max(1, args.calls // 100) if name in heavy else args.calls
            t0 = time.perf_counter()
            for _ in range(calls):
                call()
            best[name] = min(best[name], (time.perf_counter() - t0) / calls)
    base = best["periodic"]
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    print(f"cost of one prediction: best of {args.repeat} interleaved runs of {args.calls} calls")
    print(f"OPENBLAS_NUM_THREADS={threads}, load average {os.getloadavg()[0]:.2f}")
    print(f"{'variant':26} {'us/point':>11} {'vs periodic':>11}")
    for name in variants:
        print(f"{name:26} {best[name] * 1e6:11.1f} {best[name] / base:11.2f}")


if __name__ == "__main__":
    main()
