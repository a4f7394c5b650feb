"""The one demonstration type: DemoSet.head and the gpi-npz writer (Adroit's and the
maze's sets are DemoSets; their files are gpi-npz)."""

import numpy as np
import pytest

from gpi.data import load_demos
from gpi.data.gpi_npz import write_gpi_npz
from gpi.data.types import DemoSet


def _demos(rng) -> DemoSet:
    lengths = [5, 7, 4]
    return DemoSet(
        observations=[rng.normal(0, 1, (n, 3)) for n in lengths],
        actions=[rng.normal(0, 1, (n, 2)) for n in lengths],
        format="gpi-npz",
        path="<test>",
        extras={"rewards": [rng.normal(0, 1, n) for n in lengths]},
        info={"task": "t", "goals": rng.normal(0, 1, (3, 2)), "seed": 4},
    )


def test_head_cuts_episodes_their_extras_and_the_named_per_episode_info(rng):
    d = _demos(rng)
    h = d.head(2, per_episode=("goals",))
    assert h.n_episodes == 2 and h.n_steps == 12
    assert len(h.extras["rewards"]) == 2 and h.info["goals"].shape == (2, 2)
    assert h.info["seed"] == 4 and d.n_episodes == 3  # the original untouched
    with pytest.raises(ValueError, match=r"n: expected 1..3, got 4"):
        d.head(4)


def test_written_gpi_npz_reads_back_the_same(rng, tmp_path):
    d = _demos(rng)
    write_gpi_npz(d, tmp_path / "d.npz", per_episode=("goals",))
    back = load_demos(tmp_path / "d.npz")
    assert back.format == "gpi-npz" and back.n_episodes == 3
    for a, b in zip(back.observations + back.actions, d.observations + d.actions):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(back.extras["rewards"][2], d.extras["rewards"][2])
    np.testing.assert_array_equal(back.info["goals"], d.info["goals"])
    assert back.info["task"] == "t" and back.info["seed"] == 4
    bad = DemoSet(d.observations, d.actions, "gpi-npz", "<bad>", info={"goals": np.zeros((2, 2))})
    with pytest.raises(ValueError, match=r"info\['goals'\]: 2 values, 3 episodes"):
        write_gpi_npz(bad, tmp_path / "bad.npz", per_episode=("goals",))
    assert not (tmp_path / "bad.npz").exists()


def test_a_tasks_demos_are_told_by_their_tag(rng):
    d = _demos(rng)
    assert d.tagged("t", "seed", "goals") == 4
    for task, keys in (("maze", ()), ("t", ("maze",))):
        with pytest.raises(ValueError, match="<test>: not a maze demonstration file|not a t "):
            d.tagged(task, *keys)
