"""Demonstrations from the scripted experts, in robomimic's HDF5 layout, and their replay check.

`generate_robomimic_demos` runs the expert of a task on the seeds reserved for
generated robomimic demonstrations (protocols.md: 11,000,000 …), one style per
episode drawn from the episode's seed, keeps the episodes that succeed (each
ends 15 steps after its first success, the task still done) and writes them
with `gpi.data.robomimic.write_robomimic`.
`replay_robomimic` resets the env to each stored `states[0]` and replays the
actions, measuring how far the replayed observations drift from the stored ones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gpi.data.robomimic import RobomimicError, read_robomimic, write_robomimic
from gpi.eval.protocols import check_generation_seeds
from gpi.tasks.robomimic.env import (
    HORIZON,
    ROBOMIMIC_ENVS,
    check_task,
    env_args,
    make_robomimic_env,
    reset_to_seed,
    reset_to_state,
)
from gpi.tasks.robomimic.experts import ExpertStyle, ScriptedExpert

__all__ = ["DEFAULT_DEMOS", "STORED_OBS", "default_demos_text", "record_episode",
           "generate_robomimic_demos", "replay_robomimic"]

# the scripted demos a task's default policy is fitted on, per task: Square's count was
# chosen on the tune seeds (docs/robomimic.md: 300 / 600 / 1,000 demos, 89 / 91 / 85 of
# 100 tune episodes; heldout 85.0 → 88.5% at 600)
DEFAULT_DEMOS = {"lift": 300, "can": 300, "square": 600}


def default_demos_text() -> str:
    """`DEFAULT_DEMOS` as help and report text name it: "lift 300, can 300, square 600"."""
    return ", ".join(f"{t} {n}" for t, n in DEFAULT_DEMOS.items())

# the low-dim keys robomimic's files hold ("object" is robosuite's object-state)
STORED_OBS = (
    "object",
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_gripper_qpos",
    "robot0_gripper_qvel",
    "robot0_joint_pos",
    "robot0_joint_pos_cos",
    "robot0_joint_pos_sin",
    "robot0_joint_vel",
)


# where object-state holds the object's world position (robosuite 1.5)
_OBJECT_POS = {"lift": slice(0, 3), "can": slice(7, 10), "square": slice(7, 10)}


def _stored(obs: dict) -> dict[str, np.ndarray]:
    return {k: np.asarray(obs["object-state" if k == "object" else k], np.float64).copy()
            for k in STORED_OBS}  # fmt: skip


# steps recorded past the first success: a demo that ended on the success threshold
# would leave GPI at its end (no progression) just short of it
AFTER_SUCCESS = 15


def record_episode(
    env, expert, seed: int, horizon: int = HORIZON, after_success: int = AFTER_SUCCESS
) -> tuple[dict, bool]:
    """One expert episode from episode seed `seed`: (the episode in `write_robomimic`'s
    form, success). It ends `after_success` steps after the first success (the task
    still done then), or at `horizon` steps."""
    obs = reset_to_seed(env, seed)
    expert.reset()
    rows: dict[str, list] = {"actions": [], "states": [], "rewards": []}
    o_rows, n_rows = [], []
    ok, first = False, None
    for t in range(horizon):
        rows["states"].append(np.asarray(env.sim.get_state().flatten(), np.float64))
        o_rows.append(_stored(obs))
        action = expert.act(env, obs)
        obs, reward, _, _ = env.step(action)
        n_rows.append(_stored(obs))
        rows["actions"].append(action)
        done = bool(env._check_success())
        rows["rewards"].append(float(done))
        if done and first is None:
            first = t
        if first is not None and t - first >= after_success:
            ok = done  # done at the first success, and still done at the end
            break
    T = len(rows["actions"])
    episode = {k: np.asarray(v) for k, v in rows.items()}
    episode["dones"] = np.zeros(T, np.int64)
    episode["dones"][-1] = int(ok)
    episode["obs"] = {k: np.stack([r[k] for r in o_rows]) for k in STORED_OBS}
    episode["next_obs"] = {k: np.stack([r[k] for r in n_rows]) for k in STORED_OBS}
    episode["model_file"] = env.sim.model.get_xml()
    episode["seed"] = int(seed)
    return episode, ok


def generate_robomimic_demos(
    task: str,
    out: str | Path,
    seeds: tuple[int, int],
    n_keep: int | None = None,
    styles: bool = True,
    progress: bool = True,
) -> dict:
    """Run the expert of `task` on episode seeds A:B (reserved generation seeds
    only), keep the successes (the first `n_keep` of them: the rest of the range
    is not run) and write them to `out`. Returns a summary."""

    check_task(task)
    check_generation_seeds("robomimic", seeds)
    if n_keep is not None and n_keep < 1:
        raise ValueError(f"--keep: expected >= 1, got {n_keep}")
    env = make_robomimic_env(task)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_keep or seeds[1] - seeds[0], desc=f"robomimic {task}", unit="ep")
    kept, failed, run = [], [], 0
    for seed in range(*seeds):
        if n_keep is not None and len(kept) >= n_keep:
            break
        rng = np.random.default_rng(seed)  # the style and the action noise of this episode
        style = ExpertStyle.draw(rng) if styles else ExpertStyle()
        episode, ok = record_episode(env, ScriptedExpert(task, style, rng), seed)
        run += 1
        (kept if ok else failed).append(episode if ok else seed)
        if bar is not None and (ok or n_keep is None):
            bar.update(1)
    if bar is not None:
        bar.close()
    env.close()
    if not kept:
        raise ValueError(f"{task}: the expert succeeded on none of seeds {seeds[0]}:{seeds[1]}")
    summary = {
        "task": task,
        "source": "gpi scripted expert (true object pose), styles drawn per episode"
        if styles
        else "gpi scripted expert (true object pose), one fixed style",
        "seeds": [int(seeds[0]), int(seeds[0]) + run],
        "episodes_run": run,
        "episodes_kept": len(kept),
        "failed_seeds": failed,
        "expert_success": len(kept) / run,
        "episode_seeds": [ep["seed"] for ep in kept],
    }
    write_robomimic(out, kept, env_args(task), attrs={"gpi_generation": summary})
    return summary


def replay_robomimic(
    path: str | Path, task: str | None = None, n: int | None = None
) -> dict[str, float | int]:
    """Reset to each demo's `states[0]` (and its `model_file`), replay its actions, and
    measure the largest deviation of the replayed eef and object positions from the
    stored `next_obs`, in metres, and whether the replay succeeds at its last step."""
    import h5py

    d = read_robomimic(path)
    name = d.info["env_args"].get("env_name")
    found = [t for t, e in ROBOMIMIC_ENVS.items() if e == name]
    if not found:
        raise RobomimicError(f"{path}: env {name!r} is none of {sorted(ROBOMIMIC_ENVS.values())}")
    task = task or found[0]
    env = make_robomimic_env(task)
    names = d.info["demos"][: n or len(d.info["demos"])]
    eef_dev, obj_dev, succ = 0.0, 0.0, 0
    with h5py.File(path, "r") as f:
        for i, demo in enumerate(names):
            g = f["data"][demo]
            obs = reset_to_state(env, g["states"][0], d.info["model_files"][i])
            eef, obj = g["next_obs"]["robot0_eef_pos"][()], g["next_obs"]["object"][()]
            for t, action in enumerate(g["actions"][()]):
                obs, _, _, _ = env.step(action)
                eef_dev = max(eef_dev, float(np.abs(obs["robot0_eef_pos"] - eef[t]).max()))
                pos = _OBJECT_POS[task]  # the object's world position within object-state
                gap = np.abs(obs["object-state"][pos] - obj[t, pos]).max()
                obj_dev = max(obj_dev, float(gap))
            succ += bool(env._check_success())
    env.close()
    return {"demos": len(names), "replay_success": succ, "max_eef_dev_m": eef_dev,
            "max_object_dev_m": obj_dev}  # fmt: skip
