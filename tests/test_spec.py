"""Task declarations (gpi.spec.TaskSpec) and the declared GPI controller (gpi.declared).

The PushT declaration below is written from docs/own-robot.md alone; fitted on the
PushT zarr it must act as `gpi eval pusht --demos human` does, bit for bit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import gpi
from conftest import npz_keys
from gpi.declared import DeclaredAdapter, Layout, fit_declared, load_declared, save_declared
from gpi.spec import SpecError, TaskSpec, loads_toml

ROOT = Path(__file__).resolve().parents[1]
PUSHT_ZARR = ROOT.parent / "shared" / "data" / "pusht" / "pusht_cchi_v7_replay.zarr"

# as docs/own-robot.md writes it for the PushT zarr (its key "state" is agent x, y,
# block x, y, θ), with GPI's tuned PushT parameters
PUSHT_DECLARATION = """
name = "pusht"
stop_at_end = false

[[state]]
name = "agent"
key = "state"
kind = "position"
index = [0, 1]

[[state]]
name = "block"
key = "state"
kind = "pose2d"
index = [2, 3, 4]

[action]
kind = "target"
drives = ["agent"]
low = [0.0, 0.0]
high = [512.0, 512.0]

[frame]
kind = "object"
object = "block"

[[metric]]
part = "agent"
scale = 512.0

[[metric]]
part = "block"
coords = "position"
scale = 512.0

[[metric]]
part = "block"
coords = "angle"
metric = "angle"
weight = 2.0
scale = "pi"

[gpi]
k = 3
beta = 10.0
lambda1 = 1.5
lambda2 = 1.9

[gpi.runtime]
noise_scale = 512.0
suppress_steps = 2

[env]
id = "gym_pusht/PushT-v0"
kwargs = { obs_type = "state" }
max_steps = 300
"""

needs_pusht_zarr = pytest.mark.skipif(not PUSHT_ZARR.exists(), reason="no ../shared PushT zarr")


# -- the declaration: TOML, defaults, checks ----------------------------------------------
def test_a_declaration_round_trips_through_toml(tmp_path):
    spec = TaskSpec.from_dict(loads_toml(PUSHT_DECLARATION))
    assert spec.frame.robot == "agent"  # defaulted: the action's driven part
    assert spec.gpi.beta == 10.0 and spec.gpi.runtime.suppress_steps == 2
    assert spec.metric[2].scale == np.pi
    path = spec.save(tmp_path / "s.toml")
    assert TaskSpec.from_toml(path) == spec
    assert TaskSpec.from_toml(tmp_path / "s.toml").to_dict() == spec.to_dict()
    # every field has a default
    assert TaskSpec.from_dict({}) == TaskSpec()


def test_the_rotation_gain_round_trips_and_is_checked(tmp_path):
    """[gpi] lambda2_rotation is written only where set, read back equal, and a bad
    value is refused by name."""
    spec = TaskSpec.from_dict(loads_toml(PUSHT_DECLARATION))
    assert spec.gpi.lambda2_rotation is None and "lambda2_rotation" not in spec.to_toml()
    turned = spec.replace(lambda2_rotation=0.5)
    assert TaskSpec.from_toml(turned.save(tmp_path / "s.toml")).gpi.lambda2_rotation == 0.5
    bad = tmp_path / "bad.toml"
    bad.write_text(turned.to_toml().replace("lambda2_rotation = 0.5", "lambda2_rotation = -0.5"))
    with pytest.raises(SpecError, match="lambda2_rotation"):
        TaskSpec.from_toml(bad)


def test_the_shipped_pusht_declarations_are_the_presets():
    """spec.toml is the human demos' default (the `human` preset), generated.toml the
    default policy's (`generated`, fitted with the generated demos appended)."""
    from gpi.registry import task_spec
    from gpi.tasks.pusht import PUSHT_PRESETS

    generated = TaskSpec.from_toml(ROOT / "src" / "gpi" / "tasks" / "pusht" / "generated.toml")
    for spec, name in ((task_spec("pusht"), "human"), (generated, "generated")):
        preset = PUSHT_PRESETS[name]
        assert spec.gpi == preset.gpi and spec.stop_at_end == preset.stop_at_end, name
        assert [t.weight for t in spec.metric] == [preset.w_agent, preset.w_block,
                                                   preset.w_angle], name  # fmt: skip


