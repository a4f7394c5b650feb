"""`gpi validate`: how well a declaration imitates held-out demonstrations, with no
simulator (for users who have only a real robot).

The dataset's episodes are split: every `every`-th episode (from `offset`) is held
out, GPI is fitted on the others as the declaration says, and each held-out episode
is replayed open loop through the controller (its runtime reset at the episode's
start, so suppression and horizons run as they would): at each of its states the
controller's env action is compared with the demonstrator's. Reported: the mean and
median L2 error in action units, and the error relative to the size of the
demonstrator's command (for target actions the offset a − x, for delta actions the
action itself).

What the number is worth is measured, not assumed: `rank_candidates` scores the
candidates of a `gpi tune` record this way and gives Spearman's ρ between the
(negated) error and their closed-loop success (docs: Your own robot).
"""

from __future__ import annotations

import os

import numpy as np
from scipy.stats import spearmanr

from gpi.control import GPIController
from gpi.declared import DeclaredAdapter, fit_episodes, read_dataset, read_state
from gpi.spec import TaskSpec

__all__ = ["heldout_split", "rank_candidates", "validate_declared"]


def heldout_split(n: int, every: int = 5, offset: int = 0) -> tuple[list[int], list[int]]:
    """(fit episodes, held-out episodes) of n: every `every`-th from `offset` held out."""
    if every < 2:
        raise ValueError(f"every: expected >= 2 (one episode in `every` held out), got {every}")
    if not 0 <= offset < every:
        raise ValueError(f"offset: expected 0..{every - 1}, got {offset}")
    held = list(range(offset, n, every))
    fit = [i for i in range(n) if i % every != offset]
    if not held or not fit:
        raise ValueError(f"episodes: {n} cannot be split one in {every}")
    return fit, held


def validate_declared(
    data: str | os.PathLike,
    spec: TaskSpec,
    *,
    format: str = "auto",
    every: int = 5,
    offset: int = 0,
    seed: int = 0,
) -> dict:
    """The held-out action error of `spec` on dataset `data` (see the module doc)."""
    eps, info = read_dataset(data, spec, format)  # read once: fit and held-out episodes
    fit, held = heldout_split(len(eps), every, offset)
    ctl = fit_episodes([eps[i] for i in fit], info, spec, data, format=format, episodes=fit)
    a = ctl.adapter_
    data_side = DeclaredAdapter(spec, a.layout, a.references, "data", a.standard)
    data_side.prepare(ctl.policy_)
    replay = GPIController(ctl.policy_, data_side, spec.gpi.runtime)
    errors, scales, per_episode = [], [], []
    for i in held:
        arrays, actions = eps[i]
        replay.reset(seed=[seed + i], env_ids=[0])
        pred = np.stack([replay.act({k: v[t] for k, v in arrays.items()})
                         for t in range(len(actions))])  # fmt: skip
        err = np.linalg.norm(pred - actions, axis=1)
        X = read_state(spec, arrays, "data", references=a.references)
        command = actions.copy()
        if spec.action.kind == "target":
            drv = a.driven
            command[:, drv] = actions[:, drv] - X[:, a.actuated[drv]]
        errors.append(err)
        scales.append(np.linalg.norm(command, axis=1))
        per_episode.append({"episode": i, "steps": len(actions),
                            "action_error_mean": float(err.mean())})  # fmt: skip
    e, s = np.concatenate(errors), np.concatenate(scales)
    return {
        "data": str(data),
        "format": info["format"],
        "split": {"every": every, "offset": offset, "n_fit": len(fit), "n_heldout": len(held)},
        "n_heldout_steps": int(e.size),
        "action_error_mean": float(e.mean()),
        "action_error_median": float(np.median(e)),
        "relative_error": float(e.mean() / max(s.mean(), 1e-12)),
        "per_episode": per_episode,
    }


def rank_candidates(data, record: dict, *, format: str = "auto", every: int = 5,
                    log=None) -> dict:  # fmt: skip
    """Every candidate of a `gpi tune` record scored by `validate_declared`, and
    Spearman's ρ between −error and the candidates' closed-loop success (and average
    max reward where the env has one): how well the simulator-free number ranks the
    candidates the simulator ranked."""
    runs = record.get("runs") if isinstance(record, dict) else None
    if not isinstance(runs, list) or not all(
        isinstance(r, dict) and {"config", "axis", "pc_success", "avg_max_reward"} <= set(r)
        for r in runs
    ):
        raise ValueError("--rank: not a `gpi tune` record (expected {\"runs\": [{config, "
                         "axis, pc_success, avg_max_reward}, …]})")  # fmt: skip
    rows = []
    for r in runs:
        spec = TaskSpec.from_dict(r["config"])
        v = validate_declared(data, spec, format=format, every=every)
        rows.append({"axis": r["axis"], "changes": r.get("changes", {}),
                     "pc_success": r["pc_success"], "avg_max_reward": r["avg_max_reward"],
                     "action_error_mean": v["action_error_mean"],
                     "relative_error": v["relative_error"]})  # fmt: skip
        if log is not None:
            log(f"{r['axis']:>14} error {v['action_error_mean']:.4g}  success "
                f"{r['pc_success']:.0f}%")  # fmt: skip
    if len(rows) < 3:
        raise ValueError(f"record: {len(rows)} candidates; a rank correlation needs more")
    err = np.array([-r["action_error_mean"] for r in rows])
    out = {"n_candidates": len(rows), "candidates": rows}
    rho, p = spearmanr(err, [r["pc_success"] for r in rows])
    out["spearman_rho_success"], out["spearman_p_success"] = float(rho), float(p)
    if all(r["avg_max_reward"] is not None for r in rows):
        rho, p = spearmanr(err, [r["avg_max_reward"] for r in rows])
        out["spearman_rho_reward"], out["spearman_p_reward"] = float(rho), float(p)
    best = max(range(len(rows)), key=lambda i: err[i])
    out["lowest_error_candidate"] = {**rows[best], "index": best}
    return out
