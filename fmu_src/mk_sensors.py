"""What the onboard computer sees and writes: encoders, odometry (11), velocity estimates, the DAC.

Plain functions on floats, standard library only.

* Encoders: an incremental encoder with ``counts`` per wheel revolution reports
  ``floor(phi / q)·q`` with ``q = 2π / counts`` (the count since start; within
  one count of the true angle).  ``counts = 0`` is an ideal encoder.
* Odometry (11): between two samples the wheels turn by Δφ1, Δφ2 relative to the
  body and the body by Δα; the axle centre travels ``Δs = R/2·(Δφ1 + Δφ2) + R·Δα``
  (the paper's ``η1 + η2 + R·α̇``; Δα = 0 when the plant gives α̇ = 0, as the
  simplified model does; the controller integrates its input ``alpha_dot`` by the
  trapezoidal rule between samples) and the heading, from the encoders directly, is
  ``θ = θ0 + R/(2d)·(φ2 - φ1)``.  The position is integrated with the
  **midpoint-heading rule** ``x += Δs·cos((θ_prev + θ)/2)`` (likewise y), which
  is second order in the sample period for smooth motion (tested).
* Wheel-rate estimates from the quantised angles:
  ``backward`` — ``(φ_k - φ_{k-1}) / (t_k - t_{k-1})``;
  ``least_squares`` — the slope of the least-squares line through the last
  ``window`` samples (Brown, Schneider & Mulligan, "Analysis of algorithms for
  velocity estimation from discrete position versus time data", IEEE Trans.
  Industrial Electronics 39(1), 1992): it averages the quantisation noise over
  the window at the price of a lag of about (window - 1)/2 samples.
* Rate gyro on the body (``body_rate = gyro``): a reading of the body rate is
  ``round((dα/dt + bias + n_k) / lsb)·lsb`` with n_k white Gaussian of standard
  deviation ``noise`` (one draw per reading; ``lsb = 0``: no rounding).  Its
  bias integrates into the odometry's body term R·Δα: the travel estimate
  drifts by R·bias per second.
* DAC: ``bits`` (>= 2) over ±u_max, symmetric levels ``k·LSB`` for
  ``|k| <= 2^(bits-1) - 1`` with ``LSB = u_max / (2^(bits-1) - 1)`` (sign and
  magnitude: zero and both full scales are levels), rounded to the nearest level
  after the saturation at ±u_max.  ``bits = 0`` is an ideal DAC.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import NamedTuple

from .mk_variables import FEEDBACK, JITTER_DISTRIBUTIONS, VELOCITY_ESTIMATORS  # the choices' codes

__all__ = [
    "FEEDBACK",
    "JITTER_DISTRIBUTIONS",
    "VELOCITY_ESTIMATORS",
    "OdometryState",
    "dac",
    "encoder_angle",
    "gyro_rate",
    "odometry_start",
    "odometry_update",
    "wheel_rate",
]


def encoder_angle(phi: float, counts: int) -> float:
    """The angle [rad] an encoder with ``counts`` per revolution reports for the true ``phi``."""
    if counts == 0:
        return phi
    q = 2.0 * math.pi / counts
    return math.floor(phi / q) * q


def gyro_rate(rate: float, bias: float, noise: float, lsb: float) -> float:
    """The reading [rad/s] of a rate gyro for the true ``rate``, with ``bias`` and the noise draw ``noise``."""
    reading = rate + bias + noise
    if math.isinf(reading):  # a sum past the largest float: the reading saturates there, never inf
        reading = math.copysign(sys.float_info.max, reading)
    steps = reading / lsb if lsb != 0.0 else math.inf
    if not math.isfinite(steps):  # no rounding; or a resolution too fine for any float: the reading is its own
        return reading
    level = float(round(steps))
    while not math.isfinite(level * lsb):  # the nearest level is beyond the largest float: the next toward 0
        level = level - math.copysign(1.0, level) if abs(level) < 2.0**53 else math.nextafter(level, 0.0)
    return level * lsb


def dac(u: float, u_max: float, bits: int) -> float:
    """Torque [N·m] a ``bits``-bit DAC over ±``u_max`` produces for the (clipped) command ``u``."""
    u = min(max(u, -u_max), u_max)
    if bits == 0:
        return u
    top = 2 ** (bits - 1) - 1
    lsb = u_max / top
    return min(max(round(u / lsb), -top), top) * lsb


class OdometryState(NamedTuple):
    """Pose estimate [m, m, rad] and the encoder angles [rad] it was computed from."""

    x: float
    y: float
    theta: float
    phi1: float
    phi2: float


def odometry_start(x0: float, y0: float, theta0: float, phi1: float, phi2: float) -> OdometryState:
    """The estimate at the first sample: the given pose, the encoders' first reading as reference."""
    return OdometryState(x0, y0, theta0, phi1, phi2)


def odometry_update(
    s: OdometryState,
    phi1: float,
    phi2: float,
    R: float,
    d: float,
    theta0: float,
    phi0: tuple[float, float],
    dalpha: float = 0.0,
) -> OdometryState:
    """Advance the estimate to new encoder angles with formula (11) and the midpoint-heading rule.

    ``dalpha`` [rad]: the body's turn since the latest sample (its term ``R·dalpha`` of the travel).
    """
    ds = 0.5 * R * ((phi1 - s.phi1) + (phi2 - s.phi2))
    if dalpha != 0.0:  # exactly the simplified odometry without it
        ds += R * dalpha
    theta = theta0 + R / (2.0 * d) * ((phi2 - phi0[1]) - (phi1 - phi0[0]))
    mid = 0.5 * (s.theta + theta)
    return OdometryState(s.x + ds * math.cos(mid), s.y + ds * math.sin(mid), theta, phi1, phi2)


def wheel_rate(times: Sequence[float], angles: Sequence[float], estimator: int) -> float:
    """Estimated wheel rate [rad/s] from the latest samples (oldest first); 0 with one sample."""
    n = len(times)
    if n < 2:
        return 0.0
    if estimator == VELOCITY_ESTIMATORS["backward"]:
        return (angles[-1] - angles[-2]) / (times[-1] - times[-2])
    t_mean = sum(times) / n
    a_mean = sum(angles) / n
    num = sum((t - t_mean) * (a - a_mean) for t, a in zip(times, angles, strict=True))
    den = sum((t - t_mean) ** 2 for t in times)
    return num / den
