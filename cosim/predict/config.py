"""From a run's configuration to the linear prediction of its loop: ``cosim predict`` and ``cosim sweep --predict``.

:func:`loop_of` turns a :class:`cosim.config.RunConfig` of the MK system into the
:class:`cosim.predict.robot.Loop` it describes, after the checks ``cosim run`` makes (the same
one-line :class:`cosim.errors.ConfigError`: the configuration's, then the FMUs' own, through
``fmu_src.mk_settings`` as the FMUs call it).  What the linear model does not describe is a
:class:`NotModelled` error naming the setting (a ConfigError too: bad input for a prediction).
:func:`predict_config` runs the prediction; :func:`prediction_metrics` gives its numbers by name.
"""

from __future__ import annotations

import math

from fmu_src import mk_model
from fmu_src.mk_variables import ARITHMETIC, BODY_RATE, FEEDBACK, JITTER_DISTRIBUTIONS, MODELS, VELOCITY_ESTIMATORS

from ..config import RunConfig
from ..errors import ConfigError
from ..mk_system import MK, check_fmu_settings, trajectory_name
from . import robot

__all__ = ["PREDICTION_NAMES", "NotModelled", "default_window", "loop_of", "predict_config", "prediction_metrics"]

#: The numbers of :func:`prediction_metrics`, in order (a sweep's columns are ``predicted.<name>``).
PREDICTION_NAMES = (
    "error_rms",
    "error_rms_deterministic",
    "error_rms_stochastic",
    "spectral_radius",
    "spectral_radius_per_sample",
    "stable",
    "torque_max",
    "saturates",
    "rate_error_rms",
)


class NotModelled(ConfigError):
    """A setting the linear prediction does not describe (one line naming it)."""


def _not_modelled(instance: str, name: str, value: object, why: str) -> NotModelled:
    return NotModelled(
        f"{instance}.{name} = {value!r} is not modelled by the linear prediction: {why}",
        instance=instance,
        parameter=name,
        value=value,
        reason=why,
    )


def default_window(config: RunConfig) -> tuple[float, float]:
    """The window of the prediction when none is given: the reference's second period ([8, 16) s, [64, 128) s)."""
    ref = robot.REFERENCES[trajectory_name(config.values())]
    return ref.period, 2.0 * ref.period


