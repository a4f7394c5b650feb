"""The estimator contract of GPIPolicy and KNNPolicy (repr shows what was given,
`__init__` only stores, set_params rebuilds as a fresh fit would), and the coverage of
the results' 95% intervals (Wilson, bootstrap)."""

import numpy as np
import pytest

from gpi import GPIPolicy


def walk_demos(rng, E=5, T=25, n=3):
    return [np.cumsum(rng.normal(0, 0.1, (T, n)), axis=0) + rng.normal(0, 1, n)
            for _ in range(E)]  # fmt: skip


# -- 5.1 repr shows the parameters as given, valid or not ------------------------------------
@pytest.mark.parametrize(
    "params, shown",
    [(dict(k=0), "k=0"), (dict(beta="x"), "beta='x'"), (dict(lambda2=5), "lambda2=5")],
)
def test_gpi_repr_does_not_validate(params, shown):
    text = repr(GPIPolicy(**params))
    assert text.startswith("GPIPolicy(") and shown in text


# -- 5.2 set_params(precision=...) on a fitted policy ---------------------------------------
def test_set_params_refuses_float64_over_float32_demos(rng):
    demos = walk_demos(rng)
    p = GPIPolicy(k=2).fit(demos)
    assert p.precision_ == "float32"
    X = rng.normal(0, 1, (30, 3))
    before = p.act_batch(X)
    # the float64 values are gone (one float32 copy): a refit from it would not be
    # the float64 policy the parameter promises
    with pytest.raises(ValueError, match=r"precision: the fitted demos are stored in float32.*fit"):
        p.set_params(k=1, precision="float64")
    assert p.precision == "float32" and p.k == 2  # left as it was
    assert np.array_equal(p.act_batch(X), before)
    p.set_params(precision="float32")  # no change: accepted
    GPIPolicy(k=2).set_params(precision="float64")  # unfitted: only stored


def test_set_params_float64_allowed_where_float32_kept_float64(rng):
    # far from the origin float32 cannot hold the demos: they stay float64, so the
    # switch loses nothing
    demos = [d + 1e4 for d in walk_demos(rng)]
    p = GPIPolicy(k=2, backend="numpy").fit(demos)
    assert p.precision_ == "float64"
    X = rng.normal(1e4, 1, (30, 3))
    p.set_params(precision="float64")
    fresh = GPIPolicy(k=2, backend="numpy", precision="float64").fit(demos)
    assert np.array_equal(p.act_batch(X), fresh.act_batch(X))


@pytest.mark.parametrize("backend", ["numpy", "auto"])
def test_set_params_float64_to_float32_is_a_fresh_float32_fit(rng, backend):
    demos = walk_demos(rng)
    X = rng.normal(0, 1, (30, 3))
    p = GPIPolicy(k=2, backend=backend, precision="float64").fit(demos)
    p.set_params(precision="float32")
    fresh = GPIPolicy(k=2, backend=backend, precision="float32").fit(demos)
    assert p.precision_ == fresh.precision_ == "float32"
    assert np.array_equal(p.demos_.states, fresh.demos_.states)
    assert np.array_equal(p.act_batch(X), fresh.act_batch(X))


# -- 5.3 KNNPolicy stores its parameters; fit checks them -----------------------------------
@pytest.mark.parametrize(
    "params, name",
    [(dict(k=0), "k"), (dict(k=2.5), "k"), (dict(beta=-1.0), "beta"), (dict(beta="x"), "beta")],
)
def test_knn_init_only_stores_and_fit_checks(rng, params, name):
    from gpi.baselines.knn import KNNPolicy

    knn = KNNPolicy(**params)  # stored, not checked ...
    for key, value in params.items():
        assert getattr(knn, key) == value
        assert f"{key}={value!r}" in repr(knn)
    X = walk_demos(rng)
    with pytest.raises(ValueError, match=rf"^{name}: expected"):  # ... until fit
        knn.fit(X, [np.diff(x, axis=0, append=x[-1:]) for x in X])


# -- 6. the intervals cover what they claim -------------------------------------------------
def _coverage(interval, draws, truth) -> float:
    """The fraction of intervals (lo, hi) = interval(draw) that contain `truth`."""
    inside = [lo <= truth <= hi for lo, hi in map(interval, draws)]
    return float(np.mean(inside))


def _wilson_coverages(interval) -> list[float]:
    # 200 seeded samples of n Bernoulli(p) episodes per (n, p), one stream for all
    rng = np.random.default_rng(0)
    return [
        _coverage(lambda k, n=n: interval(int(k), n), rng.binomial(n, p, 200), p)
        for n in (20, 50, 100)
        for p in (0.2, 0.5, 0.8)
    ]


