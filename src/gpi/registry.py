"""The registry of tasks: every task registers itself here, in `TASKS`, once: its
episode runner (the harness's `RUNNERS` are read from here), its evaluation
protocols (seeds, step limits, reset rules), the Gymnasium env ids it evaluates (so
`gpi eval env:ID` finds the protocols of a declared task on that env), its named reset rules and its
declaration (`tasks/<task>/spec.toml`, where it has one). Entries name
"module:attribute" and are imported when first used: the core imports no
simulator.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from gpi.eval.protocols import Protocol, check_demo_seed_overlap
from gpi.spec import shipped_declaration

__all__ = [
    "TASKS",
    "TaskEntry",
    "load_task_policy_file",
    "register_task",
    "task_cli",
    "task_for_env",
    "task_report",
    "task_of_policy_file",
    "task_spec",
]


def _resolve(ref: str):
    module, name = ref.split(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class TaskEntry:
    """One registered task (see the module doc)."""

    name: str
    runner: str  # "module:Class" of its episode runner
    protocols_ref: str | None = None  # "module:DICT" of its Protocol table
    env_ids: tuple[str, ...] = ()
    reset_rules_ref: dict = field(default_factory=dict)  # rule → "module:fn(seed) -> options"
    demo_seeds_ref: str | None = None  # "module:RANGE" its demos came from
    spec_file: str | None = None  # its declaration, a file of its package
    policy_file_ref: str | None = None  # "module:fn(policy, path, n_envs)": its own files
    policy_file_kind: str | None = None  # the metadata "task" of those files
    cli_ref: str | None = None  # "module:add_eval_parser": its `gpi eval TASK` command
    report_ref: str | None = None  # "module:fn(paths) -> markdown": its `gpi report` section

    def protocols(self) -> dict:
        if self.protocols_ref is None:
            return {"custom": Protocol("custom", (0, 50), reset="env", note="--seeds")}
        return dict(_resolve(self.protocols_ref))

    def reset_rules(self) -> dict:
        return {k: _resolve(v) for k, v in self.reset_rules_ref.items()}

    def demo_seed_range(self) -> tuple[int, int] | None:
        """The seeds the task's demos were recorded or generated from (never tuned on)."""
        if self.demo_seeds_ref is None:
            return None
        r = _resolve(self.demo_seeds_ref)
        return (r.start, r.stop)

    def check_seeds(self, seeds) -> None:
        """Refuse evaluation seeds that overlap those the task's demos came from."""
        check_demo_seed_overlap(tuple(seeds), self.demo_seed_range())


TASKS: dict[str, TaskEntry] = {}


def register_task(entry: TaskEntry) -> None:
    TASKS[entry.name] = entry


def task_of_policy_file(meta: dict) -> TaskEntry | None:
    """The task whose own policy files (`gpi fit TASK`) have this metadata."""
    for t in TASKS.values():
        if t.policy_file_kind is not None and meta.get("task") == t.policy_file_kind:
            return t
    return None


def load_task_policy_file(entry: TaskEntry, policy, path, n_envs: int = 1):
    """The controller of a task's own policy file, from its loaded `policy`."""
    return _resolve(entry.policy_file_ref)(policy, path, n_envs)


def task_cli(entry: TaskEntry):
    """The task's `add_eval_parser(esub)`: its `gpi eval` / `gpi viz` command."""
    return _resolve(entry.cli_ref)


def task_report(entry: TaskEntry):
    """The task's `gpi report` section: results file paths → markdown."""
    return _resolve(entry.report_ref)


def task_for_env(env_id: str) -> TaskEntry | None:
    for t in TASKS.values():
        if env_id in t.env_ids:
            return t
    return None


def task_spec(name: str):
    """The declaration a registered task ships (`gpi.spec.TaskSpec`)."""
    entry = TASKS[name]
    if entry.spec_file is None:
        raise ValueError(f"task {name}: ships no declaration")
    package, _, file = entry.spec_file.rpartition("/")
    return shipped_declaration(package, file)


register_task(TaskEntry(
    "pusht", "gpi.tasks.pusht.runner:PushTEpisodeRunner",
    "gpi.tasks.pusht.protocols:PUSHT_PROTOCOLS", env_ids=("gym_pusht/PushT-v0",),
    reset_rules_ref={"dp": "gpi.tasks.pusht.env:dp_reset_options"},
    demo_seeds_ref="gpi.tasks.pusht.protocols:DEMO_SEEDS",
    spec_file="gpi.tasks.pusht/spec.toml",
    policy_file_ref="gpi.tasks.pusht.controller:load_controller", policy_file_kind="pusht",
    cli_ref="gpi.tasks.pusht.cli:add_eval_parser",
))  # fmt: skip
register_task(TaskEntry("maze", "gpi.tasks.maze.runner:MazeEpisodeRunner",
                        env_ids=("PointMaze_UMaze-v3", "PointMaze_Medium-v3",
                                 "PointMaze_Large-v3"),
                        spec_file="gpi.tasks.maze/spec.toml",
                        cli_ref="gpi.tasks.maze.cli:add_eval_parser",
    report_ref="gpi.tasks.maze.report:maze_section"))  # fmt: skip
register_task(TaskEntry("adroit", "gpi.tasks.adroit.runner:AdroitEpisodeRunner",
                        "gpi.tasks.adroit.protocols:ADROIT_PROTOCOLS",
                        env_ids=("AdroitHandDoor-v1", "AdroitHandHammer-v1", "AdroitHandPen-v1",
                                 "AdroitHandRelocate-v1"),
                        cli_ref="gpi.tasks.adroit.cli:add_eval_parser",
    report_ref="gpi.tasks.adroit.report:adroit_section"))  # fmt: skip
register_task(TaskEntry(
    "robomimic", "gpi.tasks.robomimic.runner:RobomimicEpisodeRunner",
    "gpi.tasks.robomimic.protocols:ROBOMIMIC_PROTOCOLS",
    env_ids=("gpi_robomimic/Lift-v0", "gpi_robomimic/Can-v0", "gpi_robomimic/Square-v0"),
    cli_ref="gpi.tasks.robomimic.cli:add_eval_parser",
    report_ref="gpi.tasks.robomimic.report:robomimic_section",
))  # fmt: skip
register_task(TaskEntry(
    "aloha", "gpi.tasks.aloha.runner:AlohaEpisodeRunner",
    "gpi.tasks.aloha.protocols:ALOHA_PROTOCOLS",
    env_ids=("gpi_aloha/TransferCube-v0", "gpi_aloha/Insertion-v0"),
    cli_ref="gpi.tasks.aloha.cli:add_eval_parser",
    report_ref="gpi.tasks.aloha.report:aloha_section",
))  # fmt: skip