@pytest.mark.parametrize(
    "change, message",
    [
        ({"name": ""}, r"name: expected a non-empty string, got ''"),
        ({"state": [{"name": "a", "kind": "pose"}]}, r"state.a.kind: expected one of .*'pose'"),
        ({"state": [{"name": "a", "kind": "pose2d", "index": [0, 1]}]},
         r"state.a.index: a pose2d part has 3 coordinates, got \[0, 1\]"),
        ({"state": [{"name": "a", "index": [0, 0]}]}, r"state.a.index: repeated indices"),
        ({"action": {"kind": "torque"}},
         r"action.kind: expected one of \('target', 'delta', 'force'\)"),
        ({"action": {"drives": ["arm"]}}, r"action.drives: names no state part .*'arm'"),
        ({"action": {"low": [0, 0], "high": [1]}}, r"action.low, action.high: .*\[0.0, 0.0\]"),
        ({"frame": {"kind": "object"}}, r"frame.object: the object frame needs"),
        ({"frame": {"kind": "object", "object": "state"}},
         r"frame.object: the object part is a pose2d, pose3d or position"),
        ({"metric": [{"part": "state", "weight": -1}]}, r"metric\[state\].weight: .*> 0, got -1"),
        ({"metric": [{"part": "state", "coords": "angle"}]},
         r"metric\[state\].coords: a vector part offers \('all',\), got 'angle'"),
        ({"gpi": {"k": 0}}, r"gpi: k: expected an integer >= 1, got 0"),
        ({"gpi": {"runtime": {"horizon": 0}}}, r"gpi.runtime.horizon: expected an integer"),
        ({"gpi": {"kk": 1}}, r"gpi: .*unknown keys \['kk'\]"),
        ({"success": {"kind": "always"}}, r"success.kind: expected one of .*'always'"),
        ({"env": {"max_steps": 0}}, r"env.max_steps: expected an integer >= 1, got 0"),
        ({"colour": "red"}, r"spec: unknown field\(s\) \['colour'\]"),
        ({"stop_at_end": "yes"}, r"stop_at_end: expected true or false, got 'yes'"),
    ],
)  # fmt: skip
def test_a_bad_field_is_named_with_what_was_given(change, message):
    with pytest.raises(SpecError, match=message):
        TaskSpec.from_dict(change)


def test_a_bad_toml_file_is_named(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[gpi\nk = 1")
    with pytest.raises(SpecError, match=r"bad.toml: not valid TOML"):
        TaskSpec.from_toml(bad)
    bad.write_text("[gpi]\nk = 0\n")
    with pytest.raises(SpecError, match=r"bad.toml: gpi: k: expected an integer >= 1, got 0"):
        TaskSpec.from_toml(bad)
    with pytest.raises(SpecError, match="cannot read"):
        TaskSpec.from_toml(tmp_path / "none.toml")


# -- the object frame (appendix C.1) ------------------------------------------------------
def _toy_demos(rng, n=6, T=40):
    """Demos of a pusher approaching a box from its side, in many box poses."""
    eps = []
    for _ in range(n):
        box = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi)]
        start = np.array([-1.0, 0.3]) + rng.normal(0, 0.05, 2)
        local = start + np.linspace(0, 1, T)[:, None] * (np.array([-0.2, 0.0]) - start)
        c, s = np.cos(box[2]), np.sin(box[2])
        world = local @ np.array([[c, s], [-s, c]]) + box[:2]
        states = np.concatenate([world, np.repeat(box[None], T, 0)], axis=1)
        actions = np.vstack([world[1:], world[-1:]])
        eps.append({"s": states, "a": actions})
    return eps