def loop_of(config: RunConfig, window: tuple[float, float] | None = None) -> robot.Loop:
    """The linear loop of ``config`` (MK system), over ``window`` [s] (default :func:`default_window`).

    Raises :class:`cosim.errors.ConfigError` for what ``cosim run`` refuses, :class:`NotModelled`
    for what the prediction does not describe: the full plant, jitter with odometry or a DAC (or
    with a delay: jitter + delay must stay within Ts), another arithmetic than
    float64, a gyro with bias, noise or resolution, a plant step
    other than the base step, a DAC with odometry; a window outside the run or the periodic reference.
    """
    if config.system is not MK:
        raise ConfigError("the linear prediction describes the MK system only", parameter="system")
    values = config.values()
    check_fmu_settings(config)
    p, c = values["plant"], values["controller"]
    if p["model"] != MODELS["simplified"]:
        raise _not_modelled("plant", "model", "full", "it linearises the simplified plant (3)-(4)")
    jittered = c["jitter"] != 0.0
    if jittered and c["feedback"] == FEEDBACK["odometry"]:
        raise _not_modelled("controller", "jitter", c["jitter"], "jitter is predicted with true-state feedback only")
    if jittered and c["dac_bits"]:
        raise _not_modelled("controller", "jitter", c["jitter"], "jitter is predicted without a DAC only")
    if c["arithmetic"] != ARITHMETIC["float64"]:
        kind = next(k for k, v in ARITHMETIC.items() if v == c["arithmetic"])
        raise _not_modelled("controller", "arithmetic", kind, "the law is linearised in float64")
    odometry = c["feedback"] == FEEDBACK["odometry"]
    if odometry and c["body_rate"] == BODY_RATE["gyro"]:
        for name in ("gyro_bias", "gyro_noise", "gyro_lsb"):
            if c[name] != 0.0:
                raise _not_modelled("controller", name, c[name], "the body rate of the simplified plant is 0")
    if odometry and c["dac_bits"]:
        raise _not_modelled("controller", "dac_bits", c["dac_bits"], "a DAC with odometry feedback is not modelled yet")
    if config.step_counts["plant"] != 1:
        step = config.step_counts["plant"] * config.dt
        raise NotModelled(
            f"plant step {step!r} s is not modelled by the linear prediction: "
            f"the plant steps every dt = {config.dt!r} s",
            instance="plant",
            parameter="step",
            value=step,
        )
    ref = robot.REFERENCES[trajectory_name(values)]
    start, stop = window if window is not None else default_window(config)
    end = min(ref.end, config.resolved_stop_time)
    if window is None and not stop <= end:  # the user gave no window: say which one was meant, and what to do
        raise ConfigError(
            f"the default window {start!r}:{stop!r} (the {ref.name}'s second period) does not fit in the run, "
            f"which stops at {config.resolved_stop_time:g} s: give --window START:STOP with STOP <= {end!r} s",
            parameter="window",
            value=(start, stop),
        )
    if not (math.isfinite(start) and math.isfinite(stop) and 0.0 <= start < stop <= end):
        raise ConfigError(
            f"window {start!r}:{stop!r} is not allowed: the prediction needs 0 <= START < STOP <= {end!r} s "
            f"(the {ref.name} is periodic until {ref.end:g} s; the run stops at {config.resolved_stop_time:g} s)",
            parameter="window",
            value=(start, stop),
        )
    Ts = float(c["Ts"])
    periods = ref.period / Ts
    if abs(periods - round(periods)) > 1e-9 * periods:
        raise _not_modelled("controller", "Ts", Ts, f"it must divide the reference's period, {ref.period:g} s")
    delay = Ts if config.exchange == "jacobi" else float(c["delay"])  # Jacobi: one sample late (tested equal)
    try:
        return robot.Loop(
            Ts=Ts,
            delay=delay,
            trajectory=ref.name,
            plant=mk_model.Robot(**{n: float(p[n]) for n in mk_model.Robot._fields}),
            model=mk_model.Robot(**{n: float(c[n]) for n in mk_model.Robot._fields}),
            gains=mk_model.Controller(**{n: float(c[n]) for n in mk_model.Controller._fields}),
            u_max=min(float(p["u_max"]), float(c["u_max"])),
            dt=config.dt,
            window=(start, stop),
            dac_bits=int(c["dac_bits"]),
            feedback="odometry" if odometry else "ideal",
            encoder_counts=int(c["encoder_counts"]) if odometry else 0,
            velocity_estimator=next(k for k, v in VELOCITY_ESTIMATORS.items() if v == c["velocity_estimator"]),
            velocity_window=int(c["velocity_window"]),
            jitter=float(c["jitter"]),
            jitter_distribution=next(k for k, v in JITTER_DISTRIBUTIONS.items() if v == c["jitter_distribution"]),
        )
    except ValueError as err:
        raise NotModelled(f"{err}", reason=str(err)) from None


def predict_config(config: RunConfig, window: tuple[float, float] | None = None) -> robot.Prediction:
    """The prediction for ``config`` over ``window`` (:func:`loop_of`); its ValueErrors as one-line ConfigErrors."""
    loop = loop_of(config, window)
    try:
        return robot.predict(loop)
    except ValueError as err:
        raise NotModelled(f"{err}", reason=str(err)) from None


def prediction_metrics(prediction: robot.Prediction) -> dict[str, float | bool | None]:
    """The numbers of ``prediction`` by :data:`PREDICTION_NAMES` (a non-finite number as None)."""
    out: dict[str, float | bool | None] = {}
    for name in PREDICTION_NAMES:
        value = getattr(prediction, name)
        if name in ("stable", "saturates"):
            out[name] = bool(value)
        else:
            out[name] = float(value) if math.isfinite(value) else None
    return out
