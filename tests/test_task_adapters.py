"""The task commands act through their declarations: PushT's, Adroit's and robomimic's
adapters are `gpi.declared.DeclaredAdapter`s of the declarations their packages ship
(ALOHA's are tested in its environment, tests/test_aloha_task.py), and the declared
adapter's fast paths (one gather of an array observation, slices for contiguous
coordinates) give what its general path gives."""

from __future__ import annotations

import numpy as np
import pytest

from gpi.declared import DeclaredAdapter, Layout, read_state
from gpi.registry import task_spec
from gpi.spec import FrameDecl
from gpi.tasks.adroit.policy import adroit_adapter, adroit_declaration
from gpi.tasks.pusht import PushTAdapter
from gpi.tasks.pusht.adapter import pusht_declaration
from gpi.tasks.robomimic.policy import (
    ARM_PRESETS,
    ArmAdapter,
    arm_config_of_declaration,
    arm_declaration,
)

PUSHT_WIDTHS = {"agent": 2, "block": 3}


def _states(rng, n):
    return np.c_[rng.uniform(0, 512, (n, 4)), rng.uniform(0, 2 * np.pi, n)]


@pytest.mark.parametrize("frame", ["object", "world", "relative-action"])
def test_the_pusht_adapter_is_the_shipped_declaration(rng, frame):
    """PushTAdapter(frame) acts as a DeclaredAdapter of gpi/tasks/pusht/spec.toml in that
    frame: the same features, target positions and smoothing frame, bit for bit."""
    ad = PushTAdapter(frame)
    assert isinstance(ad, DeclaredAdapter)
    shipped = task_spec("pusht")
    assert ad.spec.state == shipped.state and ad.spec.action == shipped.action
    kind = "object" if frame == "object" else "world"
    assert ad.spec.frame.kind == kind
    plain = DeclaredAdapter(shipped.replace(frame=ad.spec.frame.to_dict()),
                            Layout.of(shipped, PUSHT_WIDTHS))  # fmt: skip
    X, u = _states(rng, 64), rng.normal(0, 20, (64, 2))
    np.testing.assert_array_equal(ad.features(X), plain.features(X))
    np.testing.assert_array_equal(ad.to_common(X, u), plain.to_common(X, u))
    if frame != "relative-action":  # which composes its own flows from the runtime's query
        np.testing.assert_array_equal(ad.env_action(X, u), plain.env_action(X, u))


def test_a_latent_pusht_state_is_declared_as_agent_and_latent(rng):
    """The pixel policies' states [agent, latent]: the world frame, the agent driven."""
    ad = PushTAdapter("world", state_dim=2 + 6)
    assert [p.name for p in ad.spec.state] == ["agent", "latent"]
    Z = np.c_[rng.uniform(0, 512, (5, 2)), rng.normal(size=(5, 6))]
    X, single = ad.observe(Z)
    np.testing.assert_array_equal(X, Z)
    assert not single
    u = rng.normal(size=(5, 2))
    np.testing.assert_array_equal(ad.env_action(X, u), np.clip(Z[:, :2] + u, 0, 512))
    with pytest.raises(ValueError, match="hold no block pose"):
        pusht_declaration("object", state_dim=8)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_one_gather_reads_what_the_parts_read(rng, dtype):
    """An array observation holding every part untransformed is read in one gather:
    read_state's values, for one observation and for a batch, any float dtype; other
    inputs take the general path."""
    ad = PushTAdapter("object")
    assert ad._gather is not None
    obs = _states(rng, 7).astype(dtype)
    X, single = ad.observe(obs)
    expected = read_state(ad.spec, {"state": obs}, "env", ad.layout)
    np.testing.assert_array_equal(X, expected)
    assert X.dtype == np.float64 and not single
    one, single = ad.observe(obs[3])
    np.testing.assert_array_equal(one, expected[3:4])
    assert single
    ints = np.arange(10).reshape(2, 5)  # general path: the same values
    np.testing.assert_array_equal(ad.observe(ints)[0], ints.astype(np.float64))
    np.testing.assert_array_equal(ad.observe({"state": obs})[0], expected)
    with pytest.raises(ValueError, match="takes coordinates"):
        ad.observe(obs[:, :3])  # too narrow: the general path names the problem


def test_a_gather_is_not_used_where_a_part_is_transformed():
    """LeRobot's PushT declaration reads the block from keypoints: no gather."""
    from importlib import resources

    from gpi.spec import TaskSpec

    with resources.as_file(resources.files("gpi.tasks.pusht") / "lerobot.toml") as f:
        spec = TaskSpec.from_toml(f)
    assert any(p.transform or p.obs_transform for p in spec.state)
    ad = DeclaredAdapter(spec, Layout.of(spec, PUSHT_WIDTHS))
    assert ad._gather is None


@pytest.mark.parametrize("task", ["door", "hammer", "pen", "relocate"])
def test_the_adroit_adapter_is_the_tasks_declaration(rng, task):
    """Observations standardised on the demos, actions clipped to [−1, 1], as the task's
    .toml declares; no demo point is drawn (the hand has more than 3 coordinates), so
    the runtime keeps no query for it and a recording draws no world curve."""
    spec = adroit_declaration(task)
    n = sum(len(p.index) for p in spec.state)
    mean, scale = rng.normal(size=n), rng.uniform(0.5, 2.0, n)
    ad = adroit_adapter(task, mean, scale)
    X = rng.normal(size=(4, n))
    np.testing.assert_array_equal(ad.features(X), (X - mean) / scale)
    u = rng.normal(0, 2, (4, len(spec.action.low)))
    np.testing.assert_array_equal(ad.env_action(X, u), np.clip(u, -1.0, 1.0))
    assert not ad.draws_world_points and not ad.needs_query


