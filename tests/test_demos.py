import numpy as np
import pytest

from gpi.demos import DemoError, Demos, parse_actuated


def test_flat_storage_and_offsets():
    a, b = np.zeros((3, 2)), np.ones((4, 2))
    d = Demos.from_episodes([a, b])
    assert d.n_episodes == 2 and d.n_states == 7
    assert d.starts.tolist() == [0, 3] and d.ends.tolist() == [3, 7]
    assert d.episode_of.tolist() == [0, 0, 0, 1, 1, 1, 1]
    s, u = d.episode(1)
    assert np.array_equal(s, b) and u.shape == (4, 2)


def test_tangents_are_forward_differences_of_actuated_part_and_zero_at_end():
    s = np.array([[0.0, 0.0, 5.0], [1.0, 2.0, 6.0], [3.0, 2.0, 7.0]])
    d = Demos.from_episodes([s], actuated=[0, 1])
    assert d.derived_actions
    assert np.array_equal(d.actions, [[1.0, 2.0], [2.0, 0.0], [0.0, 0.0]])
    assert np.array_equal(d.project(s), s[:, :2])


def test_given_actions_are_kept():
    s = np.zeros((3, 2))
    u = np.arange(6.0).reshape(3, 2)
    d = Demos.from_episodes([s], [u])
    assert not d.derived_actions and np.array_equal(d.actions, u)


@pytest.mark.parametrize(
    "states, actions, actuated, message",
    [
        ([np.zeros((3, 2)), np.zeros((1, 2))], None, None, "episode 1: needs at least 2 states"),
        ([np.zeros((3, 2)), np.zeros((3, 3))], None, None, "episode 1: states have 3 coordinates"),
        ([np.array([[0, 0], [np.nan, 1.0]])], None, None, "episode 0: states contain NaN or inf"),
        ([np.zeros(3)], None, None, "episode 0: states must be 2-D"),
        ([np.zeros((3, 2))], [np.zeros((2, 2))], None, "episode 0: 2 actions for 3 states"),
        (
            [np.zeros((3, 2))],
            [np.zeros((3, 1))],
            None,
            "episode 0: actions have 1 dims, expected 2",
        ),
        ([np.zeros((3, 2))], [np.full((3, 2), np.inf)], None, "episode 0: actions contain NaN"),
        ([np.zeros((3, 2))], [np.zeros((3, 2))] * 2, None, "actions: 2 episodes given for 1"),
        ([], None, None, "no episodes"),
        (np.zeros((3, 2)), None, None, "wrap a single episode"),
        ([np.zeros((3, 2))], None, [5], "actuated: index out of range"),
        ([np.zeros((3, 2))], None, [0, 0], "actuated: repeated index"),
    ],
)
def test_validation_names_episode_and_problem(states, actions, actuated, message):
    with pytest.raises(DemoError if actuated is None else ValueError, match=message):
        Demos.from_episodes(states, actions, actuated=actuated)


def test_parse_actuated_forms():
    assert parse_actuated(None, 3).tolist() == [0, 1, 2]
    assert parse_actuated(slice(0, 2), 3).tolist() == [0, 1]
    assert parse_actuated([-1], 3).tolist() == [2]
    with pytest.raises(ValueError, match="actuated"):
        parse_actuated([], 3)
