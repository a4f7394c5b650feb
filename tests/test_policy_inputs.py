"""What the policy and the runtime do with their inputs: queries checked as `act`
checks them, edited policy files refused, λ2 stability, float32 storage far from the
origin, quaternions off unit, the step unit under any metric, wrapped angle tangents,
parameters that round-trip; each test failed before its fix."""

import json

import numpy as np
import pytest

from gpi import Angle, Cosine, Euclidean, GPIPolicy, Quaternion, StateMetric, Term
from gpi.flows import Exponential
from gpi.policy import NotFittedError
from gpi.runtime import RuntimeOptions
from gpi.search import numba_available

BACKENDS = ["numpy", "tree"] + (["brute", "blocks"] if numba_available() else [])


def walk_demos(rng, E=4, T=20, n=2, offset=0.0):
    return [np.cumsum(rng.normal(0, 0.1, (T, n)), axis=0) + rng.normal(0, 1, n) + offset
            for _ in range(E)]  # fmt: skip


# -- 1. query() and search() check their input ------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
def test_query_and_search_check_their_input_as_act_does(rng, backend):
    p = GPIPolicy(backend=backend)
    with pytest.raises(NotFittedError):
        p.query(np.zeros((1, 2)))
    with pytest.raises(NotFittedError):
        p.search(np.zeros((1, 2)))
    p.fit(walk_demos(rng))
    for call in (p.query, p.search):
        with pytest.raises(ValueError, match=r"expected shape \(B, 2\), got \(1, 3\)"):
            call(np.zeros((1, 3)))
        with pytest.raises(ValueError, match="contains NaN or inf"):
            call(np.array([[np.nan, 0.0]]))


