"""Demonstrations that a policy generates for itself: PushT rollouts kept on success.

`generate_pusht_demos` plays a controller (GPI, kNN or Diffusion Policy, as
the evaluation runner builds it) on seeds reserved for generated
demonstrations (protocols.md), keeps the successful episodes (an episode ends
at its first step with coverage > 0.95, so it is trimmed there), optionally cuts
those that wander near the goal (`near_goal_steps`), and writes
them as a Diffusion Policy replay buffer: `data/state`, `data/action` and,
with `images`, `data/img` (the env's 96×96 render of each state), float32 as
the published file, `meta/episode_ends`, and the provenance (policy, seeds
run and kept, code version) in the root group's `gpi` attribute. The file
reads back with `load_demos` (format dp-zarr) and joins the human demos with
`extra_demos` (`GPIPolicy.add`, no refit).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

import gpi
from gpi.data.gpi_npz import write_gpi_npz
from gpi.data.registry import load_demos
from gpi.data.replay import lowdim_sha256, write_replay_buffer
from gpi.data.types import DemoSet
from gpi.eval.harness import evaluate
from gpi.eval.protocols import check_generation_seeds
from gpi.eval.results import versions
from gpi.tasks.pusht.env import make_env, pusht_coverage

__all__ = [
    "generate_pusht_demos",
    "code_version",
    "near_goal_cut",
    "write_shipped_generated",
    "NEAR_GOAL_REWARD",
]

# gym-pusht's reward (coverage / 0.95) from which a state counts as near the goal
NEAR_GOAL_REWARD = 0.9


def code_version() -> dict:
    """gpi's version, and the git commit of its source tree when it is a checkout."""

    out = {"gpi": gpi.__version__, "git_commit": None, "git_dirty": None}
    src = Path(gpi.__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=src, capture_output=True, text=True, timeout=5
        )
        if head.returncode == 0:
            out["git_commit"] = head.stdout.strip()
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--", "."],
                cwd=src, capture_output=True, text=True, timeout=5,
            )  # fmt: skip
            out["git_dirty"] = bool(dirty.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def generate_pusht_demos(
    out: str | Path,
    spec: dict,
    seeds: tuple[int, int],
    keep_success: bool = True,
    images: bool = False,
    block: int = 100,
    progress: bool = True,
    preset: str | None = None,
    near_goal_steps: int | None = None,
    **run_on,
) -> dict:
    """Run the runner `spec` on `seeds` (reserved generation seeds), keep the successful
    episodes (all with `keep_success=False`), write them to `out` (a `.zarr` replay
    buffer); return the provenance written with them.

    Episodes run in blocks of `block` seeds, so that only kept episodes' images
    stay in memory. `preset`: the name the configuration started from (recorded).
    `near_goal_steps` N: an episode that took more than N steps from its first state
    near the goal (reward ≥ `NEAR_GOAL_REWARD`) to its success is cut after that
    state (`near_goal_cut`), so the demos do not show a policy circling the block
    near the goal; its approach is kept. `run_on`: the harness's workers / executor /
    address.
    """
    check_generation_seeds("pusht", seeds)
    if near_goal_steps is not None and (not keep_success or int(near_goal_steps) < 0):
        raise ValueError(
            f"near_goal_steps: a count of steps >= 0, for kept successful episodes; got "
            f"{near_goal_steps} with keep_success={keep_success}"
        )
    record = ["states", "actions"] + (["images"] if images else [])
    a, b = seeds
    kept: list[dict] = []
    n_run = n_success = 0
    policy = None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=b - a, desc="pusht generate", unit="ep")
    for lo in range(a, b, block):
        hi = min(b, lo + block)
        artifacts: list = []
        r = evaluate(
            "pusht",
            {**spec, "record": record},
            (lo, hi),
            protocol="custom",
            max_steps=None,  # the runner's own step limit
            progress=False,
            artifacts=artifacts,
            **run_on,
        )
        policy = r["policy"]
        by_seed = {(x["seed"], x["policy_seed"]): x for x in artifacts}
        for e in r["per_episode"]:
            n_run += 1
            n_success += bool(e["success"])
            if e["success"] or not keep_success:
                kept.append({**e, **by_seed[(e["seed"], e["policy_seed"])]})
        if bar is not None:
            bar.update(hi - lo)
            bar.set_postfix(kept=len(kept))
    if bar is not None:
        bar.close()
    cut: list[int] = []
    if near_goal_steps is not None:
        kept, cut = _cut_near_goal(kept, int(near_goal_steps))
    if not kept:
        raise ValueError(f"seeds {a}:{b}: no successful episode to keep; nothing written")
    provenance = {
        "generator": "gpi data generate pusht",
        "policy": policy,
        "preset": preset,
        "seeds": [a, b],
        "keep_success": bool(keep_success),
        "episodes_run": n_run,
        "episodes_successful": n_success,
        "episodes_kept": len(kept),
        "episode_seeds": [int(e["seed"]) for e in kept],
        "trimmed": "each episode ends at its first step with coverage > 0.95 (success)",
        "near_goal_steps": near_goal_steps,
        "near_goal_reward": NEAR_GOAL_REWARD if near_goal_steps is not None else None,
        "episode_seeds_cut": cut,
        "code": code_version(),
        "versions": versions("pusht"),
    }
    data = {
        "state": np.concatenate([e["_states"] for e in kept]).astype(np.float32),
        "action": np.concatenate([e["_actions"] for e in kept]).astype(np.float32),
    }
    if images:
        data["img"] = np.concatenate([e["_images"] for e in kept]).astype(np.float32)
    ends = np.cumsum([len(e["_states"]) for e in kept])
    write_replay_buffer(out, data, ends, attrs={"gpi": provenance})
    return provenance