def _wilson_passes(covs: list[float]) -> bool:
    # 200 draws: the standard error of one coverage is 1.5 points, of the pooled 0.5
    return min(covs) >= 0.9 and max(covs) <= 0.99 and 0.93 <= np.mean(covs) <= 0.97


def test_wilson_interval_covers_the_success_rate_95_percent_of_the_time():
    from gpi.eval.stats import wilson_ci

    covs = _wilson_coverages(wilson_ci)
    assert _wilson_passes(covs), covs
    # the check has teeth: a 90% or 50% interval, or none (±0), fails it
    assert not _wilson_passes(_wilson_coverages(lambda k, n: wilson_ci(k, n, level=0.9)))
    assert not _wilson_passes(_wilson_coverages(lambda k, n: wilson_ci(k, n, level=0.5)))
    assert not _wilson_passes(_wilson_coverages(lambda k, n: (k / n, k / n)))


def test_wilson_interval_exact_coverage():
    """The exact coverage (a sum over the binomial), no sampling: within 3 points of 95%
    for these (n, p) (Wilson's coverage oscillates around the nominal level: 92.4% to
    97.9% here)."""
    from math import comb

    from gpi.eval.stats import wilson_ci

    for n in (10, 20, 30, 50, 100):
        for p in (0.2, 0.3, 0.5, 0.8):
            cov = 0.0
            for k in range(n + 1):
                lo, hi = wilson_ci(k, n)
                if lo <= p <= hi:
                    cov += comb(n, k) * p**k * (1 - p) ** (n - k)
            assert 0.92 <= cov <= 0.98, (n, p, cov)


def _bootstrap_coverages(level: float) -> list[float]:
    from gpi.eval.stats import bootstrap_mean_ci

    rng = np.random.default_rng(0)
    covs = []
    for n in (30, 100):  # episode rewards in [0, 1]: uniform, and a skewed Beta(2, 5)
        for draw, mean in ((lambda n: rng.uniform(0, 1, n), 0.5),
                           (lambda n: rng.beta(2, 5, n), 2 / 7)):  # fmt: skip
            samples = [draw(n) for _ in range(200)]
            covs.append(_coverage(
                lambda x: bootstrap_mean_ci(x, level=level, resamples=2000), samples, mean
            ))  # fmt: skip
    return covs


def _bootstrap_passes(covs: list[float]) -> bool:
    # the percentile bootstrap covers a little under its level at small n
    return min(covs) >= 0.88 and max(covs) <= 0.99 and 0.92 <= np.mean(covs) <= 0.97


def test_bootstrap_mean_interval_covers_the_mean_about_95_percent_of_the_time():
    covs = _bootstrap_coverages(0.95)
    assert _bootstrap_passes(covs), covs
    assert not _bootstrap_passes(_bootstrap_coverages(0.9))
    assert not _bootstrap_passes(_bootstrap_coverages(0.5))


# -- 6. set_params of the structural parameters is a fresh fit ------------------------------
def _weighted_metric():
    from gpi import Euclidean, StateMetric, Term

    return StateMetric([Term("xy", (0, 1), Euclidean(), 2.0),
                        Term("z", (2,), Euclidean(), 0.5, "env")], 3)  # fmt: skip


STRUCTURAL_CHANGES = {
    "metric": (dict(), dict(metric=_weighted_metric())),
    "distance_unit": (dict(), dict(distance_unit=0.3)),
    "attraction_gain": (dict(), dict(attraction_gain=[0.5, 2.0, 1.0])),
    "projection-sample": (dict(projection="curve"), dict(projection="sample")),
    "projection-curve": (dict(projection="sample"), dict(projection="curve")),
}


@pytest.mark.parametrize("backend", ["numpy", "auto"])
@pytest.mark.parametrize("change", sorted(STRUCTURAL_CHANGES))
def test_structural_set_params_acts_as_a_fresh_fit(rng, backend, change):
    before, after = STRUCTURAL_CHANGES[change]
    demos, X = walk_demos(rng), rng.normal(0, 1, (30, 3))
    base = dict(k=3, beta=2.0, backend=backend)
    p = GPIPolicy(**base, **before).fit(demos)
    p.act_batch(X)  # flows cached from the old parameters
    p.set_params(**after)
    fresh = GPIPolicy(**{**base, **before, **after}).fit(demos)
    assert p.backend_ == fresh.backend_ and p.distance_unit_ == fresh.distance_unit_
    assert np.array_equal(p.act_batch(X), fresh.act_batch(X))