# -- 2. load validates the file ----------------------------------------------------------
def _edit(src, dst, edit_meta=None, edit_arrays=None):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["__meta_json__"].tobytes().decode())
    if edit_meta:
        edit_meta(meta)
    if edit_arrays:
        edit_arrays(arrays)
    arrays["__meta_json__"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(dst, **arrays)
    return dst


EDITS = {
    "actuated-short": (lambda m: m.update(actuated=[0]), None),
    "actuated-range": (lambda m: m.update(actuated=[0, 7]), None),
    "actuated-repeat": (lambda m: m.update(actuated=[1, 1]), None),
    "actuated-type": (lambda m: m.update(actuated="01"), None),
    "unit-negative": (lambda m: m.update(distance_unit_=-1), None),
    "unit-missing": (lambda m: m.pop("distance_unit_"), None),
    "params-missing": (lambda m: m.pop("params"), None),
    "params-bad-k": (lambda m: m["params"].update(k=0), None),
    "params-unknown": (lambda m: m["params"].update(colour="red"), None),
    "metric-bad": (lambda m: m.update(fitted_metric={"type": "nope"}), None),
    "metric-dim": (
        lambda m: m.update(
            fitted_metric=StateMetric([Term("a", (0, 1, 2), Euclidean())], 3).to_dict()
        ),
        None,
    ),
    "derived-type": (lambda m: m.update(derived_actions="yes"), None),
    "actions-cut": (None, lambda a: a.update(actions=a["actions"][:10])),
    "actions-nan": (None, lambda a: a["actions"].__setitem__((3, 0), np.nan)),
    "states-1d": (None, lambda a: a.update(states=a["states"][:, 0])),
    "ends-unordered": (None, lambda a: a.update(ends=a["ends"][::-1].copy())),
    "ends-short": (None, lambda a: a.update(ends=a["ends"][:-1])),
    "ends-missing": (None, lambda a: a.pop("ends")),
    "ends-float": (None, lambda a: a.update(ends=a["ends"].astype(float))),
}


@pytest.mark.parametrize("name", list(EDITS))
def test_load_refuses_an_edited_file_naming_the_file_and_the_field(rng, tmp_path, name):
    src = tmp_path / "p.npz"
    GPIPolicy().fit(walk_demos(rng)).save(src)
    bad = _edit(src, tmp_path / f"{name}.npz", *EDITS[name])
    with pytest.raises(ValueError, match=f"{name}.npz") as err:
        GPIPolicy.load(bad)
    assert "field" in str(err.value) or "format" in str(err.value) or "readable" in str(err.value)


def test_load_refuses_a_header_that_is_not_json(rng, tmp_path):
    src = tmp_path / "p.npz"
    GPIPolicy().fit(walk_demos(rng)).save(src)
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["__meta_json__"] = np.frombuffer(b"{not json", np.uint8)
    np.savez(tmp_path / "h.npz", **arrays)
    with pytest.raises(ValueError, match="h.npz: not a readable gpi policy file"):
        GPIPolicy.load(tmp_path / "h.npz")


def test_a_valid_file_still_loads_and_acts_the_same(rng, tmp_path):
    p = GPIPolicy(k=2).fit(walk_demos(rng))
    p.save(tmp_path / "p.npz")
    q = GPIPolicy.load(tmp_path / "p.npz")
    x = rng.normal(size=2)
    assert np.array_equal(p.act(x), q.act(x))


# -- 3. λ2 >= 2 is refused where actions displace the state -------------------------------
def test_lambda2_at_or_beyond_two_raises_unless_opted_out(rng):
    demos = walk_demos(rng)
    for bad in (2.0, 3.0, Exponential(0.5, 2.5, 1.0)):
        with pytest.raises(ValueError, match="stable only for 0 <= lambda2 < 2"):
            GPIPolicy(lambda2=bad).fit(demos)
    GPIPolicy(lambda2=0.0).fit(demos)  # progression only: allowed
    GPIPolicy(lambda2=1.99).fit(demos)
    GPIPolicy(lambda2=3.0, check_stability=False).fit(demos)


# -- 4. float32 far from the origin --------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
def test_demos_far_from_the_origin_act_as_in_float64(rng, backend):
    demos = walk_demos(rng, offset=1e8)
    x = demos[1][5] + 0.05
    want = GPIPolicy(backend=backend, precision="float64").fit(demos).act(x)
    p = GPIPolicy(backend=backend).fit(demos)
    assert p.precision_ == "float64"  # float32 cannot hold them
    assert np.allclose(p.act(x), want, atol=1e-9)
    near = GPIPolicy(backend=backend).fit(walk_demos(rng))
    assert near.precision_ == "float32"


@pytest.mark.parametrize("backend", BACKENDS)
def test_states_beyond_float32_range_are_stored_in_float64(rng, backend):
    demos = [d * 1e39 for d in walk_demos(rng)]
    p = GPIPolicy(backend=backend, lambda2=0.0).fit(demos)
    assert p.precision_ == "float64"
    assert np.all(np.isfinite(p.act(demos[0][3])))


# -- 5. quaternions are unit ---------------------------------------------------------------
def quat_metric():
    return StateMetric(
        [
            Term("p", (0, 1), Euclidean(), 1.0, "robot"),
            Term("q", (2, 3, 4, 5), Quaternion(), 1.0, "env"),
        ],
        6,
    )


def quat_demos(rng):
    out = []
    for _ in range(3):
        d = np.cumsum(rng.normal(0, 0.1, (15, 6)), axis=0)
        d[:, 2:] /= np.linalg.norm(d[:, 2:], axis=1, keepdims=True)
        out.append(d)
    return out


def test_quaternions_off_unit_are_normalised_and_far_off_or_zero_raise(rng):
    demos = quat_demos(rng)
    p = GPIPolicy(metric=quat_metric(), actuated=[0, 1], backend="numpy").fit(demos)
    x = demos[0][4].copy()
    y = x.copy()
    y[2:] *= 1.0005  # within the tolerance: the same query
    assert np.allclose(p.act(y), p.act(x))
    zero = x.copy()
    zero[2:] = 0.0
    with pytest.raises(ValueError, match="quaternions must be unit"):
        p.act(zero)
    bad = [d.copy() for d in demos]
    bad[1][3, 2:] *= 2.0
    with pytest.raises(ValueError, match="demo states, term 'q': quaternions must be unit"):
        GPIPolicy(metric=quat_metric(), actuated=[0, 1], backend="numpy").fit(bad)


# -- 6. "step" under a cosine term ---------------------------------------------------------
def test_step_unit_is_the_median_step_under_a_cosine_metric(rng):
    m = StateMetric(
        [Term("a", (0, 1), Euclidean(), 1.0, "robot"), Term("z", (2, 3, 4), Cosine(), 1.0, "env")],
        5,
    )
    demos = walk_demos(rng, n=5)
    p = GPIPolicy(metric=m, actuated=[0, 1], backend="numpy").fit(demos)
    steps = np.concatenate([m.distance(d[:-1], d[1:]) for d in demos])
    assert p.distance_unit_ == pytest.approx(np.median(steps), rel=1e-5)
    assert p.distance_unit_ != 1.0


# -- 7. derived tangents wrap angles --------------------------------------------------------
def test_derived_tangents_wrap_on_an_actuated_angle():
    theta = np.mod(np.linspace(3.0, 3.4, 9) + np.pi, 2 * np.pi) - np.pi  # crosses +π
    demo = np.c_[np.linspace(0, 1, 9), theta]
    m = StateMetric(
        [Term("x", (0,), Euclidean(), 1.0, "robot"), Term("t", (1,), Angle(), 1.0, "robot")], 2
    )
    p = GPIPolicy(metric=m, backend="numpy").fit([demo])
    tangents = p.tangents_[:-1, 1]
    assert np.allclose(tangents, 0.05, atol=1e-6)  # not ≈ −2π where it crosses


# -- 9. subsample: a fraction, or a count, never confused --------------------------------------
def test_subsample_one_and_one_point_zero_cannot_be_confused():
    with pytest.raises(ValueError, match="use subsample_count"):
        RuntimeOptions(subsample=1)
    assert RuntimeOptions(subsample=1.0).subsample == 1.0
    assert RuntimeOptions(subsample_count=1).subsample_count == 1
    with pytest.raises(ValueError, match="not both"):
        RuntimeOptions(subsample=0.5, subsample_count=3)


# -- 10. presets are not shared objects ---------------------------------------------------------
def test_adroit_presets_are_independent_and_frozen():
    pytest.importorskip("gymnasium")
    from dataclasses import FrozenInstanceError

    from gpi.tasks.adroit import ADROIT_PRESETS

    assert ADROIT_PRESETS["door"] is not ADROIT_PRESETS["relocate"]
    with pytest.raises(FrozenInstanceError):
        ADROIT_PRESETS["door"].k = 1


# -- the estimator contract ----------------------------------------------------------------------
def test_get_params_round_trips_and_init_only_stores(rng):
    p = GPIPolicy(k=2, lambda1=Exponential(1, 0, 5), metric=Euclidean())
    q = GPIPolicy(**p.get_params())
    assert q.get_params() == p.get_params()
    GPIPolicy(k=0)  # stored, not checked ...
    with pytest.raises(ValueError, match="k: expected an integer"):
        GPIPolicy(k=0).fit(walk_demos(rng))  # ... until fit


@pytest.mark.parametrize("backend", BACKENDS)
def test_set_params_after_fit_takes_effect_on_every_backend(rng, backend):
    demos = walk_demos(rng, E=6)
    x = demos[2][7] + 0.2
    p = GPIPolicy(k=1, backend=backend).fit(demos)
    for change in (dict(k=4), dict(lambda1=0.3, lambda2=1.2), dict(beta=5.0),
                   dict(projection="sample"), dict(stop_at_end=False)):  # fmt: skip
        p.set_params(**change)
        want = GPIPolicy(**p.get_params()).fit(demos).act(x)
        assert np.allclose(p.act(x), want, atol=1e-12), change
        assert np.allclose(p.act_batch(x[None])[0], want, atol=1e-12), change
    with pytest.raises(ValueError, match="unknown parameter"):
        p.set_params(kk=1)
    with pytest.raises(ValueError, match="k: expected"):
        p.set_params(k=0)
    assert p.k == 4  # a refused change leaves the policy as it was


# -- 8. PushT: smoothing mixes world displacements ------------------------------------------
def test_pusht_relative_frame_smooths_in_one_frame(rng):
    from gpi.tasks.pusht import PushTAdapter, PushTConfig, PushTController, build_pusht_policy

    states, targets = [], []
    for _ in range(4):
        s = np.c_[
            rng.uniform(100, 400, (30, 4)) + np.cumsum(rng.normal(0, 3, (30, 4)), 0),
            rng.uniform(-3, 3) + np.cumsum(rng.normal(0, 0.05, 30)),
        ]
        states.append(s)
        targets.append(s[:, :2] + rng.normal(0, 10, (30, 2)))
    cfg = PushTConfig().replace(frame="relative", k=2, lambda2=0.5).replace(smoothing=0.5)
    policy = build_pusht_policy(cfg, states, targets)
    ctl = PushTController(policy, cfg)
    ctl.reset(seed=0)
    ad = PushTAdapter("relative")
    obs = [states[1][4] + [3, -2, 1, 1, 0.0], states[2][9].copy()]
    obs[1][4] = obs[0][4] + 1.2  # the block turned a lot between the two steps
    world = []
    for o in obs:
        f = ad.features(o)
        world.append(ad.velocity_to_world(o, policy.act(f)))
    got = ctl.act(obs[0]), ctl.act(obs[1])
    want0 = np.clip(obs[0][:2] + world[0], 0, 512)
    want1 = np.clip(obs[1][:2] + 0.5 * world[1] + 0.5 * world[0], 0, 512)
    assert np.allclose(got[0], want0) and np.allclose(got[1], want1)
