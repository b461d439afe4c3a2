"""Random draws over parameters, and global sensitivity analysis (Sobol', Morris) of a metric.

Three pieces, used in this order by ``cosim sweep``:

- :func:`parse_draw`: ``"uniform(-10%,10%)"`` for ``plant.mc`` becomes a :class:`Draw`,
  a distribution over one Real parameter.
- :func:`design`: the points of a study, one row per point and one column per draw:
  ``random`` (Monte Carlo), ``sobol`` (Saltelli's scheme on a scrambled Sobol' sequence)
  or ``morris`` (elementary-effect trajectories).
- :func:`indices`: SALib's analysis of one metric over those points: Sobol' ``S1``/``ST``
  or Morris ``mu_star``/``sigma``, with confidence intervals, as plain JSON-ready data.

Reproducibility
---------------
A design depends only on the draws, the method, ``samples`` and ``seed``: the same
arguments give a bit-identical array in every run.  The unit sample comes from
:func:`numpy.random.default_rng` (``random``; its PCG64 stream and its conversion to
``[0, 1)`` are specified bit for bit on every platform) or from SALib and SciPy
(``sobol``: SciPy's scrambled ``qmc.Sobol``; ``morris``: SALib's trajectories on a numpy
generator); those two depend on the SALib and SciPy versions.  The unit sample is mapped
to each distribution by its inverse CDF written here in plain Python floats (never numpy's
vectorised ``log``/``exp``, whose SIMD variants differ between CPUs): uniform draws are
pure IEEE arithmetic, identical everywhere; normal and log-normal draws also call the C
library's ``log``/``exp``/``erfc`` through :mod:`math`, identical on machines with the
same C library (elsewhere they may differ in the last bit).

SALib is an optional extra (``pip install 'mk-cosim[sensitivity]'``), imported only by
``sobol`` and ``morris``; ``random`` needs numpy only.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np

from cosim.errors import ConfigError

if TYPE_CHECKING:
    from fmu_src.mk_variables import Variable

__all__ = ["KINDS", "METHODS", "Draw", "design", "indices", "parse_draw", "points"]

#: The distributions, with their arguments as the text forms name them.
KINDS = {"uniform": ("LOW", "HIGH"), "normal": ("MEAN", "SD"), "lognormal": ("MEDIAN", "SIGMA")}
#: The designs: Monte Carlo draws, Saltelli/Sobol' for Sobol' indices, Morris trajectories.
METHODS = ("random", "sobol", "morris")

#: The quantiles :meth:`Draw.bounds` gives for an end that no bound closes (normal, log-normal).
TAIL = 0.001
#: Morris grid levels (SALib's default; even, as SALib requires).
MORRIS_LEVELS = 4
#: Bootstrap resamples and level of the confidence intervals of the indices (SALib's defaults).
NUM_RESAMPLES = 100
CONF_LEVEL = 0.95

_ALLOWED = (
    "allowed: uniform(LOW,HIGH), normal(MEAN,SD), lognormal(MEDIAN,SIGMA), each optionally with bounds ...,LOW,HIGH),"
    " numbers or N% of the nominal value, or ±N% for uniform(-N%,N%)"
)
_SALIB = "needs SALib: pip install 'mk-cosim[sensitivity]'"
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_FORM = re.compile(r"(?P<kind>[A-Za-z_][A-Za-z0-9_-]*)\s*\((?P<args>.*)\)")
_SHORTHAND = re.compile(r"(?:±|\+-|\+/-)\s*(?P<arg>.*)")
# The smallest and largest unit values mapped: a unit value of exactly 0 (possible from
# rng.random() and from a scrambled Sobol' sequence) would be an infinite normal draw.
_U_MIN = 2.0**-53
_U_MAX = 1.0 - 2.0**-53


# -- the distributions -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Draw:
    """A distribution over one Real parameter, as :func:`parse_draw` reads it.

    ``kind`` is ``"uniform"`` (``low``, ``high``), ``"normal"`` (``mean``, ``sd``) or
    ``"lognormal"`` (``median``, ``sigma``: ``log(X)`` is normal with mean ``log(median)``
    and standard deviation ``sigma``).  For normal and log-normal, ``low``/``high`` are
    optional truncation bounds (``None``: that end is open): the draw is the distribution
    conditioned on ``low <= X <= high``.  Values are in the parameter's unit.
    ``text`` and ``nominal`` are what the distribution was read from.
    """

    name: str
    kind: str
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    sd: float | None = None
    median: float | None = None
    sigma: float | None = None
    text: str = ""
    nominal: float | None = None

    def __post_init__(self) -> None:
        problem = _problem(self)
        if problem is not None:
            _fail(self.name, self.text or self.kind, problem)

    @property
    def truncated(self) -> bool:
        """Whether a bound cuts a normal or log-normal distribution (uniform: False)."""
        return self.kind != "uniform" and (self.low is not None or self.high is not None)

    def bounds(self) -> tuple[float, float]:
        """The range the draws cover, ``(low, high)`` in the parameter's unit.

        The bounds themselves where given (uniform, truncated ends); an open end of a
        normal or log-normal is its 0.1 % (low) or 99.9 % (high) quantile (:data:`TAIL`),
        of the distribution as truncated at its other end.  Morris designs span these;
        random and Sobol' draws may fall beyond an open end's quantile.
        """
        low = self.low if self.low is not None else self.ppf(TAIL)
        high = self.high if self.high is not None else self.ppf(1.0 - TAIL)
        return low, high

    def support(self) -> tuple[float, float]:
        """Where draws can fall: the bounds, else ``-inf``/``inf`` (normal) or ``0`` (log-normal, excluded)."""
        open_low = 0.0 if self.kind == "lognormal" else -math.inf
        return (open_low if self.low is None else self.low), (math.inf if self.high is None else self.high)

    def ppf(self, u: float) -> float:
        """The quantile at ``u`` in (0, 1) (the inverse CDF; ``u`` clipped to [2^-53, 1 - 2^-53])."""
        u = min(max(u, _U_MIN), _U_MAX)
        if self.kind == "uniform":
            assert self.low is not None
            assert self.high is not None
            span = self.high - self.low
            if math.isinf(span):  # wider than the float range: the same line, without the span itself
                return min((1.0 - u) * self.low + u * self.high, self.high)
            return min(self.low + u * span, self.high)
        centre, scale, to_x = self._standard()
        a, b = self._standard_bounds()
        z = _truncated_normal_ppf(u, a, b) if self.truncated else _normal_ppf(u)
        x = to_x(centre, scale, z)
        if self.low is not None:
            x = max(x, self.low)
        if self.high is not None:
            x = min(x, self.high)
        return x

    def describe(self) -> str:
        """One line: ``"plant.mc ~ uniform(6.3, 7.7) (from '±10%', nominal 7)"``."""
        if self.kind == "uniform":
            body = f"uniform({self.low:.6g}, {self.high:.6g})"
        else:
            first, second = ("mean", "sd") if self.kind == "normal" else ("median", "sigma")
            body = f"{self.kind}({first} {getattr(self, first):.6g}, {second} {getattr(self, second):.6g})"
            if self.truncated:
                low = "-inf" if self.low is None else f"{self.low:.6g}"
                high = "inf" if self.high is None else f"{self.high:.6g}"
                body += f" within [{low}, {high}]"
        origin = ""
        if self.text:
            origin = f" (from {self.text!r}" + ("" if self.nominal is None else f", nominal {self.nominal:.6g}") + ")"
        return f"{self.name} ~ {body}{origin}"

    def _standard(self) -> tuple[float, float, Callable[[float, float, float], float]]:
        if self.kind == "normal":
            assert self.mean is not None
            assert self.sd is not None
            return self.mean, self.sd, _from_normal
        assert self.median is not None
        assert self.sigma is not None
        return self.median, self.sigma, _from_lognormal

    def _standard_bounds(self) -> tuple[float, float]:
        """The bounds on the standard normal variable ``z`` (``-inf``/``inf`` where open)."""
        if self.kind == "normal":
            assert self.mean is not None
            assert self.sd is not None
            a = -math.inf if self.low is None else (self.low - self.mean) / self.sd
            b = math.inf if self.high is None else (self.high - self.mean) / self.sd
            return a, b
        assert self.median is not None
        assert self.sigma is not None
        a = -math.inf if not self.low else math.log(self.low / self.median) / self.sigma
        b = math.inf if self.high is None else math.log(self.high / self.median) / self.sigma
        return a, b


def _from_normal(mean: float, sd: float, z: float) -> float:
    return mean + sd * z


def _from_lognormal(median: float, sigma: float, z: float) -> float:
    try:
        return median * math.exp(sigma * z)
    except OverflowError:  # beyond the float range: inf, which _checked refuses for a parameter
        return math.inf


def _problem(d: Draw) -> str | None:
    """What is wrong with the fields of ``d`` (the reason, without the name), or None."""
    if d.kind not in KINDS:
        return f"unknown distribution {d.kind!r}"
    numbers = {"low": d.low, "high": d.high, "mean": d.mean, "sd": d.sd, "median": d.median, "sigma": d.sigma}
    for field, value in numbers.items():
        if value is not None and not math.isfinite(value):
            return f"{field} = {value!r} is not a finite number"
    needed = {"uniform": ("low", "high"), "normal": ("mean", "sd"), "lognormal": ("median", "sigma")}[d.kind]
    for field in numbers:
        given = numbers[field] is not None
        if field in needed and not given:
            return f"a {d.kind} distribution needs {field}"
        if field not in needed and field not in ("low", "high") and given:
            return f"a {d.kind} distribution has no {field}"
    if d.low is not None and d.high is not None and not d.low < d.high:
        return f"LOW = {d.low:.6g} must be below HIGH = {d.high:.6g}"
    if d.kind == "normal" and not d.sd > 0.0:  # type: ignore[operator]
        return f"SD = {d.sd:.6g} must be > 0"
    if d.kind == "lognormal":
        if not d.median > 0.0:  # type: ignore[operator]
            return f"MEDIAN = {d.median:.6g} must be > 0"
        if not d.sigma > 0.0:  # type: ignore[operator]
            return f"SIGMA = {d.sigma:.6g} must be > 0"
        if d.low is not None and d.low < 0.0:
            return f"LOW = {d.low:.6g} must be >= 0 (a log-normal draw is > 0)"
        if d.high is not None and not d.high > 0.0:
            return f"HIGH = {d.high:.6g} must be > 0 (a log-normal draw is > 0)"
    if d.truncated:
        a, b = d._standard_bounds()
        if _mass(a, b) < 1e-300:
            return (
                f"the bounds {d.low}..{d.high} hold no probability to draw from"
                " (they lie more than 37 standard deviations from the centre)"
            )
    return None


def parse_draw(name: str, text: str, nominal: float, *, variable: Variable | None = None) -> Draw:
    """The distribution over parameter ``name`` that ``text`` describes.

    Parameters
    ----------
    name : str
        The parameter, ``"plant.mc"``.
    text : str
        ``uniform(LOW,HIGH)``, ``normal(MEAN,SD)`` or ``lognormal(MEDIAN,SIGMA)`` (``SIGMA``:
        the standard deviation of the log), each with optional truncation bounds
        ``normal(MEAN,SD,LOW,HIGH)``; or ``±N%`` (also ``+-N%``) for ``uniform(-N%,N%)``,
        and ``±X`` for ``uniform(nominal-X,nominal+X)``.  Each argument is a number in the
        parameter's unit or a percentage of the nominal value: a location (``LOW``,
        ``HIGH``, ``MEAN``, ``MEDIAN``) of ``p%`` is ``nominal + |nominal|·p/100``
        (``uniform(-10%,10%)`` is nominal·(1 ± 0.1) for a positive nominal, and the same
        interval around a negative one); ``SD`` of ``p%`` is ``|nominal|·p/100``;
        ``SIGMA`` of ``p%`` is ``p/100`` (for small sigma, a spread of about p % of the median).
    nominal : float
        The parameter's nominal value, in its unit (used by the ``%`` forms only).
    variable : fmu_src.mk_variables.Variable, optional
        The parameter's declaration: if given, a draw that is not over a Real parameter, or
        that can fall outside its declared limits (``minimum``, ``exclusive_minimum``,
        ``maximum``), is refused; an open normal tail counts (a normal over a mass can draw
        a negative one: give bounds, or use lognormal).

    Returns
    -------
    Draw

    Raises
    ------
    ConfigError
        One line that names the parameter, shows ``text`` and says what is allowed.
    """
    stripped = text.strip()
    shorthand = _SHORTHAND.fullmatch(stripped)
    if shorthand is not None:
        arg = shorthand.group("arg").strip()
        if not arg.endswith("%"):  # ±X: uniform(nominal - X, nominal + X)
            half = _number(name, text, arg, "X")
            if not half > 0.0:
                _fail(name, text, f"±{arg} must be > 0")
            return _checked(Draw(name, "uniform", nominal - half, nominal + half, text=text, nominal=nominal), variable)
        kind, args = "uniform", [f"-{arg}", arg]
    else:
        form = _FORM.fullmatch(stripped)
        if form is None:
            _fail(name, text, "it is not of the form KIND(ARGUMENTS) or ±N%")
        kind = form.group("kind")
        if kind not in KINDS:
            _fail(name, text, f"unknown distribution {kind!r}")
        args = [a.strip() for a in form.group("args").split(",")]
    first_name, second_name = KINDS[kind]
    labels = [first_name, second_name, "LOW", "HIGH"] if kind != "uniform" else [first_name, second_name]
    if len(args) not in (2, len(labels)):
        wanted = f"{kind}({','.join(labels[:2])})" + (f" or {kind}({','.join(labels)})" if kind != "uniform" else "")
        _fail(name, text, f"{kind} takes 2{' or 4' if kind != 'uniform' else ''} arguments, not {len(args)}: {wanted}")
    values = [_argument(name, text, label, arg, nominal) for label, arg in zip(labels[: len(args)], args, strict=True)]
    if kind == "uniform":
        draw = Draw(name, kind, low=values[0], high=values[1], text=text, nominal=nominal)
    else:
        low: float | None = values[2] if len(values) == 4 else None
        high: float | None = values[3] if len(values) == 4 else None
        if kind == "normal":
            draw = Draw(name, kind, mean=values[0], sd=values[1], low=low, high=high, text=text, nominal=nominal)
        else:
            draw = Draw(name, kind, median=values[0], sigma=values[1], low=low, high=high, text=text, nominal=nominal)
    return _checked(draw, variable)


def _argument(name: str, text: str, label: str, arg: str, nominal: float) -> float:
    """One argument: a number, or a percentage of the nominal (a location, a scale, or a log's sigma)."""
    if not arg.endswith("%"):
        return _number(name, text, arg, label)
    p = _number(name, text, arg[:-1].strip(), label) / 100.0
    if label == "SIGMA":
        return p
    if not math.isfinite(nominal):
        _fail(name, text, f"{label} = {arg} is relative to the nominal value {nominal!r}, which is not finite")
    if nominal == 0.0:
        _fail(name, text, f"{label} = {arg} is relative to the nominal value, which is 0: give a number")
    return abs(nominal) * p if label == "SD" else nominal + abs(nominal) * p


def _number(name: str, text: str, arg: str, label: str) -> float:
    if _NUMBER.fullmatch(arg) is None:
        special = arg.strip("+-").lower() in ("nan", "inf", "infinity")
        _fail(name, text, f"{label} = {arg!r} is not a {'finite ' if special else ''}number")
    value = float(arg)
    if not math.isfinite(value):  # 1e999
        _fail(name, text, f"{label} = {arg!r} is not a finite number")
    return value


def _checked(draw: Draw, variable: Variable | None) -> Draw:
    """``draw``, if it stays within the declared limits of ``variable`` (when given)."""
    if variable is None:
        return draw
    text = draw.text or draw.kind
    if variable.type != "Real" or variable.choices is not None or variable.causality != "parameter":
        _fail(
            draw.name,
            text,
            f"only a Real parameter can be drawn; {variable.name} is a {variable.type} {variable.causality}",
            forms=False,
        )
    low, high = draw.support()
    rule = variable.rule
    if variable.minimum is not None:
        closed = not (draw.kind == "lognormal" and not draw.low)  # a log-normal never draws 0 itself
        minimum = variable.minimum
        below = low < minimum or (variable.exclusive_minimum and closed and low == minimum)
        if below:
            edge = "-inf" if low == -math.inf else f"{low:.6g}"
            allowed = rule or f"it must be {'>' if variable.exclusive_minimum else '>='} {minimum:g}"
            hint = "; give bounds, e.g. normal(MEAN,SD,LOW,HIGH), or use lognormal" if low == -math.inf else ""
            _fail(draw.name, text, f"it can draw values down to {edge}, and {allowed}{hint}", forms=False)
    if variable.maximum is not None and high > variable.maximum:
        edge = "inf" if high == math.inf else f"{high:.6g}"
        allowed = rule or f"it must be <= {variable.maximum:g}"
        _fail(
            draw.name, text, f"it can draw values up to {edge}, and {allowed}; give bounds ...,LOW,HIGH)", forms=False
        )
    # in floating point: the extreme draws (u clipped to [2^-53, 1 - 2^-53]) must be finite, and a log-normal's
    # exp must not underflow to a value the limits exclude (0 for a mass)
    lowest, highest = draw.ppf(0.0), draw.ppf(1.0)
    minimum = -math.inf if variable.minimum is None else variable.minimum
    too_low = lowest < minimum or (variable.exclusive_minimum and lowest == minimum)
    if not (math.isfinite(lowest) and math.isfinite(highest)) or too_low:
        allowed = rule if rule is not None and (too_low or "finite" in rule) else "it must be finite"
        _fail(
            draw.name,
            text,
            f"in floating point its draws reach {lowest:.6g} .. {highest:.6g}, and {allowed}; give a smaller "
            "spread or bounds ...,LOW,HIGH)",
            forms=False,
        )
    return draw


def _fail(name: str, text: str, reason: str, *, forms: bool = True) -> NoReturn:
    """Raise the one-line ConfigError on ``text`` for ``name`` (``forms``: end with the forms allowed)."""
    instance, _, parameter = name.rpartition(".")
    raise ConfigError(
        f"{name} = {text!r} is not allowed: {reason}" + (f"; {_ALLOWED}" if forms else ""),
        instance=instance or None,
        parameter=parameter,
        value=text,
        reason=reason,
    )


# -- the standard normal, in plain floats ------------------------------------------------------------


def _normal_cdf(z: float) -> float:
    """Φ(z), accurate in relative terms in the lower tail (erfc)."""
    return 0.5 * math.erfc(-z / math.sqrt(2.0))


def _mass(a: float, b: float) -> float:
    """Φ(b) - Φ(a) for a < b, from the tail that keeps the digits."""
    if a > 0.0:  # both in the upper tail: Φ(b) - Φ(a) = Φ(-a) - Φ(-b)
        return _normal_cdf(-a) - _normal_cdf(-b)
    return _normal_cdf(b) - _normal_cdf(a)


def _truncated_normal_ppf(u: float, a: float, b: float) -> float:
    """The quantile at ``u`` of the standard normal conditioned on ``a <= z <= b``.

    Inverse CDF on the truncated range: ``Φ⁻¹(Φ(a) + u·(Φ(b) - Φ(a)))``, reflected
    (``z -> -z``) when the range lies above the mean so that Φ is taken in the lower tail,
    where ``erfc`` keeps its relative precision.  The result is clipped to ``[a, b]``.
    """
    if a > 0.0:
        return -_truncated_normal_ppf(1.0 - u, -b, -a)
    low, high = _normal_cdf(a), _normal_cdf(b)
    q = low + u * (high - low)
    z = _normal_ppf(min(max(q, 5e-324), _U_MAX)) if q > 0.0 else a
    return min(max(z, a), b)


def _normal_ppf(p: float) -> float:
    """Φ⁻¹(p) for 0 < p < 1: Wichura's algorithm AS241 (PPND16, relative error about 1e-16).

    The same rational approximation, coefficients and order of operations as
    :class:`statistics.NormalDist`, whose C version a compiler may build with fused
    multiply-adds: here in Python floats, so that the arithmetic is the same on every
    machine.  Wichura, M. J. (1988), Applied Statistics 37(3): 477-484, doi:10.2307/2347330.
    """
    q = p - 0.5
    if abs(q) <= 0.425:
        r = 0.180625 - q * q
        return q * _horner(_CENTRAL_NUM, r) / _horner(_CENTRAL_DEN, r)
    r = math.sqrt(-math.log(p if q <= 0.0 else 1.0 - p))
    if r <= 5.0:
        r -= 1.6
        x = _horner(_NEAR_NUM, r) / _horner(_NEAR_DEN, r)
    else:
        r -= 5.0
        x = _horner(_FAR_NUM, r) / _horner(_FAR_DEN, r)
    return -x if q < 0.0 else x


def _horner(coefficients: tuple[float, ...], r: float) -> float:
    """``(((c0·r + c1)·r + c2)·r + ...)``: a polynomial, highest power first."""
    value = coefficients[0]
    for c in coefficients[1:]:
        value = value * r + c
    return value


# AS241's coefficients, highest power first: |p - 0.5| <= 0.425; then r = sqrt(-log(tail)) <= 5, and > 5.
_CENTRAL_NUM = (
    2.5090809287301226727e3,
    3.3430575583588128105e4,
    6.7265770927008700853e4,
    4.5921953931549871457e4,
    1.3731693765509461125e4,
    1.9715909503065514427e3,
    1.3314166789178437745e2,
    3.3871328727963666080e0,
)
_CENTRAL_DEN = (
    5.2264952788528545610e3,
    2.8729085735721942674e4,
    3.9307895800092710610e4,
    2.1213794301586595867e4,
    5.3941960214247511077e3,
    6.8718700749205790830e2,
    4.2313330701600911252e1,
    1.0,
)
_NEAR_NUM = (
    7.7454501427834140764e-4,
    2.2723844989269184583e-2,
    2.4178072517745061177e-1,
    1.2704582524523683826e0,
    3.6478483247632045605e0,
    5.7694972214606914055e0,
    4.6303378461565452959e0,
    1.4234371107496835774e0,
)
_NEAR_DEN = (
    1.05075007164441684324e-9,
    5.4759380849953449460e-4,
    1.5198666563616457197e-2,
    1.4810397642748007459e-1,
    6.8976733498510000455e-1,
    1.6763848301838038494e0,
    2.0531916266377588219e0,
    1.0,
)
_FAR_NUM = (
    2.01033439929228813265e-7,
    2.71155556874348757815e-5,
    1.2426609473880784386e-3,
    2.6532189526576123093e-2,
    2.9656057182850489123e-1,
    1.7848265399172913358e0,
    5.4637849111641143699e0,
    6.6579046435011037772e0,
)
_FAR_DEN = (
    2.04426310338993978564e-15,
    1.4215117583164458887e-7,
    1.8463183175100546818e-5,
    7.8686913114561329059e-4,
    1.4875361290850614852e-2,
    1.3692988092273580531e-1,
    5.9983220655588793769e-1,
    1.0,
)


# -- designs -----------------------------------------------------------------------------------------


def points(method: str, samples: int, n_draws: int, *, second_order: bool = False) -> int:
    """How many points (rows) :func:`design` gives: ``samples`` (random), ``samples·(D+2)``
    (sobol; ``samples·(2D+2)`` with ``second_order``), ``samples·(D+1)`` (morris)."""
    _check_method(method)
    if method == "random":
        return samples
    if method == "sobol":
        return samples * ((2 * n_draws if second_order else n_draws) + 2)
    return samples * (n_draws + 1)


def design(
    draws: Sequence[Draw],
    method: str,
    samples: int,
    seed: int,
    *,
    second_order: bool = False,
    levels: int = MORRIS_LEVELS,
) -> np.ndarray:
    """The points of a study: one row per point, one column per draw (in the order of ``draws``).

    Parameters
    ----------
    draws : sequence of Draw
        The distributions, one per parameter (each parameter once).
    method : str
        ``"random"``: ``samples`` independent Monte Carlo draws from each distribution,
        by inverse CDF (on the truncated range for a truncated one) of
        ``numpy.random.default_rng(seed).random((samples, D))``.
        ``"sobol"``: Saltelli's scheme (``SALib.sample.sobol.sample``, scrambled Sobol'
        sequence seeded with ``seed``) on the unit cube with ``samples`` base points
        (a power of 2, at least 2), ``samples·(D+2)`` rows (``samples·(2D+2)`` with
        ``second_order``), each column then mapped through its distribution's inverse CDF
        here (:meth:`Draw.ppf`) rather than by SALib's ``dists`` (which has no truncated
        log-normal, and takes SciPy's quantiles); so the marginals of a Sobol' design are
        the same distributions as those of a random one.
        ``"morris"``: SALib's Morris trajectories (``levels`` grid levels, ``samples``
        trajectories, at least 2), ``samples·(D+1)`` rows, spread evenly over each
        draw's :meth:`Draw.bounds` (a screening design: the levels are not weighted by
        the distribution).
    samples : int
        Random: the number of points; sobol: base points; morris: trajectories.
    seed : int
        >= 0; the same seed gives a bit-identical design (see the module's notes).
    second_order : bool
        Sobol' only: the extra rows for second-order indices.
    levels : int
        Morris only: the number of grid levels (even).

    Returns
    -------
    numpy.ndarray
        Shape ``(points(method, samples, len(draws)), len(draws))``, in the parameters' units.

    Raises
    ------
    ConfigError
        An unknown method, samples < 1, a bad seed, sobol/morris without draws, too few
        samples for the method, sobol samples not a power of 2, SALib missing.
    """
    _check(draws, method, samples, seed, levels)
    if method == "random":
        unit = np.random.default_rng(seed).random((samples, len(draws)))
        return _mapped(draws, unit)
    if method == "sobol":
        sobol_sample = _salib("sample.sobol", method)
        names = [d.name for d in draws]
        problem = {"num_vars": len(draws), "names": names, "bounds": [[0.0, 1.0]] * len(draws)}
        unit = sobol_sample.sample(problem, samples, calc_second_order=second_order, seed=seed)
        return _mapped(draws, np.asarray(unit, dtype=float))
    morris_sample = _salib("sample.morris", method)
    problem = {"num_vars": len(draws), "names": [d.name for d in draws], "bounds": [list(d.bounds()) for d in draws]}
    return np.asarray(morris_sample.sample(problem, samples, num_levels=levels, seed=seed), dtype=float)


def _mapped(draws: Sequence[Draw], unit: np.ndarray) -> np.ndarray:
    """Each column of the unit sample through its draw's inverse CDF, in Python floats (see the module's notes)."""
    out = np.empty_like(unit)
    for j, draw in enumerate(draws):
        out[:, j] = [draw.ppf(u) for u in unit[:, j].tolist()]
    return out


def _check_method(method: str) -> None:
    if method not in METHODS:
        raise ConfigError(
            f"sampling method {method!r} is not known; choose one of: {', '.join(METHODS)}",
            parameter="method",
            value=method,
            reason=f"choose one of: {', '.join(METHODS)}",
        )


def _check(draws: Sequence[Draw], method: str, samples: int, seed: int, levels: int) -> None:
    """Refuse, in one line, what :func:`design` and :func:`indices` cannot work with."""
    _check_method(method)
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        _bad("samples", samples, "it must be an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        _bad("seed", seed, "it must be an integer >= 0")
    seen: set[str] = set()
    for d in draws:
        if d.name in seen:
            raise ConfigError(f"{d.name} is drawn twice; give one distribution per parameter", parameter=d.name)
        seen.add(d.name)
    if method == "random":
        return
    if not draws:
        raise ConfigError(f"--samples with method {method} needs at least one parameter drawn from a distribution")
    if method == "sobol":
        if samples < 2 or samples & (samples - 1):
            _bad("samples", samples, "sobol needs a power of 2 >= 2 (base points of the Sobol' sequence; e.g. 512)")
    elif samples < 2:
        _bad("samples", samples, "morris needs at least 2 trajectories (sigma is their standard deviation)")
    elif isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 2 or levels % 2:
        _bad("levels", levels, "morris needs an even number of grid levels >= 2 (e.g. 4)")


def _bad(field: str, value: object, reason: str) -> NoReturn:
    raise ConfigError(f"{field} = {value!r} is not allowed: {reason}", parameter=field, value=value, reason=reason)


def _salib(module: str, method: str) -> Any:
    """``SALib.<module>``, or a ConfigError saying how to install it."""
    import importlib

    try:
        return importlib.import_module(f"SALib.{module}")
    except ModuleNotFoundError as err:
        if err.name is None or not (err.name == "SALib" or err.name.startswith("SALib.")):
            raise
        raise ConfigError(f"method {method} {_SALIB}", parameter="method", value=method, reason=_SALIB) from None


# -- indices -----------------------------------------------------------------------------------------


def indices(
    draws: Sequence[Draw],
    method: str,
    samples: int,
    seed: int,
    X: np.ndarray | Sequence[Sequence[float]],
    Y: np.ndarray | Sequence[float | None],
    *,
    second_order: bool = False,
    levels: int = MORRIS_LEVELS,
) -> dict[str, Any]:
    """The sensitivity indices of one metric over the points of :func:`design`.

    Parameters
    ----------
    draws, method, samples, seed, second_order, levels
        As given to :func:`design` for these points.
    X : array, shape (points, D)
        The design, row for row (Morris reads its steps from it).
    Y : sequence of float or None, length points
        The metric at each row; ``None`` or NaN (or ±inf) where the point has no value.

    Returns
    -------
    dict
        JSON-ready (floats; ``None`` for NaN): ``"method"``, ``"parameters"`` (the draws'
        names, the order of every list), ``"points"``, ``"conf_level"``, and
        - sobol: ``"S1"``, ``"S1_conf"``, ``"ST"``, ``"ST_conf"`` (``SALib.analyze.sobol``,
          Saltelli 2010 / Jansen estimators; ``*_conf``: half-width of the 95 % bootstrap
          confidence interval, :data:`NUM_RESAMPLES` resamples); with ``second_order``,
          ``"S2"``/``"S2_conf"`` as D×D lists (``None`` on and below the diagonal);
        - morris: ``"mu"``, ``"mu_star"``, ``"sigma"``, ``"mu_star_conf"``
          (``SALib.analyze.morris``; elementary effects in the metric's unit per unit
          change of the parameter over its bounds).
        The bootstrap draws from ``numpy.random.default_rng([seed, 1])``, apart from the
        design's stream, so the intervals are reproducible.

        Instead of the indices, ``"unavailable"`` with the reason when they cannot be
        computed honestly: some points have no value (``"3 of 160 points have no value"``:
        both estimators need every row of the design; dropping rows would bias them, and
        filling them would invent data), the metric is constant (Sobol': no variance to
        apportion), or the design is random draws (no indices).

    Raises
    ------
    ConfigError
        What :func:`design` refuses, and ``X``/``Y`` not of the design's shape.
    """
    _check(draws, method, samples, seed, levels)
    names = [d.name for d in draws]
    n = points(method, samples, len(draws), second_order=second_order)
    x = np.asarray(X, dtype=float)
    y = np.array([math.nan if v is None else float(v) for v in Y], dtype=float)
    if x.shape != (n, len(draws)) or y.shape != (n,):
        raise ConfigError(
            f"the sensitivity analysis of a {method} design of {samples} samples over {len(draws)} parameters needs "
            f"{n} points of {len(draws)} inputs and {n} values; got {x.shape[0]} points of "
            f"{x.shape[1] if x.ndim == 2 else '?'} inputs and {y.size} values"
        )
    result: dict[str, Any] = {"method": method, "parameters": names, "points": n}
    if method == "random":
        return {**result, "unavailable": "random draws give no sensitivity indices (use sobol or morris)"}
    missing = int(np.count_nonzero(~np.isfinite(y)))
    if missing:
        return {**result, "unavailable": f"{missing} of {n} points have no value"}
    rng = np.random.default_rng([seed, 1])
    result["conf_level"] = CONF_LEVEL
    if method == "sobol":
        if np.ptp(y) == 0.0:
            return {
                **result,
                "unavailable": f"the metric is {float(y[0])!r} at all {n} points: no variance to apportion",
            }
        sobol_analyze = _salib("analyze.sobol", method)
        problem = {"num_vars": len(draws), "names": names, "bounds": [[0.0, 1.0]] * len(draws)}
        s = sobol_analyze.analyze(
            problem,
            y,
            calc_second_order=second_order,
            num_resamples=NUM_RESAMPLES,
            conf_level=CONF_LEVEL,
            seed=rng,
        )
        keys = ["S1", "S1_conf", "ST", "ST_conf"] + (["S2", "S2_conf"] if second_order else [])
        return {**result, **{k: _plain(s[k]) for k in keys}}
    morris_analyze = _salib("analyze.morris", method)
    problem = {"num_vars": len(draws), "names": names, "bounds": [list(d.bounds()) for d in draws]}
    s = morris_analyze.analyze(
        problem, x, y, num_resamples=NUM_RESAMPLES, conf_level=CONF_LEVEL, num_levels=levels, seed=rng
    )
    return {**result, **{k: _plain(s[k]) for k in ("mu", "mu_star", "sigma", "mu_star_conf")}}


def _plain(values: Any) -> Any:
    """Nested lists of Python floats, ``None`` for NaN (JSON has no NaN)."""
    array: np.ndarray = np.ma.filled(np.ma.asarray(values, dtype=float), np.nan)
    if array.ndim == 0:
        v = float(array)
        return None if math.isnan(v) else v
    return [_plain(v) for v in array]