def test_a_recording_draws_no_world_curve_where_no_point_is_drawn(rng):
    """Adapter.curves stacked world_point's Nones into a "world" curve when the robot
    part had more than 3 coordinates (a declared hand's); now it draws none."""
    from gpi.policy import GPIPolicy

    spec = adroit_declaration("pen")
    n = sum(len(p.index) for p in spec.state)
    layout = Layout.indexed(spec)
    ad = DeclaredAdapter(spec, layout, standard=(np.zeros(n), np.ones(n)))
    m = len(spec.action.low)
    policy = GPIPolicy(k=1, actuated=list(range(m))).fit(
        [rng.normal(size=(20, n))], [rng.normal(size=(20, m))]
    )
    assert "world" not in ad.curves(np.zeros(n), policy, np.arange(5, 10))


@pytest.mark.parametrize("task", ["lift", "can", "square"])
@pytest.mark.parametrize("frame", ["world", "object", "object_pose"])
def test_the_arm_adapter_is_the_tasks_declaration_in_the_configs_frame(task, frame):
    """robomimic's adapter declares the task's .toml with the config's attraction frame
    and GPI parameters (λ2 is the config's, not the file's)."""
    cfg = ARM_PRESETS[task].replace(attraction_frame=frame, lambda2=0.37)
    spec = arm_declaration(task, cfg)
    assert spec.gpi.lambda2 == 0.37
    ad = ArmAdapter(task, cfg)
    assert isinstance(ad, DeclaredAdapter) and ad.needs_query
    if frame == "world":
        assert spec.frame == FrameDecl(kind="world") and not ad.attraction_frame
    else:
        assert ad.attraction_frame and spec.frame.grasp_action == 6
        assert spec.frame.rotation == (frame == "object_pose")
        assert arm_config_of_declaration(task, spec).attraction_frame == frame


def test_the_task_presets_are_read_from_their_declarations():
    """Each task's preset is what its shipped declaration says (one source): the
    values the tune sweeps chose (docs/sweeps), read back through each task's
    config_of_declaration."""
    from gpi.tasks.aloha.policy import ALOHA_PRESETS
    from gpi.tasks.pusht import PUSHT_PRESETS

    human, generated = PUSHT_PRESETS["human"], PUSHT_PRESETS["generated"]
    assert (human.gpi.k, human.gpi.beta, human.gpi.runtime.commit_margin) == (5, 3.0, 0.2)
    assert (generated.gpi.k, generated.gpi.beta, generated.stop_at_end) == (3, 10.0, True)
    from gpi.tasks.adroit.policy import ADROIT_PRESETS

    assert (ADROIT_PRESETS["door"].gpi.k, ADROIT_PRESETS["door"].gpi.beta) == (5, 0.3)
    assert ADROIT_PRESETS["pen"].gpi.k == 1
    can, square = ARM_PRESETS["can"], ARM_PRESETS["square"]
    assert (can.attraction_frame, can.relative_quat, can.gpi.stationary_tol) == (
        "object",
        "off",
        0.2,
    )
    assert (square.attraction_frame, square.relative_quat, square.gpi.k) == (
        "object_pose",
        "chord",
        1,
    )
    assert (square.gpi.lambda2_rotation, square.gpi.runtime.stall_steps) == (0.5, 5)
    assert ARM_PRESETS["lift"].attraction_frame == "world"
    tc, ins = ALOHA_PRESETS["transfer-cube"], ALOHA_PRESETS["insertion"]
    assert (tc.frame, tc.object_weight, tc.gpi.k, tc.gpi.runtime.horizon) == (
        "object",
        30.0,
        2,
        100,
    )
    assert (ins.object_weight, ins.gpi.lambda2, ins.gpi.k) == (3.0, 0.5, 3)


def test_a_declaration_that_is_not_the_tasks_is_refused_as_its_preset():
    """A term the task's metric has no place for is named, not dropped."""
    from gpi.tasks.adroit.policy import adroit_config_of_declaration
    from gpi.tasks.pusht.config import pusht_config_of_declaration
    from gpi.tasks.robomimic.policy import arm_config_of_declaration

    spec = task_spec("pusht")
    with pytest.raises(ValueError, match="a PushT declaration weighs"):
        pusht_config_of_declaration(spec.replace(metric=[t.to_dict() for t in spec.metric[:2]]))
    door = adroit_declaration("door")
    with pytest.raises(ValueError, match="an Adroit declaration weighs the hand"):
        adroit_config_of_declaration(door.replace(metric=[{"part": "hand", "weight": 2.0},
                                                          {"part": "door"}]))  # fmt: skip
    lift = arm_declaration("lift", ARM_PRESETS["lift"])
    with pytest.raises(ValueError, match="the eef position's term weighs 1"):
        arm_config_of_declaration("lift", lift.replace(metric=[
            {**t.to_dict(), "weight": 2.0} if i == 0 else t.to_dict()
            for i, t in enumerate(lift.metric)]))  # fmt: skip
