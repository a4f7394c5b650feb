"""Adroit demonstrations: the expert's episodes (`generate_adroit_demos`), the cached
default set (`default_adroit_demos`), the teleoperated Door demonstrations, and the
reader of either file layout (`load_adroit_demos`)."""

from __future__ import annotations

import os
import re
from dataclasses import replace
from pathlib import Path

import numpy as np

from gpi.data.gpi_npz import write_gpi_npz
from gpi.data.registry import load_demos
from gpi.data.types import DemoSet
from gpi.tasks.adroit.env import _check_task, make_adroit_env
from gpi.tasks.adroit.experts import ExpertPolicy

__all__ = [
    "adroit_demos",
    "adroit_task_of",
    "default_adroit_demos",
    "demo_seed_range",
    "generate_adroit_demos",
    "load_adroit_demos",
    "load_door_human_demos",
    "save_adroit_demos",
]


# a DemoSet of Adroit episodes: info {"task": "adroit", "adroit_task", "success" (one
# flag per episode), and how they were made}, extras {"rewards"}
PER_EPISODE = ("success",)


def adroit_demos(task: str, observations, actions, rewards, success, meta: dict) -> DemoSet:
    """Adroit episodes as a `DemoSet` (observations (T, obs_dim), actions (T, act_dim),
    rewards (T) per episode, one success flag each, `meta`: how they were made)."""
    return DemoSet(
        observations=list(observations),
        actions=list(actions),
        format="gpi-npz",
        path=f"<{task} demonstrations>",
        extras={"rewards": list(rewards)},
        info={"task": "adroit", "adroit_task": task, "success": np.asarray(success, bool), **meta},
    )


def adroit_task_of(demos: DemoSet) -> str:
    """The Adroit task a DemoSet holds, or a ValueError naming the file."""
    return demos.tagged("adroit", "adroit_task", *PER_EPISODE)


def save_adroit_demos(demos: DemoSet, path) -> None:
    """One gpi-npz file (`load_adroit_demos` reads it back)."""
    adroit_task_of(demos)  # refuses other demonstrations
    write_gpi_npz(demos, path, per_episode=PER_EPISODE)


def head(demos: DemoSet, n: int) -> DemoSet:
    """The first `n` episodes. The recorded seed range stays that of the whole
    generation (a superset of the seeds these came from)."""
    return demos.head(n, per_episode=PER_EPISODE)


def generate_adroit_demos(
    task: str,
    n_episodes: int,
    seed: int = 0,
    noise: str = "sampled",
    keep_failed: bool = False,
    max_attempts: int | None = None,
    progress: bool = True,
) -> DemoSet:
    """`n_episodes` expert episodes of `task` (env seeds seed, seed+1, …; the env's
    step limit), D4RL-style sampled actions by default; failed episodes are
    dropped unless `keep_failed` (at most `max_attempts` episodes are run)."""
    if n_episodes < 1:
        raise ValueError(f"episodes: expected >= 1, got {n_episodes}")
    expert = ExpertPolicy.load(task)
    env = make_adroit_env(task)
    rng = np.random.default_rng(seed)
    max_attempts = max_attempts or 4 * n_episodes
    obs_l, act_l, rew_l, succ = [], [], [], []
    attempts = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_episodes, desc=f"adroit {task}", unit="ep")
    while len(obs_l) < n_episodes and attempts < max_attempts:
        obs, _ = env.reset(seed=seed + attempts)
        attempts += 1
        ep_obs, ep_act, ep_rew, ok = [], [], [], False
        done = False
        while not done:
            a = expert.act(obs, noise, rng)
            ep_obs.append(np.asarray(obs, dtype=np.float64))
            ep_act.append(a)
            obs, r, terminated, truncated, info = env.step(a)
            ep_rew.append(float(r))
            ok = ok or bool(info.get("success", False))
            done = terminated or truncated
        if ok or keep_failed:
            obs_l.append(np.array(ep_obs))
            act_l.append(np.array(ep_act))
            rew_l.append(np.array(ep_rew))
            succ.append(ok)
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    env.close()
    if len(obs_l) < n_episodes:
        raise ValueError(
            f"{task}: only {len(obs_l)} successful episodes in {attempts} attempts "
            f"(keep_failed=True keeps the others)"
        )
    meta = {"noise": noise, "seed": seed, "attempts": attempts, "source": "DAPG expert"}
    return adroit_demos(task, obs_l, act_l, rew_l, succ, meta)


