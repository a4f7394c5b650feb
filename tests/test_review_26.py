"""Issue 26, sections 5 and 6: the estimator contract (repr, set_params) of GPIPolicy
and KNNPolicy, and properties that can fail (interval coverage, set_params rebuilds)."""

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