def _toy_spec(frame: str) -> TaskSpec:
    d = {
        "state": [{"name": "pusher", "key": "s", "kind": "position", "index": [0, 1]},
                  {"name": "box", "key": "s", "kind": "pose2d", "index": [2, 3, 4]}],
        "action": {"key": "a", "kind": "target", "drives": ["pusher"]},
        "frame": {"kind": frame, "object": "box"} if frame == "object" else {"kind": frame},
        "metric": [{"part": "pusher"}, {"part": "box", "coords": "angle", "metric": "angle"}],
    }  # fmt: skip
    return TaskSpec.from_dict(d)


def _write_npz(tmp_path, eps):
    from gpi.data.gpi_npz import write_gpi_npz
    from gpi.data.types import DemoSet

    demos = DemoSet([e["s"] for e in eps], [e["a"] for e in eps], "gpi-npz", "toy")
    return write_gpi_npz(demos, tmp_path / "toy.npz")


def test_the_object_frame_moves_the_action_with_the_object(tmp_path):
    """Moving the box and the pusher by one rigid motion moves the target by it: the
    demos adapt to where the box is (appendix C.1). In the world frame they do not."""
    rng = np.random.default_rng(0)
    data = _write_npz(tmp_path, _toy_demos(rng))
    for frame, equivariant in (("object", True), ("world", False)):
        # the npz reader names the state "observations"
        spec = _toy_spec(frame)
        spec = npz_keys(spec)
        ctl = fit_declared(data, spec)
        x = np.r_[0.2, -0.4, 0.1, 0.2, 0.7]
        phi, t = 1.1, np.array([0.5, -0.3])
        R = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        y = np.r_[R @ x[:2] + t, R @ x[2:4] + t, x[4] + phi]
        a, b = ctl.act(x), ctl.act(y)
        moved = np.allclose(b, R @ a + t, atol=1e-9)
        assert moved == equivariant, (frame, a, b, R @ a + t)


def test_the_policy_acts_toward_the_demo_it_is_on(tmp_path):
    """On a demo state, in the object frame, the target is that demo's next state
    (progression along it, no attraction on the curve)."""
    rng = np.random.default_rng(1)
    eps = _toy_demos(rng)
    spec = _toy_spec("object")
    spec = npz_keys(spec, k=1, projection="sample", stop_at_end=False)
    ctl = fit_declared(_write_npz(tmp_path, eps), spec)
    x = eps[2]["s"][10].astype(np.float32).astype(np.float64)  # as the file stores it
    np.testing.assert_allclose(ctl.act(x), eps[2]["a"][10], atol=1e-5)


# -- PushT through the declaration --------------------------------------------------------
@pytest.fixture(scope="module")
def pusht_declared(tmp_path_factory):
    if not PUSHT_ZARR.exists():
        pytest.skip("no ../shared PushT zarr")
    folder = tmp_path_factory.mktemp("decl")
    (folder / "pusht.toml").write_text(PUSHT_DECLARATION)
    from gpi.cli import main

    out = folder / "policy.npz"
    argv = ["fit", "--data", str(PUSHT_ZARR), "--spec", str(folder / "pusht.toml"), "--out",
            str(out)]  # fmt: skip
    assert main(argv) == 0
    return out


