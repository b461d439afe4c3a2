"""Analytic prediction of a sampled loop's stationary error, beside the simulation (issue 11).

:mod:`cosim.predict.linear` is the engine: a continuous linear plant with held input, a discrete
linear controller, a computation delay and a jittered timing (a discrete distribution, i.i.d. per
period), sampled exactly (Van Loan's integrals) and solved for the stationary second moment (the
coupled Lyapunov equations of a Markov jump linear system), as Lund University's Jitterbug does.
It gives the time-averaged cost, the RMS of any output with the intersample behaviour included,
split into the part a known periodic forcing drives and the part noise drives, and mean-square
stability with its spectral radius.  A loop may also be periodic in samples (a cycle of plants and
controllers: a linear time-varying loop along a periodic reference).  Its first model is the double
integrator per axis under the sampled PD law (:func:`double_integrator_loop`), following a reference
made of harmonics whose acceleration changes inside a period (:func:`double_integrator_tracking`);
:meth:`Timing.sampling_jitter` turns the controller FMU's delay and jitter into the timing.

    from cosim.predict import double_integrator_loop, predict
    prediction = predict(*double_integrator_loop(K0=10.0, K1=5.0, Ts=0.01, tau=0.004, accel_noise=1e-4))
    prediction.rms([1.0, 0.0])   # RMS of the error e [m]: total, deterministic, stochastic
"""

from __future__ import annotations

from .linear import (
    Controller,
    Forcing,
    Plant,
    Prediction,
    RmsParts,
    SampledPiece,
    Timing,
    TimingMode,
    double_integrator,
    double_integrator_loop,
    double_integrator_tracking,
    pd_controller,
    predict,
    sample_piece,
    van_loan,
)

__all__ = [
    "Controller",
    "Forcing",
    "Plant",
    "Prediction",
    "RmsParts",
    "SampledPiece",
    "Timing",
    "TimingMode",
    "double_integrator",
    "double_integrator_loop",
    "double_integrator_tracking",
    "pd_controller",
    "predict",
    "sample_piece",
    "van_loan",
]