def load_door_human_demos(path) -> DemoSet:
    """The 25 teleoperated Door demonstrations (`door_human_demos.npz`: keys
    demo{i}/observations, /actions, /rewards), a second, harder data set.
    Success is not recorded in them: it is marked unknown (False)."""
    return _human_demos(load_demos(path, format="episodes-npz"))


def _human_demos(d) -> DemoSet:
    """Door demos from a DemoSet in the human demonstrations' layout."""
    ids = d.info["episode_ids"]
    if "rewards" not in d.extras:
        raise ValueError(f"{d.path}: no demo{{i}}/rewards arrays")
    obs = [np.asarray(o, np.float64) for o in d.observations]
    act = [np.asarray(a, np.float64) for a in d.actions]
    rew = [np.asarray(r, np.float64) for r in d.extras["rewards"]]
    for i, (o, a) in enumerate(zip(obs, act)):
        if o.shape[1] != 39 or a.shape[1] != 28 or len(o) != len(a):
            raise ValueError(
                f"{d.path}: demo{ids[i]} has {o.shape} observations, {a.shape} actions"
            )
    demos = adroit_demos("door", obs, act, rew, np.zeros(len(ids), bool), {"source": "human"})
    return replace(demos, path=d.path)


def demo_seed_range(demos: DemoSet) -> tuple[int, int] | None:
    """The env seeds the demos were generated from, [seed, seed + attempts), or None."""
    if "seed" not in demos.info or "attempts" not in demos.info:
        return None
    a = int(demos.info["seed"])
    return a, a + int(demos.info["attempts"])


def default_adroit_demos(
    task: str, n_episodes: int = 1000, seed: int = 0, cache_dir=None, progress: bool = True
) -> DemoSet:
    """`n_episodes` expert episodes of `task` from env seeds `seed`, … (sampled
    actions, successes kept), generated on first use and cached under
    $GPI_DATA_DIR (or ~/.cache/gpi)/adroit. Generation is sequential, so a cached
    larger set from the same seed holds these as its first `n_episodes`: it is
    used, cut, instead of generating again."""
    _check_task(task)
    root = Path(cache_dir or os.environ.get("GPI_DATA_DIR") or Path.home() / ".cache" / "gpi")
    root = root / "adroit"
    found = []
    for f in root.glob(f"{task}_expert_seed{seed}_*.npz") if root.exists() else ():
        m = re.fullmatch(rf"{task}_expert_seed{seed}_(\d+)\.npz", f.name)
        if m and int(m.group(1)) >= n_episodes:
            found.append((int(m.group(1)), f))
    if found:
        return head(load_adroit_demos(min(found)[1]), n_episodes)
    demos = generate_adroit_demos(task, n_episodes, seed=seed, progress=progress)
    save_adroit_demos(demos, root / f"{task}_expert_seed{seed}_{n_episodes}.npz")
    return demos


def load_adroit_demos(path) -> DemoSet:
    """A demonstration file of either layout: `save_adroit_demos`, or one array per
    episode (the human demonstrations)."""
    try:
        d = load_demos(path)  # read once, whichever layout
    except (ValueError, OSError) as exc:
        raise ValueError(f"--demos: {path}: not a readable demonstration file ({exc})") from None
    if d.format == "episodes-npz":
        return _human_demos(d)
    adroit_task_of(d)
    return d