def test_the_declared_pusht_policy_acts_as_the_pusht_task_does(pusht_declared):
    """The same demos, metric, parameters and frame as `gpi eval pusht --demos human`
    (the tuned preset): the same actions, bit for bit, step after step (suppression
    keeps state across steps)."""
    from gpi.data.pusht import load_pusht_lowdim
    from gpi.tasks.pusht import PUSHT_PRESETS, build_pusht_policy
    from gpi.tasks.pusht.controller import PushTController

    cfg = PUSHT_PRESETS["tuned"]
    ref = PushTController(build_pusht_policy(cfg, *load_pusht_lowdim(None)), cfg, n_envs=2)
    ctl = gpi.load(pusht_declared, n_envs=2)
    assert isinstance(ctl, gpi.GPIController) and type(ctl.adapter_) is DeclaredAdapter
    rng = np.random.default_rng(0)
    ctl.reset(seed=[3, 4])
    ref.reset(seed=[3, 4])
    for _ in range(30):
        X = np.c_[rng.uniform(50, 450, (2, 2)), rng.uniform(100, 400, (2, 2)),
                  rng.uniform(0, 2 * np.pi, 2)]  # fmt: skip
        np.testing.assert_array_equal(ctl.act(X), ref.act(X))
    x = X[0]
    assert ctl.explain(x)["weight"].tolist() == ref.explain(x)["weight"].tolist()


