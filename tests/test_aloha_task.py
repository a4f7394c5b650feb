"""Bimanual ALOHA sim (issue 18): the env, the seed rule, the scripted demos, GPI on joints.

Runs in the ALOHA environment (`make aloha-env`; gym-aloha needs mujoco < 3.9, the
main venv has 3.9): `make aloha-check`, which `make test` runs too."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gym_aloha")
pytest.importorskip("dm_control")

from gpi.data import load_demos  # noqa: E402
from gpi.eval.harness import evaluate  # noqa: E402
from gpi.tasks.aloha.env import make_aloha_env, object_pose  # noqa: E402
from gpi.tasks.aloha.experts import replay, scripted_joint_actions  # noqa: E402
from gpi.tasks.aloha.generate import generate_aloha_demos  # noqa: E402
from gpi.tasks.aloha.policy import AlohaConfig, AlohaGPI  # noqa: E402
from gpi.tasks.aloha.runner import load_aloha_demos  # noqa: E402

GEN = 12_000_000  # the reserved generation seeds (protocols.md)


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("aloha") / "tc"
    info = generate_aloha_demos("transfer-cube", out, (GEN, GEN + 6), n_keep=3, cameras=(),
                                progress=False)  # fmt: skip
    return out, info


def test_the_sim_without_renders_steps_like_gym_alohas_env():
    """Same seed, same actions: the same joints and object as gym.make's env (which
    renders three cameras every step); rendering does not touch the physics."""
    import gymnasium as gym

    ours = make_aloha_env("transfer-cube")
    theirs = gym.make("gym_aloha/AlohaTransferCube-v0", obs_type="pixels_agent_pos")
    o1 = ours.reset(7)
    o2, _ = theirs.reset(seed=7)
    np.testing.assert_array_equal(o1["qpos"], o2["agent_pos"])
    physics = theirs.unwrapped._env.physics
    np.testing.assert_array_equal(o1["env_state"], physics.data.qpos[16:])
    rng = np.random.default_rng(0)
    for _ in range(6):
        a = o1["qpos"] + rng.normal(0, 0.02, 14)
        o1, r1 = ours.step(a)
        o2, r2, *_ = theirs.step(a.astype(np.float32).astype(np.float64))
        np.testing.assert_allclose(o1["qpos"], o2["agent_pos"], atol=1e-5)
        np.testing.assert_allclose(o1["env_state"], physics.data.qpos[16:], atol=1e-5)
        assert r1 == r2


def test_seed_rule_same_seed_same_placement():
    env = make_aloha_env("insertion")
    a = env.reset(123)["env_state"]
    env.reset(999)
    np.testing.assert_array_equal(env.reset(123)["env_state"], a)
    np.testing.assert_array_equal(a, object_pose("insertion", 123))
    assert not np.allclose(env.reset(124)["env_state"], a)


def test_scripted_end_effector_demos_replay_in_joint_space_and_succeed():
    for seed in (GEN + 100, GEN + 101):
        actions, ee_best = scripted_joint_actions(
            "transfer-cube", seed, np.random.default_rng(seed)
        )
        assert actions.shape == (400, 14) and ee_best == 4
        rec = replay("transfer-cube", seed, actions)
        assert rec["success"] and rec["reward"][-1] == 4  # handed over, still held


def test_scripted_insertion_replays_in_joint_space_and_reaches_the_pin():
    seed = GEN + 200
    actions, ee_best = scripted_joint_actions("insertion", seed, np.random.default_rng(seed))
    assert ee_best == 4
    rec = replay("insertion", seed, actions)
    assert rec["success"] and rec["env_state"].shape == (400, 14)  # peg and socket poses


def test_generation_writes_act_episodes_and_refuses_evaluation_seeds(demo_dir, tmp_path):
    out, info = demo_dir
    assert info["episodes_kept"] == 3 and (out / "info.json").exists()
    d = load_demos(out)
    assert d.format == "aloha" and d.n_episodes == 3 and d.observations[0].shape == (400, 14)
    assert d.info["attrs"][0]["task"] == "transfer-cube"
    with pytest.raises(ValueError, match="reserved seeds"):
        generate_aloha_demos("transfer-cube", tmp_path / "x", (200000, 200003), progress=False)
    with pytest.raises(FileExistsError, match="not an empty folder"):
        generate_aloha_demos("transfer-cube", out, (GEN, GEN + 2), progress=False)
    small = generate_aloha_demos("transfer-cube", tmp_path / "img", (GEN, GEN + 1), n_keep=1,
                                 cameras=("top",), size=(24, 32), progress=False)  # fmt: skip
    assert small["episodes_kept"] == 1
    img = load_demos(tmp_path / "img", image_keys=("observations/images/top",))
    assert img.extras["observations/images/top"][0].shape == (400, 24, 32, 3)


def test_on_a_demo_state_gpi_commands_the_demos_target(demo_dir):
    """The joint frame, λ1 = λ2 = 1, K = 1, H = 1: q + (a_κ − q_κ) + (q_κ − q) = a_κ
    under position control."""
    demos, _ = load_aloha_demos("transfer-cube", demo_dir[0])
    pol = AlohaGPI("transfer-cube", AlohaConfig(frame="joints").replace(horizon=1)).fit(demos)
    for t in (0, 150, 300):
        x = demos.observations[1][t]
        e = pol.explain(x)  # κ: this state, or one the float32 store cannot tell from it
        i, k = int(e["demo"][0]), int(round(float(e["index"][0])))
        assert float(e["distance"][0]) < 1e-3
        pol.reset()
        np.testing.assert_allclose(pol.act(x), demos.actions[i][k], atol=1e-4)


def test_eval_through_the_harness_and_demo_seed_overlap_is_refused(demo_dir):
    spec = {"task": "transfer-cube", "obs": "state", "demos": str(demo_dir[0])}
    r = evaluate("aloha", spec, (300000, 300002), max_steps=60, progress=False, workers=1)
    assert r["task"] == "aloha" and r["n_episodes"] == 2 and r["aloha_task"] == "transfer-cube"
    assert r["policy"]["gpi"]["runtime"]["horizon"] == 100 and r["policy"]["n_demos"] == 3
    with pytest.raises(ValueError, match="overlap the seeds the demos were generated"):
        evaluate("aloha", spec, (GEN, GEN + 2), max_steps=10, progress=False, workers=1)


def test_an_aloha_recording_draws_both_grasp_points_of_each_demo(demo_dir, tmp_path):
    pytest.importorskip("rerun")
    from gpi.eval.harness import record_episodes
    from gpi.eval.viz import read_recording

    spec = {"task": "transfer-cube", "obs": "state", "demos": str(demo_dir[0]), "render": False}
    (path,) = record_episodes("aloha", spec, [(300000, 0)], tmp_path, max_steps=12)
    rec = read_recording(path)
    assert rec["steps"]["/gpi/weight"] == list(range(12))
    assert {"/camera", "/left_grasp/demo_0", "/right_grasp/kappa_0"} <= set(rec["entities"])
    # H = 100: one search, then steps along its plan with κ advancing
    assert rec["scalars"]["/gpi/queried"][:, 0].tolist() == [1.0] + [0.0] * 11
    kappa = rec["scalars"]["/gpi/kappa"][:, 0]
    assert np.all(np.diff(kappa) == 1.0)


def test_sweep_of_aloha_runs_through_the_one_sweep(demo_dir, tmp_path):
    from gpi.eval.sweep import sweep
    from gpi.tasks.aloha.tune import aloha_sweep_task

    task = aloha_sweep_task("transfer-cube", str(demo_dir[0]))
    out = tmp_path / "s.json"
    axes = [("horizon", [{"horizon": 1}, {"horizon": 100}])]
    res = sweep(task, out, axes=axes, seeds=(300000, 300001), workers=1, max_steps=30,
                log=lambda *_: None)  # fmt: skip
    assert len(res["runs"]) == 2 and out.exists()
    assert res["runs"][1]["config"]["horizon"] == 100
    assert "aloha transfer-cube (state) sweep" in out.with_suffix(".md").read_text()
    with pytest.raises(ValueError, match="never tune"):
        sweep(task, tmp_path / "t.json", axes=axes, seeds=(GEN, GEN + 1), workers=1,
              max_steps=5, log=lambda *_: None)  # fmt: skip


def test_pixel_policy_runs_through_the_harness_from_an_encoder_checkpoint(demo_dir, tmp_path):
    """obs "pixels": the top camera rendered, embedded by the checkpoint's CNN, GPI over
    [qpos, embedding] with the checkpoint's demo database and its chosen weight."""
    pytest.importorskip("torch")
    from gpi.data.aloha import write_aloha_episode
    from gpi.encoders.aloha_action import (
        AlohaActionConfig,
        AlohaActionEncoder,
        train_aloha_action_encoder,
        write_embedding_database,
    )
    from gpi.io import write_json

    rng = np.random.default_rng(0)
    for i in range(2):  # a tiny image dataset: only the checkpoint's format matters here
        q = rng.normal(0, 0.1, (6, 14))
        write_aloha_episode(tmp_path / "img" / f"episode_{i}.hdf5", q, q,
                            images={"top": rng.integers(0, 255, (6, 240, 320, 3), np.uint8)},
                            attrs={"task": "transfer-cube", "seed": GEN + i})  # fmt: skip
    enc_dir = tmp_path / "enc"
    meta = train_aloha_action_encoder(tmp_path / "img", enc_dir, AlohaActionConfig(epochs=1),
                                      progress=False)  # fmt: skip
    demos, _ = load_aloha_demos("transfer-cube", demo_dir[0])
    enc = AlohaActionEncoder.load(enc_dir)
    q = np.concatenate([o[:, :14] for o in demos.observations])
    a = np.concatenate(demos.actions)
    ends = np.cumsum([len(o) for o in demos.observations])
    write_embedding_database(enc_dir, q, a, a + 0.01, ends)  # the demos, as the database
    meta["embed_weight_selection"] = {"chosen": 3.0}
    meta["data"]["seeds"] = [GEN, GEN + 3]
    write_json(enc_dir / "config.json", meta)
    spec = {"task": "transfer-cube", "obs": "pixels", "encoder": "action",
            "checkpoint": str(enc_dir)}
    r = evaluate("aloha", spec, (300000, 300001), max_steps=5, progress=False, workers=1)
    assert r["n_episodes"] == 1 and r["per_episode"][0]["steps"] == 5
    assert r["policy"]["obs"] == "pixels" and r["policy"]["embed_weight"] == 3.0
    assert r["policy"]["n_demos"] == 3 and r["policy"]["encoder"]["epochs"] == 1
    assert r["policy_bytes"] > enc.nbytes
    with pytest.raises(ValueError, match="n_demos: --obs pixels uses every demo"):
        evaluate("aloha", {**spec, "n_demos": 2}, (300000, 300001), max_steps=2,
                 progress=False, workers=1)  # fmt: skip
    with pytest.raises(ValueError, match="trained on 'transfer-cube', not 'insertion'"):
        evaluate("aloha", {**spec, "task": "insertion"}, (300000, 300001), max_steps=2,
                 progress=False, workers=1)  # fmt: skip


