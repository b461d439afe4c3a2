"""Tier (a): the random draws and the sensitivity analysis of ``cosim sweep`` (``cosim.sweep.sampling``), no FMUs.

References are independent of the code under test: SciPy's distributions (a test
dependency) for quantiles, means and variances; numpy's documented generator stream; the
Ishigami function's analytic Sobol' indices; exact elementary effects of a linear function.
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys

import numpy as np
import pytest
from scipy import integrate, stats

from cosim.errors import ConfigError
from cosim.sweep.sampling import Draw, _normal_ppf, design, indices, parse_draw, points
from fmu_src.mk_variables import CONTROLLER, PLANT, Variable, by_name

#: The sobol and morris designs need SALib (the optional 'sensitivity' extra); random draws do not.
needs_salib = pytest.mark.skipif(
    importlib.util.find_spec("SALib") is None, reason="needs SALib: pip install 'mk-cosim[sensitivity]'"
)

PI = math.pi

# -- parsing -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "nominal", "kind", "fields"),
    [
        ("uniform(1,2)", 7.0, "uniform", {"low": 1.0, "high": 2.0}),
        (" uniform( 1.5e-1 , +2. ) ", 7.0, "uniform", {"low": 0.15, "high": 2.0}),
        ("uniform(-10%,10%)", 7.0, "uniform", {"low": 6.3, "high": 7.7}),
        ("±10%", 7.0, "uniform", {"low": 6.3, "high": 7.7}),
        ("+-10%", 7.0, "uniform", {"low": 6.3, "high": 7.7}),
        ("± 10 %", 7.0, "uniform", {"low": 6.3, "high": 7.7}),
        ("±0.5", 7.0, "uniform", {"low": 6.5, "high": 7.5}),
        # a negative nominal: p % of its magnitude, so the interval keeps its order
        ("uniform(-10%,10%)", -2.0, "uniform", {"low": -2.2, "high": -1.8}),
        ("normal(7,0.35)", 1.0, "normal", {"mean": 7.0, "sd": 0.35, "low": None, "high": None}),
        ("normal(0%,5%)", 7.0, "normal", {"mean": 7.0, "sd": 0.35, "low": None, "high": None}),
        ("normal(0%,5%)", -2.0, "normal", {"mean": -2.0, "sd": 0.1}),
        ("normal(7,0.5,6,8)", 1.0, "normal", {"mean": 7.0, "sd": 0.5, "low": 6.0, "high": 8.0}),
        ("normal(0%,5%,-10%,10%)", 7.0, "normal", {"mean": 7.0, "sd": 0.35, "low": 6.3, "high": 7.7}),
        ("normal(0%,5%,6.5,7.5)", 7.0, "normal", {"mean": 7.0, "sd": 0.35, "low": 6.5, "high": 7.5}),
        ("lognormal(7,0.1)", 1.0, "lognormal", {"median": 7.0, "sigma": 0.1, "low": None, "high": None}),
        ("lognormal(0%,10%)", 7.0, "lognormal", {"median": 7.0, "sigma": 0.1}),
        ("lognormal(20%,0.1)", 5.0, "lognormal", {"median": 6.0, "sigma": 0.1}),
        ("lognormal(7,0.1,6,8)", 1.0, "lognormal", {"median": 7.0, "sigma": 0.1, "low": 6.0, "high": 8.0}),
    ],
)
def test_every_form_is_read(text: str, nominal: float, kind: str, fields: dict[str, float | None]) -> None:
    d = parse_draw("plant.mc", text, nominal)
    assert (d.name, d.kind, d.text, d.nominal) == ("plant.mc", kind, text, nominal)
    for field, value in fields.items():
        # 6.3 from 7·(1 - 0.1): a few ulp of round-off in the percentage arithmetic
        assert getattr(d, field) == (None if value is None else pytest.approx(value, rel=1e-15, abs=1e-15)), field


@pytest.mark.parametrize(
    ("text", "nominal", "reason"),
    [
        ("triangular(1,2)", 7.0, "unknown distribution 'triangular'"),
        ("Uniform(1,2)", 7.0, "unknown distribution 'Uniform'"),
        ("uniform 1 2", 7.0, "not of the form"),
        ("10%", 7.0, "not of the form"),
        ("", 7.0, "not of the form"),
        ("uniform(1,2", 7.0, "not of the form"),
        ("uniform(1)", 7.0, "uniform takes 2 arguments, not 1"),
        ("uniform(1,2,3)", 7.0, "uniform takes 2 arguments, not 3"),
        ("uniform(1,2,3,4)", 7.0, "uniform takes 2 arguments, not 4"),
        ("normal(7)", 7.0, "normal takes 2 or 4 arguments, not 1"),
        ("normal(7,1,6)", 7.0, "normal takes 2 or 4 arguments, not 3"),
        ("normal(7,1,6,8,9)", 7.0, "normal takes 2 or 4 arguments, not 5"),
        ("lognormal()", 7.0, "lognormal takes 2 or 4 arguments, not 1"),
        ("uniform(a,2)", 7.0, "LOW = 'a' is not a number"),
        ("uniform(1,)", 7.0, "HIGH = '' is not a number"),
        ("uniform(1_000,2000)", 7.0, "LOW = '1_000' is not a number"),
        ("normal(7,5%%)", 7.0, "SD = '5%' is not a number"),
        ("uniform(nan,2)", 7.0, "LOW = 'nan' is not a finite number"),
        ("uniform(1,inf)", 7.0, "HIGH = 'inf' is not a finite number"),
        ("normal(7,1,-inf,8)", 7.0, "LOW = '-inf' is not a finite number"),
        ("normal(7,1e999)", 7.0, "SD = '1e999' is not a finite number"),
        ("uniform(2,1)", 7.0, "LOW = 2 must be below HIGH = 1"),
        ("uniform(1,1)", 7.0, "LOW = 1 must be below HIGH = 1"),
        ("uniform(10%,-10%)", 7.0, "must be below HIGH"),
        ("normal(7,1,8,6)", 7.0, "LOW = 8 must be below HIGH = 6"),
        ("normal(7,0)", 7.0, "SD = 0 must be > 0"),
        ("normal(7,-1)", 7.0, "SD = -1 must be > 0"),
        ("normal(0%,-5%)", 7.0, "SD = -0.35 must be > 0"),
        ("lognormal(0,0.1)", 7.0, "MEDIAN = 0 must be > 0"),
        ("lognormal(-10%,0.1)", -2.0, "MEDIAN = -2.2 must be > 0"),
        ("lognormal(7,0)", 7.0, "SIGMA = 0 must be > 0"),
        ("lognormal(7,0.1,-1,8)", 7.0, "LOW = -1 must be >= 0"),
        ("normal(0,1,50,60)", 7.0, "hold no probability"),
        ("±0%", 7.0, "must be below HIGH"),
        ("±0", 7.0, "±0 must be > 0"),
        ("±-1", 7.0, "±-1 must be > 0"),
        ("±", 7.0, "X = '' is not a number"),
        # relative to a nominal of 0: the same text for every parameter would mean nothing
        ("±10%", 0.0, "relative to the nominal value, which is 0"),
        ("uniform(-10%,10%)", 0.0, "relative to the nominal value, which is 0"),
        ("normal(0,5%)", 0.0, "SD = 5% is relative to the nominal value, which is 0"),
        ("normal(0%,1)", math.nan, "is not finite"),
    ],
)
def test_bad_text_is_refused_in_one_line(text: str, nominal: float, reason: str) -> None:
    with pytest.raises(ConfigError) as caught:
        parse_draw("plant.mc", text, nominal)
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith(f"plant.mc = {text!r} is not allowed: ")
    assert reason in message
    assert "allowed: uniform(LOW,HIGH), normal(MEAN,SD), lognormal(MEDIAN,SIGMA)" in message
    err = caught.value
    assert (err.instance, err.parameter, err.value, err.target) == ("plant", "mc", text, "plant.mc")
    assert err.reason is not None
    assert reason in err.reason


def test_sigma_in_percent_is_a_fraction_not_a_share_of_the_nominal() -> None:
    # the sigma of the log is relative already: lognormal(0%,10%) spreads about 10 % whatever the nominal
    assert parse_draw("plant.mc", "lognormal(0%,10%)", 700.0).sigma == pytest.approx(0.1, rel=1e-15)


_MC = by_name(PLANT)["mc"]  # masses must be > 0
_K1 = by_name(PLANT)["k1"]  # >= 0


@pytest.mark.parametrize(
    ("variable", "text", "reason"),
    [
        (_MC, "normal(0%,5%)", "can draw values down to -inf, and masses, lengths and radii must be > 0; give bounds"),
        (_MC, "uniform(0,8)", "can draw values down to 0, and masses, lengths and radii must be > 0"),
        (_MC, "normal(7,1,0,8)", "can draw values down to 0"),
        (_MC, "uniform(-1,8)", "can draw values down to -1"),
        (_K1, "uniform(-0.01,0.1)", "the friction coefficient must be >= 0"),
        (by_name(CONTROLLER)["word_length"], "uniform(8,16)", "only a Real parameter can be drawn"),
        (by_name(CONTROLLER)["trajectory"], "uniform(1,2)", "only a Real parameter can be drawn"),
    ],
)
def test_a_draw_beyond_the_declared_limits_is_refused(variable: Variable, text: str, reason: str) -> None:
    with pytest.raises(ConfigError, match=r"^plant\.mc = .* is not allowed: ") as caught:
        parse_draw("plant.mc", text, 7.0, variable=variable)
    assert reason in str(caught.value)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    ("variable", "text"),
    [
        (_MC, "±10%"),
        (_MC, "lognormal(0%,5%)"),  # > 0 whatever is drawn
        (_MC, "lognormal(7,0.1,0,8)"),  # a bound of 0 cuts nothing from a log-normal
        (_MC, "normal(7,1,0.1,8)"),
        (_K1, "uniform(0,0.1)"),  # >= 0: 0 itself is allowed
    ],
)
def test_a_draw_within_the_declared_limits_is_taken(variable: Variable, text: str) -> None:
    assert parse_draw("plant.mc", text, 7.0, variable=variable).text == text


def test_a_draw_built_directly_is_checked_too() -> None:
    with pytest.raises(ConfigError, match=r"SD = -1 must be > 0"):
        Draw("plant.mc", "normal", mean=7.0, sd=-1.0)
    with pytest.raises(ConfigError, match=r"a uniform distribution has no mean"):
        Draw("plant.mc", "uniform", low=1.0, high=2.0, mean=1.5)
    with pytest.raises(ConfigError, match=r"unknown distribution 'gamma'"):
        Draw("plant.mc", "gamma")


def test_describe_says_what_is_drawn() -> None:
    assert parse_draw("plant.mc", "±10%", 7.0).describe() == "plant.mc ~ uniform(6.3, 7.7) (from '±10%', nominal 7)"
    assert (
        parse_draw("plant.mo", "normal(0.5,0.05,0.4,0.6)", 0.5).describe()
        == "plant.mo ~ normal(mean 0.5, sd 0.05) within [0.4, 0.6] (from 'normal(0.5,0.05,0.4,0.6)', nominal 0.5)"
    )
    assert (
        parse_draw("plant.k1", "lognormal(0.05,0.2)", 0.05)
        .describe()
        .startswith("plant.k1 ~ lognormal(median 0.05, sigma 0.2)")
    )


def test_bounds_are_the_bounds_or_the_tail_quantiles() -> None:
    assert parse_draw("a.x", "uniform(1,2)", 1.0).bounds() == (1.0, 2.0)
    assert parse_draw("a.x", "normal(7,1,6,8)", 1.0).bounds() == (6.0, 8.0)
    # open ends: the 0.1 % and 99.9 % quantiles (scipy: independent); AS241 is good to ~1e-15 relative
    low, high = parse_draw("a.x", "normal(7,0.5)", 1.0).bounds()
    assert (low, high) == pytest.approx(stats.norm.ppf([0.001, 0.999], loc=7, scale=0.5), rel=1e-14)
    low, high = parse_draw("a.x", "lognormal(7,0.1)", 1.0).bounds()
    assert (low, high) == pytest.approx(stats.lognorm.ppf([0.001, 0.999], s=0.1, scale=7), rel=1e-14)
    # one open end: the quantile of the distribution as truncated at the other
    one_sided = Draw("a.x", "normal", mean=0.0, sd=1.0, low=0.0)
    assert one_sided.bounds() == pytest.approx((0.0, stats.truncnorm.ppf(0.999, 0, np.inf)), rel=1e-13)


def test_the_inverse_normal_cdf_is_scipys_to_round_off() -> None:
    # AS241's relative error is about 1e-16; 4e-15 allows for the round-off of both implementations
    p = np.concatenate([np.linspace(1e-9, 1 - 1e-9, 2001), np.logspace(-300, -2, 300)])
    ours = np.array([_normal_ppf(x) for x in p.tolist()])
    np.testing.assert_allclose(ours, stats.norm.ppf(p), rtol=4e-15, atol=4e-15)


def test_a_truncated_normal_far_in_a_tail_is_still_drawn_in_range() -> None:
    # 10 to 11 sd above the mean: Φ(10) rounds to 1, so the draw must come from the reflected tail
    d = parse_draw("a.x", "normal(0,1,10,11)", 1.0)
    u = [0.001, 0.25, 0.5, 0.75, 0.999]
    np.testing.assert_allclose([d.ppf(x) for x in u], stats.truncnorm.ppf(u, 10, 11), rtol=1e-12)


# -- designs -----------------------------------------------------------------------------------------


def _draws() -> list[Draw]:
    return [
        parse_draw("plant.mc", "±10%", 7.0),
        parse_draw("plant.mo", "normal(0%,10%,-15%,15%)", 0.5),
        parse_draw("plant.k1", "lognormal(0%,20%)", 0.05),
    ]


@needs_salib
@pytest.mark.parametrize(
    ("method", "samples", "rows"), [("random", 100, 100), ("sobol", 64, 64 * 5), ("morris", 10, 40)]
)
def test_the_design_is_reproducible_by_seed(method: str, samples: int, rows: int) -> None:
    first = design(_draws(), method, samples, seed=42)
    assert first.shape == (rows, 3) == (points(method, samples, 3), 3)
    np.testing.assert_array_equal(design(_draws(), method, samples, seed=42), first)  # bit for bit
    assert not np.array_equal(design(_draws(), method, samples, seed=43), first)
    assert np.all(np.isfinite(first))


def test_random_draws_are_numpys_documented_stream_through_the_quantiles() -> None:
    u = np.random.default_rng(7).random((50, 3))
    expected = np.column_stack(
        [
            6.3 + u[:, 0] * 1.4,
            stats.truncnorm.ppf(u[:, 1], -1.5, 1.5, loc=0.5, scale=0.05),
            stats.lognorm.ppf(u[:, 2], s=0.2, scale=0.05),
        ]
    )
    # scipy's quantiles vs ours: both near round-off (the truncated one subtracts two CDFs: ~1e-13)
    np.testing.assert_allclose(design(_draws(), "random", 50, seed=7), expected, rtol=1e-12)


def _moments_reference(d: Draw) -> tuple[float, float, float]:
    """Mean, sd and kurtosis (not excess) of ``d``, from SciPy (independent of the code under test)."""
    low, high = d.support()
    if d.kind == "uniform":
        dist = stats.uniform(loc=low, scale=high - low)
    elif d.kind == "normal":
        mean, sd = float(d.mean), float(d.sd)  # type: ignore[arg-type]
        dist = stats.truncnorm((low - mean) / sd, (high - mean) / sd, loc=mean, scale=sd)
    else:
        full = stats.lognorm(s=d.sigma, scale=d.median)
        mass = full.cdf(high) - full.cdf(low)
        m = [integrate.quad(lambda x, k=k: x**k * full.pdf(x), low, high)[0] / mass for k in range(1, 5)]
        var = m[1] - m[0] ** 2
        m4 = m[3] - 4 * m[0] * m[2] + 6 * m[0] ** 2 * m[1] - 3 * m[0] ** 4
        return m[0], math.sqrt(var), m4 / var**2
    mean, var, _, excess = dist.stats(moments="mvsk")
    return float(mean), math.sqrt(float(var)), float(excess) + 3.0


@pytest.mark.parametrize(
    "text",
    [
        "uniform(2,5)",
        "normal(7,0.5)",
        "normal(7,0.5,6.5,8)",
        "normal(0,1,1,3)",
        "lognormal(7,0.25)",
        "lognormal(7,0.5,5,9)",
    ],
)
def test_random_draws_have_the_right_mean_sd_and_bounds(text: str) -> None:
    n = 20_000
    d = parse_draw("a.x", text, 1.0)
    x = design([d], "random", n, seed=2024)[:, 0]
    mean, sd, kurtosis = _moments_reference(d)
    # 5 standard errors: the mean's is sd/√n; the sample variance's is sd²·√((κ-1)/n), so the sd's is
    # about sd/2·√((κ-1)/n) (delta method). A correct sampler fails either with probability ~6e-7.
    assert abs(x.mean() - mean) <= 5 * sd / math.sqrt(n)
    assert abs(x.std(ddof=1) - sd) <= 5 * sd / 2 * math.sqrt((kurtosis - 1) / n)
    low, high = d.support()
    assert np.all(x >= low)
    assert np.all(x <= high)
    if d.low is not None and d.high is not None:
        # the extremes of n draws come within a few 1/n-quantiles of truncation bounds
        q_low, q_high = stats.mstats.mquantiles(x, [0.0, 1.0])
        span = high - low
        assert q_low - low < 0.01 * span
        assert high - q_high < 0.01 * span


@needs_salib
def test_sobol_and_morris_designs_respect_the_truncation() -> None:
    draws = _draws()
    for method, samples in (("sobol", 256), ("morris", 20)):
        x = design(draws, method, samples, seed=1)
        for j, d in enumerate(draws):
            low, high = d.support()
            assert np.all((x[:, j] >= low) & (x[:, j] <= high)), (method, d.name)


@needs_salib
def test_sobol_marginals_are_the_distributions() -> None:
    # a scrambled Sobol' sequence's marginals are uniform; mapped by the quantiles they are the draws'
    d = parse_draw("a.x", "normal(7,0.5,6.5,8)", 1.0)
    n = 1024
    x = design([d], "sobol", n, seed=3)
    mean, sd, _ = _moments_reference(d)
    a_rows = x[0::3, 0]  # the "A" matrix: n points of the sequence (rows A, AB_1, B per base point)
    # QMC integration error is below Monte Carlo's; 5 MC standard errors is a loose, safe bound
    assert abs(a_rows.mean() - mean) <= 5 * sd / math.sqrt(n)


@needs_salib
def test_morris_spans_the_bounds_on_its_grid() -> None:
    d = parse_draw("a.x", "uniform(2,5)", 1.0)
    x = design([d, parse_draw("a.y", "uniform(0,1)", 1.0)], "morris", 50, seed=0)
    # 4 levels: 0, 1/3, 2/3, 1 of the range
    assert set(np.round(x[:, 0], 12)) <= {2.0, 3.0, 4.0, 5.0}


@pytest.mark.parametrize(
    ("method", "samples", "draws", "message"),
    [
        ("latin", 10, 1, "sampling method 'latin' is not known; choose one of: random, sobol, morris"),
        ("random", 0, 1, "samples = 0 is not allowed: it must be an integer >= 1"),
        ("random", -3, 1, "samples = -3 is not allowed"),
        ("random", 2.5, 1, "samples = 2.5 is not allowed"),
        ("sobol", 100, 1, "samples = 100 is not allowed: sobol needs a power of 2 >= 2"),
        ("sobol", 1, 1, "samples = 1 is not allowed: sobol needs a power of 2 >= 2"),
        ("morris", 1, 1, "samples = 1 is not allowed: morris needs at least 2 trajectories"),
        ("sobol", 64, 0, "--samples with method sobol needs at least one parameter drawn"),
        ("morris", 10, 0, "--samples with method morris needs at least one parameter drawn"),
    ],
)
def test_bad_designs_are_refused_in_one_line(method: str, samples: int, draws: int, message: str) -> None:
    with pytest.raises(ConfigError) as caught:
        design(_draws()[:draws], method, samples, seed=0)
    assert message in str(caught.value)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(("seed", "message"), [(-1, "seed = -1 is not allowed"), (1.5, "seed = 1.5 is not allowed")])
def test_a_bad_seed_is_refused(seed: int, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        design(_draws(), "random", 10, seed=seed)


def test_a_parameter_drawn_twice_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"plant\.mc is drawn twice"):
        design([*_draws(), parse_draw("plant.mc", "±5%", 7.0)], "random", 10, seed=0)


def test_random_draws_need_no_salib_and_the_others_say_how_to_install_it(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in [m for m in sys.modules if m == "SALib" or m.startswith("SALib.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, "SALib", None)  # an import of SALib now fails as if it were not installed
    assert design(_draws(), "random", 10, seed=0).shape == (10, 3)
    for method, samples in (("sobol", 16), ("morris", 4)):
        with pytest.raises(ConfigError, match=r"needs SALib: pip install 'mk-cosim\[sensitivity\]'"):
            design(_draws(), method, samples, seed=0)


# -- indices -----------------------------------------------------------------------------------------


def _ishigami(x: np.ndarray, a: float = 7.0, b: float = 0.1) -> np.ndarray:
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def _ishigami_exact(a: float = 7.0, b: float = 0.1) -> tuple[list[float], list[float]]:
    """Analytic S1 and ST (Ishigami & Homma 1990; Sobol' & Levitan 1999) for x_i ~ U(-π, π)."""
    v1 = 0.5 * (1 + b * PI**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = b**2 * PI**8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13  # = a²/8 + bπ⁴/5 + b²π⁸/18 + 1/2
    return [v1 / v, v2 / v, 0.0], [(v1 + v13) / v, v2 / v, v13 / v]


def test_the_ishigami_reference_is_the_literature_s() -> None:
    s1, st = _ishigami_exact()
    # the values tabulated in the literature, e.g. Saltelli et al., Global Sensitivity Analysis: The Primer (2008)
    assert s1 == pytest.approx([0.314, 0.442, 0.0], abs=5e-4)
    assert st == pytest.approx([0.558, 0.442, 0.244], abs=5e-4)


@needs_salib
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sobol_indices_of_the_ishigami_function(seed: int) -> None:
    n = 2048  # 2048·(3+2) = 10240 evaluations
    draws = [parse_draw(f"f.x{i}", f"uniform({-PI!r},{PI!r})", 1.0) for i in (1, 2, 3)]
    x = design(draws, "sobol", n, seed)
    result = indices(draws, "sobol", n, seed, x, _ishigami(x))
    s1, st = _ishigami_exact()
    assert result["parameters"] == ["f.x1", "f.x2", "f.x3"]
    for key, exact in (("S1", s1), ("ST", st)):
        conf = np.array(result[f"{key}_conf"])
        error = np.abs(np.array(result[key]) - exact)
        # each exact index lies within its reported 95 % bootstrap interval (the bootstrap assumes Monte Carlo
        # sampling; the scrambled Sobol' sequence's error is smaller, measured here at most 0.11 of the half-width);
        # and the interval is informative: below 0.08 at this N (it shrinks as 1/√N)
        assert np.all(error <= conf), (key, error, conf)
        assert np.all(conf < 0.08), (key, conf)


@needs_salib
def test_sobol_indices_of_a_metric_that_depends_on_one_parameter_only() -> None:
    n = 1024
    draws = [
        parse_draw("plant.mc", "±10%", 7.0),
        parse_draw("plant.mo", "normal(0%,10%)", 0.5),
        parse_draw("plant.k1", "lognormal(0%,20%)", 0.05),
    ]
    x = design(draws, "sobol", n, seed=5)
    result = indices(draws, "sobol", n, 5, x, np.exp(x[:, 0]) + x[:, 0] ** 2)
    # all of the variance is x1's: S1 = ST = 1 within the reported 95 % half-widths
    assert abs(result["S1"][0] - 1.0) <= result["S1_conf"][0] < 0.2
    assert abs(result["ST"][0] - 1.0) <= result["ST_conf"][0] < 0.2
    # the others: exactly 0, since changing x2 or x3 alone leaves Y bit for bit the same (A and AB_j agree)
    assert result["S1"][1:] == [0.0, 0.0]
    assert result["ST"][1:] == [0.0, 0.0]


@needs_salib
def test_second_order_sobol_indices_on_request() -> None:
    n = 2048
    draws = [parse_draw(f"f.x{i}", f"uniform({-PI!r},{PI!r})", 1.0) for i in (1, 2, 3)]
    x = design(draws, "sobol", n, 0, second_order=True)
    assert x.shape == (n * 8, 3)
    result = indices(draws, "sobol", n, 0, x, _ishigami(x), second_order=True)
    s13 = _ishigami_exact()[1][2]  # x3 acts only with x1: S13 = ST3
    assert result["S2"][0][1] == pytest.approx(0.0, abs=result["S2_conf"][0][1])
    assert result["S2"][0][2] == pytest.approx(s13, abs=result["S2_conf"][0][2])
    assert result["S2"][1][0] is None  # below the diagonal: not an index


@needs_salib
def test_morris_of_a_linear_function() -> None:
    # Y = 3 x1 + 0 x2: every elementary effect of x1 is 3 per unit of x1; SALib reports it per unit of the
    # scaled range, i.e. 3·(HIGH - LOW); x2's are 0. Exact but for round-off in the design's scaling.
    draws = [parse_draw("a.x1", "uniform(2,5)", 1.0), parse_draw("a.x2", "normal(0,1)", 1.0)]
    x = design(draws, "morris", 20, seed=11)
    result = indices(draws, "morris", 20, 11, x, 3 * x[:, 0] + 0 * x[:, 1])
    assert result["mu_star"] == pytest.approx([3 * (5 - 2), 0.0], abs=1e-12)
    assert result["mu"] == pytest.approx([9.0, 0.0], abs=1e-12)
    assert result["sigma"] == pytest.approx([0.0, 0.0], abs=1e-12)
    # and twice the coefficient, twice mu_star: proportional to the coefficient times the range
    doubled = indices(draws, "morris", 20, 11, x, 6 * x[:, 0] + x[:, 1])
    lo, hi = draws[1].bounds()
    assert doubled["mu_star"] == pytest.approx([18.0, 1.0 * (hi - lo)], rel=1e-12)


@needs_salib
@pytest.mark.parametrize("method", ["sobol", "morris"])
def test_failed_points_make_the_indices_unavailable(method: str) -> None:
    samples = 32 if method == "sobol" else 40
    x = design(_draws(), method, samples, seed=0)
    assert x.shape[0] == 160  # 32·(3+2), 40·(3+1)
    y: list[float | None] = list(x[:, 0] + x[:, 1])
    y[3], y[50] = None, math.nan
    y[100] = math.inf
    result = indices(_draws(), method, samples, 0, x, y)
    assert result == {
        "method": method,
        "parameters": ["plant.mc", "plant.mo", "plant.k1"],
        "points": 160,
        "unavailable": "3 of 160 points have no value",
    }


@needs_salib
def test_a_constant_metric_has_no_sobol_indices() -> None:
    x = design(_draws(), "sobol", 16, seed=0)
    result = indices(_draws(), "sobol", 16, 0, x, np.full(len(x), 0.25))
    assert result["unavailable"] == "the metric is 0.25 at all 80 points: no variance to apportion"


def test_random_draws_have_no_indices() -> None:
    x = design(_draws(), "random", 10, seed=0)
    assert "unavailable" in indices(_draws(), "random", 10, 0, x, x[:, 0])


@needs_salib
@pytest.mark.parametrize("method", ["sobol", "morris"])
def test_indices_are_reproducible_and_plain_json(method: str) -> None:
    samples = 64 if method == "sobol" else 10
    x = design(_draws(), method, samples, seed=9)
    y = x[:, 0] * x[:, 1] + x[:, 2]
    first = indices(_draws(), method, samples, 9, x, y)
    assert indices(_draws(), method, samples, 9, x, y) == first  # the bootstrap is seeded
    assert json.loads(json.dumps(first, allow_nan=False)) == first
    keys = {"S1", "S1_conf", "ST", "ST_conf"} if method == "sobol" else {"mu", "mu_star", "sigma", "mu_star_conf"}
    assert keys <= first.keys()
    assert all(type(v) is float for k in keys for v in first[k])


@needs_salib
def test_indices_of_the_wrong_shape_are_refused() -> None:
    x = design(_draws(), "sobol", 16, seed=0)
    with pytest.raises(
        ConfigError, match=r"needs 80 points of 3 inputs and 80 values; got 80 points of 3 inputs and 79"
    ):
        indices(_draws(), "sobol", 16, 0, x, x[:-1, 0])


_DIGEST = """
import hashlib
from cosim.sweep.sampling import design, parse_draw
draws = [parse_draw("plant.mc", "±10%", 7.0), parse_draw("plant.mo", "normal(0%,10%,-15%,15%)", 0.5),
         parse_draw("plant.k1", "lognormal(0%,20%)", 0.05)]
print(" ".join(hashlib.sha256(design(draws, m, n, seed=42).tobytes()).hexdigest() for m, n in {runs}))
"""


@needs_salib
def test_the_design_is_the_same_in_another_process() -> None:
    import hashlib
    import subprocess

    runs = [("random", 100), ("sobol", 64), ("morris", 10)]
    here = " ".join(hashlib.sha256(design(_draws(), m, n, seed=42).tobytes()).hexdigest() for m, n in runs)
    env = {"PYTHONHASHSEED": "12345", "PATH": ""}  # nothing inherited: another run from scratch
    done = subprocess.run(
        [sys.executable, "-c", _DIGEST.format(runs=runs)], capture_output=True, text=True, env=env, check=True
    )
    assert done.stdout.split() == here.split()
