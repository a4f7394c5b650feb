"""Demonstrations that a policy generates for itself: PushT rollouts kept on success.

`generate_pusht_demos` plays a controller (GPI, kNN or Diffusion Policy, as
the evaluation runner builds it) on seeds reserved for generated
demonstrations (protocols.md), keeps the successful episodes (an episode ends
at its first step with coverage > 0.95, so it is trimmed there), and writes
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
from gpi.data.replay import write_replay_buffer
from gpi.eval.harness import evaluate
from gpi.eval.protocols import check_generation_seeds
from gpi.eval.results import versions

__all__ = ["generate_pusht_demos", "code_version"]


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
    **run_on,
) -> dict:
    """Run the runner `spec` on `seeds` (reserved generation seeds), keep the successful
    episodes (all with `keep_success=False`), write them to `out` (a `.zarr` replay
    buffer); return the provenance written with them.

    Episodes run in blocks of `block` seeds, so that only kept episodes' images
    stay in memory. `preset`: the name the configuration started from (recorded).
    `run_on`: the harness's workers / executor / address.
    """
    check_generation_seeds("pusht", seeds)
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