def near_goal_cut(states: np.ndarray, max_steps: int, env=None) -> int | None:
    """Where to end a successful episode whose states (T, 5) spent more than `max_steps`
    steps between its first state near the goal (reward ≥ `NEAR_GOAL_REWARD`, from the
    states as written, float32) and its success (the step after its last state): the
    length up to and with that state; None when it finished within them, or first
    came near at its last state, or never. `env`: a gym-pusht env to place the states
    in (None: one made here)."""
    reward = pusht_coverage(np.asarray(states, dtype=np.float32), env) / 0.95
    near = np.flatnonzero(reward >= NEAR_GOAL_REWARD)
    # the step after the last state is the success
    if near.size == 0 or len(states) - near[0] <= max_steps or near[0] + 1 == len(states):
        return None
    return int(near[0]) + 1


def _cut_near_goal(kept: list[dict], max_steps: int) -> tuple[list[dict], list[int]]:
    """The episodes with `near_goal_cut` applied (one left with fewer than 2 states is
    dropped: a curve needs two), and the seeds of those cut."""
    out, cut = [], []
    env = make_env("state")  # one env places every episode's states
    for e in kept:
        n = near_goal_cut(e["_states"], max_steps, env)
        if n is None:
            out.append(e)
            continue
        cut.append(int(e["seed"]))
        if n >= 2:
            out.append({**e, **{k: e[k][:n] for k in ("_states", "_actions", "_images") if k in e}})
    env.close()
    return out, cut


def write_shipped_generated(zarr: str | Path, out: str | Path, source: str) -> str:
    """A `gpi data generate pusht` replay buffer as the episodes file gpi ships
    (`gpi/data/pusht_generated.npz`, read by `load_pusht_generated`): float32 states
    and actions, the generation's provenance, the license and `source` (the command)
    in its header, written atomically. Returns its content hash (`lowdim_sha256`),
    the `GENERATED_SHA256` that the reader checks."""
    demos = load_demos(zarr)
    states = [np.asarray(s, np.float32) for s in demos.observations]
    actions = [np.asarray(a, np.float32) for a in demos.actions]
    sha = lowdim_sha256(np.concatenate(states), np.concatenate(actions))
    # (the header's own "sha256" is the file's integrity hash, `gpi.io.write_npz`'s)
    info = {
        "gpi": demos.info["gpi"],
        "license": "generated by gpi from the MIT-licensed PushT demonstrations (PUSHT_LICENSE)",
        "source": source,
    }
    write_gpi_npz(DemoSet(states, actions, "gpi-npz", str(out), info=info), out)
    return sha