def test_env_eval_of_the_declared_pusht_policy_is_the_task_commands_dp(pusht_declared, tmp_path):
    """`gpi eval env:gym_pusht/PushT-v0 --policy-file F` on the dp protocol: per episode
    what `gpi eval pusht --demos human` gives with the same parameters (the declaration
    is the `tuned` preset's, as the docs write it)."""
    pytest.importorskip("gym_pusht")
    from gpi.cli import main

    out, ref = tmp_path / "r.json", tmp_path / "ref.json"
    argv = ["eval", "env:gym_pusht/PushT-v0", "--policy-file", str(pusht_declared),
            "--protocol", "dp", "--workers", "2", "--out", str(out), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    assert main(["eval", "pusht", "--demos", "human", "--preset", "tuned", "--protocol", "dp",
                 "--workers", "2", "--out", str(ref), "--quiet"]) == 0  # fmt: skip
    mine, theirs = json.loads(out.read_text()), json.loads(ref.read_text())
    keys = ("seed", "policy_seed", "max_reward", "success", "steps")
    assert mine["protocol"] == "dp" and mine["task"] == "env:gym_pusht/PushT-v0"
    assert [{k: e[k] for k in keys} for e in mine["per_episode"]] == [
        {k: e[k] for k in keys} for e in theirs["per_episode"]
    ]
    assert theirs["pc_success"] == 70.0  # the tuned preset's committed dp row, before issue 40


def test_a_lerobot_batch_reads_the_block_from_its_keypoints(pusht_declared, tmp_path):
    """The env side of a declaration: LeRobot's PushT gives the agent alone under
    observation.state and the block as 8 keypoints; the declared transform fits the
    pose, and the controller acts as on gym-pusht's state."""
    pytest.importorskip("gym_pusht")
    import gymnasium as gym

    policy, spec, adapter = load_declared(pusht_declared)
    # the env side of the shipped LeRobot declaration, over the same fitted demos
    shipped = TaskSpec.from_toml(ROOT / "src" / "gpi" / "tasks" / "pusht" / "lerobot.toml")
    lerobot_spec = spec.replace(state=[
        {**p.to_dict(), **{k: v for k, v in q.to_dict().items()
                           if k in ("obs_key", "obs_transform", "reference")}}
        for p, q in zip(spec.state, shipped.state)
    ])  # fmt: skip
    ctl = gpi.GPIController(policy, DeclaredAdapter(lerobot_spec, adapter.layout))
    ref = gpi.load(pusht_declared)
    env = gym.make("gym_pusht/PushT-v0", obs_type="environment_state_agent_pos")
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        u = env.unwrapped
        state = np.r_[u.agent.position, u.block.position, u.block.angle % (2 * np.pi)]
        batch = {"observation.state": obs["agent_pos"][None].astype(np.float32),
                 "observation.environment_state": obs["environment_state"][None]}  # fmt: skip
        ctl.reset(seed=0)
        ref.reset(seed=0)
        np.testing.assert_allclose(ctl.act(batch)[0], ref.act(state), atol=1e-3)
    env.close()


def test_a_state_part_missing_from_the_observation_is_named(pusht_declared):
    ctl = gpi.load(pusht_declared)
    ctl.reset()
    with pytest.raises(ValueError, match=r"no key 'state' for state part 'agent'"):
        ctl.act({"pixels": np.zeros((1, 5))})
    with pytest.raises(ValueError, match=r"takes coordinates \[2, 3, 4\] of 'state'"):
        ctl.act(np.zeros(3))


def test_gpi_load_refuses_a_file_without_a_declaration(tmp_path):
    p = gpi.GPIPolicy().fit([np.cumsum(np.ones((5, 2)), 0)])
    p.save(tmp_path / "p.npz")
    with pytest.raises(ValueError, match="not a policy file of a declared task"):
        gpi.load(tmp_path / "p.npz")


def test_layout_widths():
    spec = TaskSpec.from_dict(loads_toml(PUSHT_DECLARATION))
    lay = Layout.of(spec, {"agent": 2, "block": 3})
    assert lay.dim == 5 and lay.idx("block").tolist() == [2, 3, 4]
    with pytest.raises(SpecError, match="frame: a pose2d object frame moves a 2-D position"):
        DeclaredAdapter(spec, Layout.of(spec, {"agent": 3, "block": 3}))


def test_save_declared_refuses_a_controller_without_a_declaration(tmp_path):
    ctl = gpi.GPIController(gpi.GPIPolicy().fit([np.cumsum(np.ones((5, 2)), 0)]))
    with pytest.raises(ValueError, match="not fitted from a declaration"):
        save_declared(tmp_path / "p.npz", ctl)
    assert not (tmp_path / "p.npz").exists()


def test_the_pages_declaration_is_the_shipped_lerobot_one():
    """docs/own-robot.md's example is src/gpi/tasks/pusht/lerobot.toml, field for field."""
    page = (ROOT / "docs" / "own-robot.md").read_text()
    block = page.split("```toml\n", 1)[1].split("```", 1)[0]
    shipped = TaskSpec.from_toml(ROOT / "src" / "gpi" / "tasks" / "pusht" / "lerobot.toml")
    assert TaskSpec.from_dict(loads_toml(block)) == shipped


def test_float32_io_passes_observations_and_actions_through_float32():
    """`--io-dtype float32` (LeRobot's tensors): what the controller sees and what the
    env executes are float32 values; float64 leaves them as they are."""
    pytest.importorskip("gym_pusht")
    from gpi.eval.gym_env import GymEpisodeEnv, make_gym_env

    seen = []
    for io in ("float64", "float32"):
        env = GymEpisodeEnv(lambda: make_gym_env("gym_pusht/PushT-v0", render=False), 1,
                            io_dtype=io)  # fmt: skip
        env.reset(0, 5)
        obs = env.observations()
        action = np.array([[100.123456789, 200.987654321]])
        env.step(action, np.array([True]))
        seen.append((obs, env.vec.envs[0].unwrapped.agent.position))
    f64, f32 = seen[0][0], seen[1][0]
    assert f32.dtype == np.float64 and np.array_equal(f32, f64.astype(np.float32))
    with pytest.raises(ValueError, match="io_dtype"):
        GymEpisodeEnv(lambda: make_gym_env("gym_pusht/PushT-v0", render=False), 1,
                      io_dtype="half")  # fmt: skip


def test_every_shipped_declaration_reads_and_names_a_registered_env():
    """The benchmarks' declarations (package data: the wheel carries them) parse, and the
    env each names is one its task registers (so `gpi eval env:` finds its protocols)."""
    from gpi.registry import task_for_env

    files = sorted((ROOT / "src" / "gpi" / "tasks").rglob("*.toml"))
    assert len(files) >= 8
    for f in files:
        spec = TaskSpec.from_toml(f)
        assert TaskSpec.from_dict(loads_toml(spec.to_toml())) == spec, f
        assert task_for_env(spec.env.id) is not None, (f, spec.env.id)


def test_key_aliases_read_a_file_that_names_the_keys_otherwise(tmp_path):
    """The zarr's "state" / "action" are a gpi-npz file's "observations" / "actions": with
    `key_aliases` one declaration reads both (the generated demos beside the human ones,
    `gpi fit --extra-data`); without, the missing key is named."""
    from gpi.data.gpi_npz import write_gpi_npz
    from gpi.data.types import DataError, DemoSet
    from gpi.declared import read_dataset

    rng = np.random.default_rng(0)
    eps = [np.cumsum(rng.normal(size=(12, 5)), 0) for _ in range(2)]
    npz = write_gpi_npz(DemoSet(eps, [e[:, :2] + 1 for e in eps], "gpi-npz", "t"),
                        tmp_path / "d.npz")  # fmt: skip
    spec = TaskSpec.from_dict(loads_toml(PUSHT_DECLARATION))
    with pytest.raises(DataError, match="action"):
        read_dataset(npz, spec)
    aliased = spec.replace(key_aliases={"state": ["observations"], "action": ["actions"]})
    got, info = read_dataset(npz, aliased)
    assert info["n_episodes"] == 2 and np.array_equal(got[1][0]["state"], eps[1])


def test_gpi_load_reads_a_tasks_own_policy_file_through_the_registry(tmp_path):
    """A `gpi fit pusht` file: `gpi.load` reads it once and the registry gives PushT's
    controller, acting as the policy that was saved."""
    from gpi.tasks.pusht import PUSHT_PRESETS, build_pusht_policy
    from gpi.tasks.pusht.config import save_policy_file
    from gpi.tasks.pusht.controller import PushTController

    rng = np.random.default_rng(0)
    states = [np.c_[rng.uniform(100, 400, (30, 4)), rng.uniform(0, 6, (30, 1))] for _ in range(3)]
    targets = [s[:, :2] + rng.normal(0, 5, (30, 2)) for s in states]
    cfg = PUSHT_PRESETS["tuned"]
    pol = build_pusht_policy(cfg, states, targets)
    save_policy_file(tmp_path / "p.npz", pol, cfg)
    ctl = gpi.load(tmp_path / "p.npz", n_envs=1)
    assert type(ctl) is PushTController and ctl.config == cfg
    ref = PushTController(pol, cfg)
    ctl.reset(seed=0)
    ref.reset(seed=0)
    x = np.r_[200.0, 210.0, 250.0, 240.0, 1.0]
    np.testing.assert_array_equal(ctl.act(x), ref.act(x))


def test_n_rows_reads_the_batch_size_where_observe_reads_the_state(pusht_declared):
    """The plugin resizes the controller by `n_rows`, which finds the first part by the
    same key lookup as `observe` (the env's obs_keys, gym / LeRobot names): before, the
    plugin looked for the part's obs_key or dataset key alone (here "state", absent) and
    took this batch of 4 for one env."""
    _, spec, adapter = load_declared(pusht_declared)
    mapped = spec.replace(env={**spec.env.to_dict(), "obs_keys": {"state": "obs"}})
    a = DeclaredAdapter(mapped, adapter.layout)
    assert a.n_rows({"obs": np.zeros((4, 5))}) == 4
    assert a.n_rows({"obs": np.zeros(5)}) == 1 and a.n_rows(np.zeros((3, 5))) == 3
    X, single = a.observe({"obs": np.zeros((4, 5))})
    assert X.shape == (4, 5) and not single


def _arm_spec(**kin) -> dict:
    """One arm (joints + gripper) and a cube, the arm in the cube's frame through a
    model's kinematics."""
    chain = {"part": "arm", "joints": ["j0", "j1"], "site": "tip", "object": "cube",
             "gripper": "grip", "fingers": ["f"], "finger_closed": [0.0],
             "finger_open": [1.0], "finger_geoms": ["g"]}  # fmt: skip
    k = {"mjcf": "robot.xml", "bodies": {"cube": "box"}, "chain": [chain]}
    for key, v in kin.items():
        (chain if key in chain else k)[key] = v
    return {"state": [{"name": "arm", "index": [0, 1], "kind": "joints"},
                      {"name": "grip", "index": [2], "kind": "gripper"},
                      {"name": "cube", "index": "3-9", "kind": "pose3d"}],
            "action": {"drives": ["arm", "grip"]},
            "frame": {"kind": "object", "kinematics": k}}  # fmt: skip


def test_a_kinematics_declaration_round_trips_and_checks_its_fields():
    """`[frame.kinematics]` (joints moved in the object's frame through an MJCF model)
    reads, writes and names each wrong field; no model is opened to check them."""
    spec = TaskSpec.from_dict(_arm_spec())
    assert TaskSpec.from_dict(loads_toml(spec.to_toml())) == spec
    assert spec.frame.kinematics.chain[0].site == "tip"
    for changes, message in (
        ({"object": "arm", "bodies": {"cube": "box", "arm": "b"}},
         r"chain\[arm\].object: expected a pose3d part, got 'arm \(joints\)'"),
        ({"part": "grip"}, r"chain\[grip\].part: expected a joints part"),
        ({"gripper": "nope"}, r"chain\[arm\].gripper: names no state part"),
        ({"bodies": {}}, r"frame.kinematics.bodies: no body for the object 'cube' \(chain 'arm'\)"),
        ({"finger_open": [1.0, 2.0]}, r"finger_open: one value per finger joint \(1\)"),
        ({"iterations": 0}, r"frame.kinematics.iterations: expected an integer >= 1, got 0"),
        ({"damping": -1}, r"frame.kinematics.damping: expected a number > 0, got -1"),
        ({"chain": []}, r"frame.kinematics.chain: expected at least one chain"),
        ({"joints": "j0"}, r"chain\[arm\].joints: expected a list of names, got 'j0'"),
        ({"site": 3}, r"frame.kinematics.chain.site: expected a non-empty string, got 3"),
    ):
        with pytest.raises(SpecError, match=message):
            TaskSpec.from_dict(_arm_spec(**changes))
    d = _arm_spec()
    d["action"]["kind"] = "delta"
    with pytest.raises(SpecError, match=r"action.kind: frame.kinematics gives joint targets"):
        TaskSpec.from_dict(d)
    d = _arm_spec()
    d["frame"]["object"] = "cube"
    with pytest.raises(SpecError, match=r"frame.object: not with frame.kinematics"):
        TaskSpec.from_dict(d)
    d = _arm_spec()
    d["action"]["drives"] = ["grip"]
    with pytest.raises(SpecError, match=r"chain\[arm\].part: the chain's joints are driven"):
        TaskSpec.from_dict(d)


# -- force actions: a part the action reads outside the policy's states --------------
_FORCE = {
    "state": [{"name": "p", "kind": "position", "index": [0, 1]},
              {"name": "v", "index": [2, 3], "policy": False}],
    "action": {"kind": "force", "drives": ["p"], "low": [-1, -1], "high": [1, 1],
               "tracking": {"velocity": "v", "kp": 2.0, "kd": 0.5, "lookahead": 3.0,
                            "dt": 0.1}},
    "metric": [{"part": "p"}],
}  # fmt: skip


@pytest.mark.parametrize(
    "change, message",
    [
        ({"state": [_FORCE["state"][1], _FORCE["state"][0]]},
         r"state: the first part is in the policy's states"),
        ({"state": [*_FORCE["state"], {"name": "w", "index": [4]}]},
         r"state.w.policy: parts outside the policy's states .* come after"),
        ({"metric": [{"part": "v"}]}, r"metric\[v\].part: a part outside the policy's states"),
        ({"action": {**_FORCE["action"], "tracking": None}},
         r"action.tracking: a force action needs its tracking"),
        ({"action": {**_FORCE["action"], "kind": "target"}},
         r"action.tracking: a force action needs its tracking \(and only it\)"),
        ({"action": {**_FORCE["action"], "tracking": {"velocity": "p"}}},
         r"state.p.policy: the tracked velocity is read for the action alone"),
        ({"action": {**_FORCE["action"], "tracking": {"velocity": "v", "dt": 0}}},
         r"action.tracking.dt: expected a number > 0, got 0"),
        ({"action": {**_FORCE["action"], "kind": "delta", "tracking": None}},
         r"state.v.policy: only a force action's tracking reads parts outside"),
    ],
)  # fmt: skip
def test_a_force_declaration_names_what_it_cannot_use(change, message):
    with pytest.raises(SpecError, match=message):
        TaskSpec.from_dict({**_FORCE, **change})


def test_a_force_action_tracks_the_displacement_on_the_observed_velocity(tmp_path, rng):
    """Fitted on demos of states [p, v] and force actions: the policy's states are the
    positions alone, its velocities the demos' own steps (forces give none); at an
    observation the action is clip(kp·lookahead·u + kd·(u/dt − v), low, high), u the
    GPI displacement at the position, v the observed velocity."""
    from gpi.data.gpi_npz import write_gpi_npz
    from gpi.data.types import DemoSet

    spec = TaskSpec.from_dict({**_FORCE, "state": [
        {**p, "key": "observations"} for p in _FORCE["state"]],
        "action": {**_FORCE["action"], "key": "actions"}})  # fmt: skip
    t = np.linspace(0, 1, 40)[:, None]
    legs = [np.c_[t * [1.0, 0.5] + o, np.full((40, 2), 0.3)] for o in ([0, 0], [0, 0.4])]
    forces = [rng.uniform(-1, 1, (40, 2)) for _ in legs]
    path = write_gpi_npz(DemoSet(legs, forces, "gpi-npz", "legs"), tmp_path / "legs.npz")
    ctl = fit_declared(path, spec)
    d = ctl.policy_.demos_
    assert d.state_dim == 2
    np.testing.assert_allclose(d.states[:40], legs[0][:, :2], rtol=1e-6)  # float32 kept
    np.testing.assert_allclose(ctl.policy_.tangent_actions_[:39], np.diff(legs[0][:, :2], axis=0),
                               rtol=1e-5)  # fmt: skip
    obs = np.array([0.5, 0.3, 0.2, -0.4])
    u = ctl.policy_.act(obs[:2])
    tr = spec.action.tracking
    expected = np.clip(tr.kp * tr.lookahead * u + tr.kd * (u / tr.dt - obs[2:]), -1, 1)
    np.testing.assert_array_equal(ctl.act(obs), expected)
    save_declared(tmp_path / "p.npz", ctl)
    np.testing.assert_array_equal(gpi.load(tmp_path / "p.npz").act(obs), expected)


def test_the_maze_follower_is_the_maze_declaration_on_its_plan(rng):
    """SuffixFollower fits the maze's declaration (spec.toml) on the planned path: K = 1,
    the exact curve projection, λ1 = 1, λ2 = 0.5, forces tracking the displacement
    with kp = 12.5, kd = 1.2 over a look-ahead of 5 steps of 0.01 s (as the follower
    did before it was declared)."""
    from gpi.tasks.maze import SuffixFollower
    from gpi.tasks.maze.policy import maze_declaration

    spec = maze_declaration()
    assert (spec.gpi.k, spec.gpi.lambda1, spec.gpi.lambda2, spec.gpi.projection) == (
        1, 1.0, 0.5, "curve")
    P = np.cumsum(rng.normal(0, 0.05, (120, 2)), axis=0)
    f = SuffixFollower().start(P)
    assert f.policy_.demos_.n_episodes == 1 and f.policy_.demos_.state_dim == 2
    for x in P[rng.integers(0, 120, 10)] + rng.normal(0, 0.1, (10, 2)):
        v = rng.normal(0, 0.5, 2)
        u = f.policy_.act(x)
        a = f.act(np.r_[x, v])
        np.testing.assert_array_equal(a, np.clip(12.5 * 5.0 * u + 1.2 * (u / 0.01 - v), -1, 1))