@pytest.mark.parametrize("toml, frame", [("transfer_cube_joints.toml", "joints"),
                                         ("transfer_cube.toml", "object")])  # fmt: skip
def test_the_declared_policy_acts_as_alohas_and_runs_through_env(demo_dir, tmp_path, toml,
                                                                 frame):  # fmt: skip
    """ALOHA's transfer-cube policies as declarations (gpi/tasks/aloha/*.toml: joints and
    grippers driven by absolute targets, a metric term over both arms, the cube's pose
    ranking demos, H = 100; transfer_cube.toml: the preset's object frame through the
    MJCF model's kinematics, `[frame.kinematics]`): the same actions as AlohaGPI on the
    same demos, step after step; and `gpi eval env:gpi_aloha/TransferCube-v0` plays the
    task's episodes (its seed rule) with the same outcomes as `gpi eval aloha`."""
    from importlib import resources

    from conftest import npz_keys
    from gpi.data.gpi_npz import write_gpi_npz
    from gpi.declared import fit_declared, save_declared
    from gpi.spec import TaskSpec
    from gpi.tasks.aloha.policy import AlohaGPI, with_overrides
    from gpi.tasks.aloha.runner import load_aloha_demos

    demos, _ = load_aloha_demos("transfer-cube", demo_dir[0])
    cfg = with_overrides("transfer-cube", {"frame": frame})
    ref = AlohaGPI("transfer-cube", cfg).fit(demos)
    with resources.as_file(resources.files("gpi.tasks.aloha") / toml) as f:
        spec = TaskSpec.from_toml(f)
    spec = npz_keys(spec)
    from gpi.data.types import DemoSet

    npz = write_gpi_npz(DemoSet(demos.observations, demos.actions, "gpi-npz", "tc"),
                        tmp_path / "tc.npz")  # fmt: skip
    ctl = fit_declared(npz, spec)
    if frame == "object":  # the hold phases read from the demos, through the declared model
        np.testing.assert_array_equal(ctl.adapter_.kinematic.hold, ref.adapter_.hold)
        assert ref.adapter_.hold.any()
    X = np.concatenate(demos.observations)
    ctl.reset(seed=1)
    ref.reset(seed=1)
    rng = np.random.default_rng(0)
    for t in rng.choice(len(X), 30, replace=False):
        np.testing.assert_array_equal(ctl.act(X[t]), ref.act(X[t]))
    save_declared(tmp_path / "p.npz", ctl)
    spec_env = {"policy_file": str(tmp_path / "p.npz"), "reset": "env", "protocols": "aloha",
                "render": False}  # fmt: skip
    mine = evaluate("env", spec_env, (300000, 300002), max_steps=60, progress=False, workers=1)
    theirs = evaluate("aloha", {"task": "transfer-cube", "demos": str(demo_dir[0]),
                                "config": {"frame": frame}},
                      (300000, 300002), max_steps=60, progress=False, workers=1)  # fmt: skip
    keys = ("seed", "success", "steps", "max_reward")
    assert [{k: e[k] for k in keys} for e in mine["per_episode"]] == [
        {k: e[k] for k in keys} for e in theirs["per_episode"]
    ]


