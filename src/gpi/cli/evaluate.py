"""`gpi eval TASK`: every task through the one harness (gpi.eval.harness), its command
line from its package (`gpi.tasks.<task>.cli`, registered in `gpi.registry`), and
`gpi eval env:ENV_ID` for any Gymnasium env with a declared policy; `gpi viz TASK`: the
same options, one episode recorded for Rerun (gpi.eval.viz)."""

from __future__ import annotations

import argparse

from gpi.cli.common import add_seed_arguments, at_least_one, executor_options, require
from gpi.cli.paths import PathOption, input_path, output_path
from gpi.cli.runs import add_vector_run_arguments, add_viz_arguments, evaluate_and_write
from gpi.declared import read_declaration
from gpi.eval.gym_env import env_protocols
from gpi.eval.protocols import resolve_seeds
from gpi.eval.viz import RECORDING_SUFFIX
from gpi.registry import TASKS, task_cli

__all__ = ["add_parsers", "split_env_task"]

# eval options `gpi viz` does not take: (flag, dest)
VIZ_REFUSED = (("--seeds", "seeds"), ("--episodes", "episodes"),
               ("--policy-seeds", "policy_seeds"), ("--video", "video"),
               ("--workers", "workers"), ("--address", "address"))  # fmt: skip


def _parser_eval_env(esub) -> None:
    """`gpi eval env:ENV_ID` (the command line's `env:ID` reaches this parser as
    `env --env-id ID`: `split_env_task`)"""
    e = esub.add_parser(
        "env",
        help="env:ENV_ID — any Gymnasium env, with a policy file of a declared task "
        "(`gpi fit --data D --spec S.toml`)",
        description="`gpi eval env:ENV_ID --policy-file F`: the declaration inside F maps the "
        "env's observations to the state and the policy's output to env actions; the "
        "protocols are those of the task registered for the env (PushT's for "
        "gym_pusht/PushT-v0), else --seeds.",
    )
    e.add_argument("--env-id", default=None, help=argparse.SUPPRESS)
    e.add_argument(
        "--policy-file",
        required=True,
        action=input_path("file"),
        help="from `gpi fit --data D --spec S`",
    )
    e.add_argument("--protocol", default=None, help="a protocol of the env's task (its first)")
    add_seed_arguments(e, "A:B, env seeds A..B-1", "number of episodes (with --seed)")
    e.add_argument(
        "--policy-seeds", type=at_least_one, default=None, help="policy seeds per env seed"
    )
    e.add_argument("--max-steps", type=at_least_one, default=None, help="override the step limit")
    add_vector_run_arguments(e)
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=_cmd_eval_env)


def _cmd_eval_env(args: argparse.Namespace) -> int:
    require("eval env", ("gymnasium",), "pusht")
    decl = read_declaration(args.policy_file)  # the runner builds the policy, once
    env_id = args.env_id or decl.env.id
    if not env_id:
        raise ValueError("env: give env:ENV_ID (the declaration names no env.id)")
    protocols = env_protocols(env_id, decl.env.protocols)
    protocol, seeds, policy_seeds, max_steps = resolve_seeds(
        protocols, args.protocol, args.seeds, args.seed, args.episodes, args.policy_seeds
    )
    if decl.env.max_steps is not None:
        max_steps = decl.env.max_steps
    spec = {"policy_file": args.policy_file, "env_id": env_id,
            "reset": protocols[args.protocol or next(iter(protocols))].reset,
            "protocols": decl.env.protocols,
            # frames only for videos and recordings (robosuite renders with every step)
            "render": bool(args.video or args.viz or getattr(args, "viz_file", None)),
            "io_dtype": args.io_dtype}  # fmt: skip
    run_on = executor_options(args)
    return evaluate_and_write(
        "env", spec, seeds, args, run_on, n_videos=None, protocol=protocol,
        policy_seeds=policy_seeds, envs=args.envs,
        max_steps=max_steps if args.max_steps is None else args.max_steps,
    )  # fmt: skip


def split_env_task(argv: list[str]) -> list[str]:
    """`eval env:ID …` / `viz env:ID …` → `eval env --env-id ID …` (argparse's task
    names are fixed words; an env id is the user's)."""
    out = list(argv)
    for i, tok in enumerate(out[:-1]):
        if tok in ("eval", "viz") and out[i + 1].startswith("env:"):
            env_id = out[i + 1][len("env:") :]
            if not env_id:
                raise SystemExit("gpi: env: expected env:ENV_ID (e.g. env:gym_pusht/PushT-v0)")
            out[i + 1 : i + 2] = ["env", "--env-id", env_id]
            break
    return out


def _task_parsers():
    """The `gpi eval` / `gpi viz` parsers: env:ENV_ID, then each registered task's."""
    return [_parser_eval_env] + [task_cli(t) for t in TASKS.values() if t.cli_ref]


def add_parsers(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a policy on a benchmark protocol → results.json")
    esub = p.add_subparsers(dest="task", metavar="TASK", required=True)
    for build in _task_parsers():
        build(esub)
    for task in esub.choices.values():
        add_viz_arguments(task)
    v = sub.add_parser(
        "viz",
        help="record one episode for Rerun (.rrd): the eval options, --seed S, --out FILE.rrd",
    )
    vsub = v.add_subparsers(dest="task", metavar="TASK", required=True)
    for build in _task_parsers():
        build(vsub)
    for task in vsub.choices.values():
        for action in task._actions:  # under viz, --out is the recording
            if action.dest == "out" and isinstance(action, PathOption):
                action.suffixes, action.help = (RECORDING_SUFFIX,), "the recording (FILE.rrd)"
        task.add_argument("--plot", default=None, metavar="FILE.png",
                          action=output_path("file", (".png",)),
                          help="also draw the recording's weights, distances, dominant demo "
                          "and flows over the steps")  # fmt: skip
        task.set_defaults(eval_func=task.get_default("func"), func=_cmd_viz, viz=None,
                          viz_episodes=None)  # fmt: skip


def _cmd_viz(args: argparse.Namespace) -> int:
    """`gpi viz TASK --seed S … --out FILE.rrd`: the eval command, one episode recorded."""
    if not args.out:
        raise ValueError("--out FILE.rrd: where the recording goes")
    if getattr(args, "seed", None) is None:
        raise ValueError("--seed S: the episode to record")
    # one episode, policy seed 0: what picks or writes several has no place here
    given = [flag for flag, dest in VIZ_REFUSED if getattr(args, dest, None) is not None]
    given += [f for f, dest, default in (("--envs", "envs", 1), ("--executor", "executor",
              "local")) if getattr(args, dest, default) != default]  # fmt: skip
    if given:
        raise ValueError(f"{', '.join(given)}: gpi viz records one episode (--seed S, "
                         "policy seed 0) into --out; for more, gpi eval … --viz DIR")  # fmt: skip
    args.episodes = 1
    args.viz_file, args.out = args.out, None
    return args.eval_func(args)
