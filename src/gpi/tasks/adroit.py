"""Adroit hand (gymnasium-robotics): the DAPG expert policies and their demonstrations.

D4RL's Adroit `*-expert` datasets were recorded from the DAPG expert
policies; those datasets cannot be downloaded here, but the policies ship
with gpi as plain arrays (`gpi/data/adroit/`, Apache-2.0), so the same kind
of demonstrations can be made: `generate_adroit_demos` runs the expert in the
real env (numpy forward pass, no torch) with D4RL's sampled actions (or the
mean), and keeps the successful episodes unless told otherwise.

Needs the `adroit` extra (gymnasium-robotics, mujoco).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "ADROIT_TASKS",
    "AdroitDemos",
    "ExpertPolicy",
    "generate_adroit_demos",
    "make_adroit_env",
]

ADROIT_TASKS = {
    "door": "AdroitHandDoor-v1",
    "hammer": "AdroitHandHammer-v1",
    "pen": "AdroitHandPen-v1",
    "relocate": "AdroitHandRelocate-v1",
}
NOISE = ("sampled", "mean")


def _check_task(task: str) -> None:
    if task not in ADROIT_TASKS:
        raise ValueError(f"task: expected one of {sorted(ADROIT_TASKS)}, got {task!r}")


def make_adroit_env(task: str, **kwargs):
    """The real gymnasium-robotics Adroit env of `task` (MuJoCo; headless)."""
    _check_task(task)
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gym.make(ADROIT_TASKS[task], **kwargs)


class ExpertPolicy:
    """A DAPG expert: a tanh MLP with input and output affine maps and a Gaussian head.

    mean = (tanh(tanh(x̂ W0ᵀ + b0) W1ᵀ + b1) W2ᵀ + b2) · out_scale + out_shift,
    x̂ = (obs − in_shift) / (in_scale + 1e-8); sampled = mean + exp(log_std_val)·N(0, I).
    """

    def __init__(self, arrays: dict[str, np.ndarray], meta: dict | None = None):
        need = (
            "W0",
            "b0",
            "W1",
            "b1",
            "W2",
            "b2",
            "in_shift",
            "in_scale",
            "out_shift",
            "out_scale",
            "log_std_val",
        )
        missing = [k for k in need if k not in arrays]
        if missing:
            raise ValueError(f"expert policy: missing arrays {missing}")
        self.a = {k: np.asarray(arrays[k], dtype=np.float32) for k in need}
        self.meta = meta or {}
        self.obs_dim = int(self.a["W0"].shape[1])
        self.act_dim = int(self.a["W2"].shape[0])

    @classmethod
    def load(cls, task: str) -> ExpertPolicy:
        """The expert shipped with gpi for `task` (plain npz, loaded without pickle)."""
        from importlib import resources

        _check_task(task)
        root = resources.files("gpi.data").joinpath("adroit")
        with root.joinpath(f"{task}_policy.npz").open("rb") as f:
            with np.load(f, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        meta = json.loads(root.joinpath(f"{task}_policy.json").read_text())
        return cls(arrays, meta)

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        a = self.a
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"obs: expected (..., {self.obs_dim}), got {obs.shape}")
        x = (obs - a["in_shift"]) / (a["in_scale"] + 1e-8)
        x = np.tanh(x @ a["W0"].T + a["b0"])
        x = np.tanh(x @ a["W1"].T + a["b1"])
        return (x @ a["W2"].T + a["b2"]) * a["out_scale"] + a["out_shift"]

    def act(self, obs: np.ndarray, noise: str = "sampled", rng=None) -> np.ndarray:
        if noise not in NOISE:
            raise ValueError(f"noise: expected one of {NOISE}, got {noise!r}")
        mean = self.mean_action(obs).astype(np.float64)
        if noise == "mean":
            return mean
        rng = rng if rng is not None else np.random.default_rng()
        return mean + np.exp(self.a["log_std_val"]) * rng.standard_normal(mean.shape)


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
        from gpi.io import read_npz

        arrays, meta = read_npz(path)
        if meta.get("task") != "adroit":
            raise ValueError(f"{path}: not an Adroit demonstration file")
        cuts = arrays["episode_ends"][:-1]
        split = {k: np.split(arrays[k], cuts) for k in ("observations", "actions", "rewards")}
        extra = {k: v for k, v in meta.items() if k not in ("task", "adroit_task")}
        return cls(meta["adroit_task"], **split, success=arrays["success"], meta=extra)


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
    with np.load(path, allow_pickle=False) as z:
        ids = sorted({int(k.split("/")[0][4:]) for k in z.files if k.startswith("demo")})
        if not ids:
            raise ValueError(f"{path}: no demo{{i}}/observations arrays")
        obs = [np.asarray(z[f"demo{i}/observations"], np.float64) for i in ids]
        act = [np.asarray(z[f"demo{i}/actions"], np.float64) for i in ids]
        rew = [np.asarray(z[f"demo{i}/rewards"], np.float64) for i in ids]
    for i, (o, a) in enumerate(zip(obs, act)):
        if o.shape[1] != 39 or a.shape[1] != 28 or len(o) != len(a):
            raise ValueError(f"{path}: demo{ids[i]} has {o.shape} observations, {a.shape} actions")
    return AdroitDemos("door", obs, act, rew, np.zeros(len(ids), bool), {"source": "human"})
