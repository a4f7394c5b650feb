"""Adroit demonstrations: the expert's episodes (`generate_adroit_demos`), the cached
default set (`default_adroit_demos`), the teleoperated Door demonstrations, and the
reader of either file layout (`load_adroit_demos`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gpi.tasks.adroit.env import _check_task, make_adroit_env
from gpi.tasks.adroit.experts import ExpertPolicy

__all__ = [
    "AdroitDemos",
    "default_adroit_demos",
    "demo_seed_range",
    "generate_adroit_demos",
    "load_adroit_demos",
    "load_door_human_demos",
]


@dataclass
class AdroitDemos:
    """Episodes of observations (T, obs_dim), actions (T, act_dim), rewards (T), success."""

    task: str
    observations: list[np.ndarray]
    actions: list[np.ndarray]
    rewards: list[np.ndarray]
    success: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(sum(len(o) for o in self.observations))

    def head(self, n: int) -> AdroitDemos:
        """The first `n` episodes. The recorded seed range stays that of the whole
        generation (a superset of the seeds these came from)."""
        if not 1 <= n <= len(self.observations):
            raise ValueError(f"n: expected 1..{len(self.observations)}, got {n}")
        return AdroitDemos(
            self.task,
            self.observations[:n],
            self.actions[:n],
            self.rewards[:n],
            self.success[:n],
            dict(self.meta),
        )

    def save(self, path) -> None:
        from gpi.io import write_npz

        write_npz(
            path,
            {
                "observations": np.concatenate(self.observations),
                "actions": np.concatenate(self.actions),
                "rewards": np.concatenate(self.rewards),
                "episode_ends": np.cumsum([len(o) for o in self.observations]),
                "success": np.asarray(self.success, dtype=bool),
            },
            {"task": "adroit", "adroit_task": self.task, **self.meta},
        )

    @classmethod
    def load(cls, path) -> AdroitDemos:
        """A file written by `save`."""
        from gpi.data import load_demos

        return cls.from_demo_set(load_demos(path, format="gpi-npz"))

    @classmethod
    def from_demo_set(cls, d) -> AdroitDemos:
        """From a `gpi.data.DemoSet` of an Adroit file written by `save`."""
        if d.info.get("task") != "adroit":
            raise ValueError(f"{d.path}: not an Adroit demonstration file")
        extra = {k: v for k, v in d.info.items() if k not in ("task", "adroit_task", "success")}
        return cls(d.info["adroit_task"], d.observations, d.actions, d.extras["rewards"],
                   success=d.info["success"], meta=extra)  # fmt: skip


def generate_adroit_demos(
    task: str,
    n_episodes: int,
    seed: int = 0,
    noise: str = "sampled",
    keep_failed: bool = False,
    max_attempts: int | None = None,
    progress: bool = True,
) -> AdroitDemos:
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
    return AdroitDemos(task, obs_l, act_l, rew_l, np.array(succ), meta)


def load_door_human_demos(path) -> AdroitDemos:
    """The 25 teleoperated Door demonstrations (`door_human_demos.npz`: keys
    demo{i}/observations, /actions, /rewards), a second, harder data set.
    Success is not recorded in them: it is marked unknown (False)."""
    from gpi.data import load_demos

    return _human_demos(load_demos(path, format="episodes-npz"))


def _human_demos(d) -> AdroitDemos:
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
    return AdroitDemos("door", obs, act, rew, np.zeros(len(ids), bool), {"source": "human"})


def demo_seed_range(demos: AdroitDemos) -> tuple[int, int] | None:
    """The env seeds the demos were generated from, [seed, seed + attempts), or None."""
    if "seed" not in demos.meta or "attempts" not in demos.meta:
        return None
    a = int(demos.meta["seed"])
    return a, a + int(demos.meta["attempts"])


def default_adroit_demos(
    task: str, n_episodes: int = 1000, seed: int = 0, cache_dir=None, progress: bool = True
) -> AdroitDemos:
    """`n_episodes` expert episodes of `task` from env seeds `seed`, … (sampled
    actions, successes kept), generated on first use and cached under
    $GPI_DATA_DIR (or ~/.cache/gpi)/adroit. Generation is sequential, so a cached
    larger set from the same seed holds these as its first `n_episodes`: it is
    used, cut, instead of generating again."""
    import os
    import re
    from pathlib import Path

    _check_task(task)
    root = Path(cache_dir or os.environ.get("GPI_DATA_DIR") or Path.home() / ".cache" / "gpi")
    root = root / "adroit"
    found = []
    for f in root.glob(f"{task}_expert_seed{seed}_*.npz") if root.exists() else ():
        m = re.fullmatch(rf"{task}_expert_seed{seed}_(\d+)\.npz", f.name)
        if m and int(m.group(1)) >= n_episodes:
            found.append((int(m.group(1)), f))
    if found:
        demos = AdroitDemos.load(min(found)[1])
        return demos.head(n_episodes)
    demos = generate_adroit_demos(task, n_episodes, seed=seed, progress=progress)
    demos.save(root / f"{task}_expert_seed{seed}_{n_episodes}.npz")
    return demos


def load_adroit_demos(path) -> AdroitDemos:
    """A demonstration file of either layout: `AdroitDemos.save`, or one array per
    episode (the human demonstrations)."""
    from gpi.data import load_demos

    try:
        d = load_demos(path)  # read once, whichever layout
    except (ValueError, OSError) as exc:
        raise ValueError(f"--demos: {path}: not a readable demonstration file ({exc})") from None
    return _human_demos(d) if d.format == "episodes-npz" else AdroitDemos.from_demo_set(d)