def test_a_kinematics_declaration_names_what_the_model_lacks(tmp_path):
    """A wrong site, joint, body or model file in `[frame.kinematics]` is refused with
    the name it could not find, when the policy is built."""
    from importlib import resources

    from gpi.declared import DeclaredAdapter, Layout
    from gpi.spec import SpecError, TaskSpec

    with resources.as_file(resources.files("gpi.tasks.aloha") / "transfer_cube.toml") as f:
        spec = TaskSpec.from_toml(f)
    layout = Layout.of(spec, {"left_arm": 6, "left_gripper": 1, "right_arm": 6,
                              "right_gripper": 1, "cube": 7})  # fmt: skip
    DeclaredAdapter(spec, layout)  # the shipped one builds
    kin = spec.frame.kinematics.to_dict()

    def with_kin(**changes):
        frame = {**spec.frame.to_dict(), "kinematics": {**kin, **changes}}
        return spec.replace(frame=frame)

    chain = dict(kin["chain"][0])
    for changes, match in (
        ({"chain": [{**chain, "site": "no_site"}, kin["chain"][1]]}, "no site named 'no_site'"),
        ({"chain": [{**chain, "joints": ["x"] * 6}, kin["chain"][1]]}, "no joint named 'x'"),
        ({"bodies": {"cube": "nobox"}}, "no body named 'nobox'"),
        ({"mjcf": "gym_aloha:assets/none.xml"}, "no model file"),
        ({"mjcf": "no_such_package:a.xml"}, "package 'no_such_package' is not installed"),
        ({"chain": [{**chain, "joints": chain["joints"][:5]}, kin["chain"][1]]},
         "5 joint names for the part's 6 coordinates"),
    ):
        with pytest.raises(SpecError, match=match):
            DeclaredAdapter(with_kin(**changes), layout)