def _geometry_case(rng, case: str):
    """(demos, queries, metric before, metric after, precision) of a metric change that
    alters what fit's geometry step does to the demos (angle wrap, quaternion norm)."""
    from gpi import Angle, Euclidean, Quaternion, StateMetric, Term

    def wrap(a):
        return np.mod(a + np.pi, 2 * np.pi) - np.pi

    if "angle" in case:
        demos = [np.cumsum(rng.normal(0, 0.1, (25, 3)), axis=0) + rng.normal(0, 1, 3)
                 for _ in range(5)]  # fmt: skip
        for d in demos:  # the angle crosses ±π: its forward differences jump by 2π there
            d[:, 2] = wrap(np.pi - 0.3 + np.linspace(0, 0.6, 25) + rng.normal(0, 0.02))
        X = np.c_[rng.normal(0, 1, (30, 2)), wrap(np.pi + rng.normal(0, 0.3, 30))]
        angle = StateMetric([Term("xy", (0, 1), Euclidean(), 2.0),
                             Term("a", (2,), Angle(), 0.5)], 3)  # fmt: skip
        plain = StateMetric([Term("xy", (0, 1), Euclidean(), 2.0),
                             Term("a", (2,), Euclidean(), 0.5)], 3)  # fmt: skip
        if case == "angle_to_euclidean":
            return demos, X, angle, plain, "float64"
        return demos, X, plain, angle, "float32"
    demos = []
    for _ in range(5):  # unit quaternions to within the 1e-3 fit accepts (and normalises)
        q = rng.normal(0, 1, 4) + np.cumsum(rng.normal(0, 0.05, (25, 4)), axis=0)
        q = q / np.linalg.norm(q, axis=1, keepdims=True) * (1 + rng.uniform(-5e-4, 5e-4, (25, 1)))
        demos.append(np.c_[np.cumsum(rng.normal(0, 0.1, (25, 2)), axis=0), q])
    X = np.concatenate([d[::3] for d in demos[:3]]) + rng.normal(0, 0.01, (27, 6))
    X[:, 2:] /= np.linalg.norm(X[:, 2:], axis=1, keepdims=True)
    quat = StateMetric([Term("p", (0, 1), Euclidean()),
                        Term("q", (2, 3, 4, 5), Quaternion(), 1.0, "env")], 6)  # fmt: skip
    plain = StateMetric([Term("p", (0, 1), Euclidean()),
                         Term("q", (2, 3, 4, 5), Euclidean(), 1.0, "env")], 6)  # fmt: skip
    if case == "quaternion_to_euclidean":
        return demos, X, quat, plain, "float64"
    return demos, X, plain, quat, "float32"


# set_params(metric=...) refits from the fitted demos_, which fit's geometry step has
# already prepared for the old metric (and which hold only the stored, maybe float32,
# copy), so a metric change that changes that step cannot be a fresh fit. Before the
# fix it was taken and acted differently from a fresh fit (max |action difference|
# over these queries, numpy and auto alike):
GEOMETRY_CHANGES = {
    "angle_to_euclidean": "wrapped angle tangents persisted after the change (6.17)",
    "quaternion_to_euclidean": "normalised quaternion states persisted (1.4e-5)",
    "euclidean_to_angle_float32": "the angle wrap applied to the float32 copy (8.0e-8)",
    "euclidean_to_quaternion_float32": "the quaternion norm applied to the float32 copy (8.5e-7)",
}


@pytest.mark.parametrize("backend", ["numpy", "auto"])
@pytest.mark.parametrize("case", sorted(GEOMETRY_CHANGES))
def test_metric_set_params_that_changes_the_geometry_step_is_refused(rng, backend, case):
    demos, X, before, after, precision = _geometry_case(rng, case)
    base = dict(k=2, backend=backend, precision=precision)
    p = GPIPolicy(**base, metric=before).fit(demos)
    acted = p.act_batch(X)
    with pytest.raises(ValueError, match="prepares the demos differently at fit"):
        p.set_params(metric=after)
    assert p.metric is before  # a refused change leaves every parameter as it was
    assert np.array_equal(p.act_batch(X), acted)
    # the same metric with other weights prepares the demos alike: taken, a fresh fit
    reweighted = type(before)(
        [type(t)(t.name, t.index, t.metric, 2.0 * t.weight, t.role) for t in before.terms],
        before.dim,
    )
    p.set_params(metric=reweighted)
    fresh = GPIPolicy(**base, metric=reweighted).fit(demos)
    assert np.array_equal(p.act_batch(X), fresh.act_batch(X))
