"""Adroit hand (gymnasium-robotics): the DAPG expert policies and their demonstrations.

D4RL's Adroit `*-expert` datasets were recorded from the DAPG expert
policies; those datasets cannot be downloaded here, but the policies ship
with gpi as plain arrays (`gpi/data/adroit/`, Apache-2.0), so the same kind
of demonstrations can be made: `generate_adroit_demos` runs the expert in the
real env (numpy forward pass, no torch) with D4RL's sampled actions (or the
mean), and keeps the successful episodes unless told otherwise.

Needs the `adroit` extra (gymnasium-robotics, mujoco).

Parts, as in `gpi.tasks.robomimic` and `gpi.tasks.aloha`: the env and its control
ranges (`env`), the DAPG experts (`experts`), the demonstrations they make, cached and
loaded (`generate`), GPI on the hand (`policy`) and the evaluation runner (`runner`).
"""

from gpi.tasks.adroit.env import _RANGES as _RANGES
from gpi.tasks.adroit.env import ADROIT_TASKS, make_adroit_env
from gpi.tasks.adroit.env import action_ranges as action_ranges
from gpi.tasks.adroit.experts import NOISE as NOISE
from gpi.tasks.adroit.experts import ExpertController, ExpertPolicy
from gpi.tasks.adroit.generate import (
    adroit_demos,
    default_adroit_demos,
    demo_seed_range,
    generate_adroit_demos,
    load_adroit_demos,
    load_door_human_demos,
    save_adroit_demos,
)
from gpi.tasks.adroit.policy import ADROIT_JOINTS, ADROIT_PRESETS, AdroitConfig, AdroitGPI
from gpi.tasks.adroit.runner import STRICT_SUCCESS_STEPS as STRICT_SUCCESS_STEPS
from gpi.tasks.adroit.runner import AdroitEpisodeRunner, adroit_policy

__all__ = [
    "ADROIT_JOINTS",
    "ADROIT_PRESETS",
    "ADROIT_TASKS",
    "AdroitConfig",
    "adroit_demos",
    "save_adroit_demos",
    "AdroitGPI",
    "ExpertController",
    "ExpertPolicy",
    "default_adroit_demos",
    "demo_seed_range",
    "AdroitEpisodeRunner",
    "adroit_policy",
    "load_adroit_demos",
    "generate_adroit_demos",
    "load_door_human_demos",
    "make_adroit_env",
]