def test_the_insertion_declaration_acts_as_alohas_preset(tmp_path):
    """insertion.toml (two objects; the left arm in the socket's frame, the right in
    the peg's) gives AlohaGPI's insertion preset actions bit for bit, hold phases
    included, on the same demos."""
    from importlib import resources

    from conftest import npz_keys
    from gpi.data.gpi_npz import write_gpi_npz
    from gpi.data.types import DemoSet
    from gpi.declared import fit_declared
    from gpi.spec import TaskSpec

    out = tmp_path / "ins"
    generate_aloha_demos("insertion", out, (GEN, GEN + 12), n_keep=4, cameras=(), progress=False)
    demos, _ = load_aloha_demos("insertion", out)
    with resources.as_file(resources.files("gpi.tasks.aloha") / "insertion.toml") as f:
        spec = npz_keys(TaskSpec.from_toml(f))
    npz = write_gpi_npz(DemoSet(demos.observations, demos.actions, "gpi-npz", "ins"),
                        tmp_path / "ins.npz")  # fmt: skip
    ctl, ref = fit_declared(npz, spec), AlohaGPI("insertion").fit(demos)
    np.testing.assert_array_equal(ctl.adapter_.kinematic.hold, ref.adapter_.hold)
    assert ref.adapter_.hold[:, 0].any() and ref.adapter_.hold[:, 1].any()
    X = np.concatenate(demos.observations)
    ctl.reset(seed=3)
    ref.reset(seed=3)
    for t in np.random.default_rng(1).choice(len(X), 30, replace=False):
        np.testing.assert_array_equal(ctl.act(X[t]), ref.act(X[t]))
