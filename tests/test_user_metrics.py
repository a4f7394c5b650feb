"""Issue 26 §1: a user's metric (a subclass of a built-in one, or of `Metric`) is never
compiled as the built-in it derives from, and is never saved or loaded as its parent."""

import numpy as np
import pytest

from gpi import Euclidean, GPIPolicy, StateMetric, Term
from gpi.metrics import Angle, Metric, compiled_kind
from gpi.search import resolve_backend


class Scaled(Euclidean):
    """Euclidean × 10: the subclass a new user writes first."""

    def distance(self, a, b):
        return 10.0 * super().distance(a, b)


class Manhattan(Metric):
    """L1, a direct subclass of Metric (the docs invite one)."""

    kind = "manhattan"

    def distance(self, a, b):
        return np.sum(np.abs(a - b), axis=-1)

    def gradient(self, a, b):
        return np.sign(a - b)

    def pull(self, a, b):
        return b - a


def demos(rng, E=6, T=25, n=3):
    return [np.cumsum(rng.normal(0, 0.1, (T, n)), axis=0) + rng.normal(0, 1, n)
            for _ in range(E)]  # fmt: skip


USER_METRICS = {
    "subclass": lambda: Scaled(),
    "metric": lambda: Manhattan(),
    "mixed": lambda: StateMetric(
        [Term("a", (0, 1), Euclidean()), Term("b", (2,), Scaled(), 0.5, "env")], 3
    ),
}


def test_only_the_built_in_classes_declare_a_compiled_kind():
    assert compiled_kind(Euclidean()) == "euclidean"
    assert compiled_kind(Angle()) == "angle"
    assert compiled_kind(Scaled()) is None
    assert compiled_kind(Manhattan()) is None


@pytest.mark.parametrize("name", sorted(USER_METRICS))
@pytest.mark.parametrize("projection", ["sample", "curve"])
def test_a_user_metric_gives_the_numpy_reference_on_auto(rng, name, projection):
    D = demos(rng)
    X = rng.normal(0, 1, (40, 3))
    make = USER_METRICS[name]
    ref = GPIPolicy(k=3, beta=0.5, metric=make(), projection=projection, backend="numpy").fit(D)
    auto = GPIPolicy(k=3, beta=0.5, metric=make(), projection=projection, backend="auto").fit(D)
    assert auto.backend_ == "numpy"  # auto could have chosen a compiled one
    np.testing.assert_array_equal(auto.act_batch(X), ref.act_batch(X))
    np.testing.assert_array_equal(auto.search(X)[2], ref.search(X)[2])
    for x in X[:5]:
        np.testing.assert_array_equal(auto.act(x), ref.act(x))


def test_a_subclass_distance_is_its_own_on_auto(rng):
    D = demos(rng)
    X = rng.normal(0, 1, (10, 3))
    plain = GPIPolicy(k=2, metric=Euclidean(), projection="sample").fit(D)
    scaled = GPIPolicy(k=2, metric=Scaled(), projection="sample").fit(D)
    np.testing.assert_allclose(scaled.search(X)[2], 10.0 * plain.search(X)[2], rtol=1e-12)


@pytest.mark.parametrize("backend", ["brute", "blocks", "tree", "ann"])
def test_a_named_fast_backend_refuses_a_user_metric(backend):
    for make in USER_METRICS.values():
        metric = make()
        metric = metric if isinstance(metric, StateMetric) else StateMetric(
            [Term("s", (0, 1, 2), metric)], 3)  # fmt: skip
        with pytest.raises(ValueError, match=r"backend .*(Scaled|Manhattan).*'numpy'"):
            resolve_backend(backend, metric)


def test_auto_says_once_that_a_user_metric_runs_on_numpy(rng, capsys, monkeypatch):
    from gpi.search import program

    monkeypatch.delenv("GPI_QUIET", raising=False)
    monkeypatch.setattr(program, "_announced", set())  # earlier tests said it already
    D = demos(rng)
    GPIPolicy(metric=Manhattan()).fit(D)
    GPIPolicy(metric=Manhattan()).fit(D)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "Manhattan" in ln]
    assert len(lines) == 1 and "numpy" in lines[0]


@pytest.mark.parametrize("name", sorted(USER_METRICS))
def test_save_refuses_a_user_metric_naming_it(rng, tmp_path, name):
    p = GPIPolicy(metric=USER_METRICS[name]()).fit(demos(rng))
    path = tmp_path / "p.npz"
    with pytest.raises(ValueError, match="Scaled|Manhattan"):
        p.save(path)
    assert not path.exists()


def test_load_never_substitutes_a_parent_class(rng, tmp_path):
    # a file that names a kind no built-in class has is refused, not read as a parent
    import json

    p = GPIPolicy(metric=Euclidean()).fit(demos(rng))
    p.save(tmp_path / "p.npz")
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["__meta_json__"].tobytes().decode())
    meta["fitted_metric"]["terms"][0]["metric"]["type"] = "manhattan"
    # re-signed, so the field check (not the checksum) is what refuses it
    from gpi.io import content_sha256

    meta.pop("sha256")
    meta["sha256"] = content_sha256({k: v for k, v in arrays.items() if k != "__meta_json__"}, meta)
    arrays["__meta_json__"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(tmp_path / "q.npz", **arrays)
    with pytest.raises(ValueError, match="unknown type 'manhattan'"):
        GPIPolicy.load(tmp_path / "q.npz")
    loaded = GPIPolicy.load(tmp_path / "p.npz")
    assert type(loaded.metric_.terms[0].metric) is Euclidean


class ManhattanEuclid(Euclidean):
    """L1 as a subclass of Euclidean: the closed form of its parent would be wrong."""

    def distance(self, a, b):
        return np.sum(np.abs(np.asarray(a) - np.asarray(b)), axis=-1)


def test_a_subclass_that_changes_distance_is_projected_on_its_own_distance(rng):
    """Checked against dense sampling along each polyline, not against numpy itself.
    Before: the numpy solver took `isinstance(m, Euclidean)` and projected L1 as
    Euclidean (explain's distance up to 0.85 above the true minimum, κ 25 steps off)."""
    D = demos(rng, E=4, T=30, n=2)
    pol = GPIPolicy(metric=ManhattanEuclid(), k=4, projection="curve", backend="numpy")
    pol.fit(D)
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    for x in rng.normal(0, 1, (25, 2)):
        e = pol.explain(x)
        for demo, dist, kappa in zip(e["demo"], e["distance"], e["index"]):
            P = D[int(demo)]
            dense = (P[:-1, None, :] + s[None] * (P[1:] - P[:-1])[:, None, :]).reshape(-1, 2)
            dd = np.abs(dense - x).sum(axis=1)
            assert dist <= dd.min() + 1e-6  # never above the sampled minimum (golden search)
            assert dist >= dd.min() - 1e-3  # and not below it by more than the sampling
            at = np.flatnonzero(dd <= dd.min() + 1e-6) / 2001.0  # κ of the minimum(s)
            assert np.min(np.abs(at - kappa)) < 0.01 or np.isclose(dist, dd.min(), atol=1e-6)
