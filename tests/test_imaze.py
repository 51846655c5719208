"""I-Maze rules, pinned: layout, beam and occlusion, which goal pays, horizon, shaping, seeding."""

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from envs.imaze import FORWARD, GREEN, NOOP, RED, TURN_LEFT, TURN_RIGHT, IMazeEnv

UP, RIGHT, DOWN, LEFT = range(4)


def reset_with(env: IMazeEnv, colour: int | None = None, heading: int | None = None) -> np.ndarray:
    """Reset on successive seeds until the drawn indicator colour / heading are the ones asked for."""
    for seed in range(200):
        obs, _ = env.reset(seed=seed)
        if colour in (None, env.indicator_colour) and heading in (None, env.heading):
            return obs
    raise AssertionError("no seed gave that start")


def face(env: IMazeEnv, heading: int) -> None:
    while env.heading != heading:
        env.step(TURN_RIGHT)


def walk(env: IMazeEnv, heading: int, steps: int) -> list[tuple]:
    face(env, heading)
    return [env.step(FORWARD) for _ in range(steps)]


def walk_to_goal(env: IMazeEnv, side: int) -> list[tuple]:
    """Top-left start -> along the top bar -> down the column -> along the bottom bar to a goal."""
    n, mid = env.size, env.size // 2
    out = walk(env, RIGHT, mid - 1) + walk(env, DOWN, n - 3)
    return out + walk(env, LEFT if side == 0 else RIGHT, mid - 1)


@pytest.mark.parametrize("size", [9, 15])
def test_spaces_and_layout(size):
    env = IMazeEnv(size=size)
    obs, info = env.reset(seed=0)
    assert env.observation_space == gym.spaces.Box(0, 1, (3, size), np.float32)
    assert env.action_space == gym.spaces.Discrete(4)
    assert obs.shape == (3, size) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert info == {}
    assert env.agent_pos == (1, 1)
    mid = size // 2
    free = {tuple(x) for x in np.argwhere(~env.wall)}
    expected = {(1, c) for c in range(1, size - 1)} | {(size - 2, c) for c in range(1, size - 1)}
    expected |= {(r, mid) for r in range(1, size - 1)}
    assert free == expected
    assert env.indicator == (1, size - 2)
    assert env.goals == {(size - 2, 1): GREEN, (size - 2, size - 2): RED}
    assert env.max_steps == {9: 150, 15: 350}[size]


def test_beam_sees_indicator_and_first_wall():
    env = IMazeEnv(size=9)
    for colour in (GREEN, RED):
        obs = reset_with(env, colour=colour, heading=RIGHT)
        # own cell (1,1) .. (1,7): free; the indicator is at (1,7) = k 6; the wall (1,8) = k 7
        expected = np.zeros((3, 9), np.float32)
        expected[0, 7] = 1
        expected[1 + colour, 6] = 1
        np.testing.assert_array_equal(obs, expected)


def test_cells_beyond_the_first_wall_are_occluded():
    env = IMazeEnv(size=9)
    reset_with(env, heading=DOWN)
    obs = env.step(NOOP)[0]
    # (2,1) is wall; (3,1)...(8,1) are walls too but hidden behind it
    expected = np.zeros((3, 9), np.float32)
    expected[0, 1] = 1
    np.testing.assert_array_equal(obs, expected)
    # at the top of the column, looking down: 7 free cells then the outer wall
    walk(env, RIGHT, 3)
    face(env, DOWN)
    obs = env.step(NOOP)[0]
    expected = np.zeros((3, 9), np.float32)
    expected[0, 7] = 1
    np.testing.assert_array_equal(obs, expected)


def test_standing_on_the_indicator_shows_it_in_the_own_cell():
    env = IMazeEnv(size=9)
    reset_with(env, colour=RED)
    obs = walk(env, RIGHT, 6)[-1][0]
    assert env.agent_pos == (1, 7)
    assert obs[2, 0] == 1 and obs[0, 1] == 1 and obs.sum() == 2


def test_turns_are_the_agents_own_as_seen_from_above():
    env = IMazeEnv(size=9)
    reset_with(env, heading=UP)
    env.step(TURN_RIGHT)
    assert env.heading == RIGHT
    env.step(FORWARD)
    assert env.agent_pos == (1, 2)  # right in the image = increasing column
    env.step(TURN_LEFT)
    env.step(TURN_LEFT)
    assert env.heading == LEFT
    env.step(FORWARD)
    assert env.agent_pos == (1, 1)


def test_walls_block_and_noop_does_nothing():
    env = IMazeEnv(size=9)
    reset_with(env, heading=UP)
    for action in (FORWARD, NOOP):
        env.step(action)
        assert env.agent_pos == (1, 1) and env.heading == UP


@pytest.mark.parametrize("colour", [GREEN, RED])
@pytest.mark.parametrize("side", [0, 1])
def test_which_goal_pays_for_which_colour(colour, side):
    env = IMazeEnv(size=9)
    reset_with(env, colour=colour)
    steps = walk_to_goal(env, side)
    for _, reward, terminated, truncated, info in steps[:-1]:
        assert reward == 0 and not terminated and not truncated and "is_success" not in info
    _, reward, terminated, truncated, info = steps[-1]
    correct = (colour == GREEN) == (side == 0)
    assert terminated and not truncated
    assert reward == (1.0 if correct else 0.0)
    assert info["is_success"] is correct


def test_truncation_at_the_horizon():
    env = IMazeEnv(size=9)
    env.reset(seed=0)
    for t in range(1, 151):
        _, reward, terminated, truncated, info = env.step(NOOP)
        assert reward == 0 and not terminated
        assert truncated == (t == 150)
    assert info["is_success"] is False


def test_reaching_a_goal_on_the_last_step_is_termination_not_truncation():
    env = IMazeEnv(size=9, max_steps=3 + 6 + 3 + 2)  # the walk takes at most 14 steps with turns
    reset_with(env, colour=GREEN, heading=RIGHT)
    env.max_steps = 3 + 1 + 6 + 1 + 3  # forward 3, turn, forward 6, turn, forward 3
    _, _, terminated, truncated, info = walk_to_goal(env, 0)[-1]
    assert env._t == env.max_steps
    assert terminated and not truncated and info["is_success"]


def test_shaping_pays_once_per_central_column_cell_on_15():
    env = IMazeEnv(size=15)
    reset_with(env, colour=GREEN)
    rewards = [s[1] for s in walk(env, RIGHT, 6)]
    assert rewards == [0.0] * 5 + [0.01]  # (1,7) is the top of the column
    rewards = [s[1] for s in walk(env, DOWN, 3)]
    assert rewards == [0.01] * 3
    rewards = [s[1] for s in walk(env, UP, 3)]  # back up: already visited
    assert rewards == [0.0] * 3
    rewards = [s[1] for s in walk(env, DOWN, 12)]
    assert rewards == [0.0] * 3 + [0.01] * 9  # rows 5..13, the junction with the bottom bar included
    steps = walk(env, LEFT, 6)
    assert [s[1] for s in steps] == [0.0] * 5 + [1.0]
    assert steps[-1][2]


def test_no_shaping_on_9():
    env = IMazeEnv(size=9)
    reset_with(env, colour=GREEN)
    rewards = [s[1] for s in walk_to_goal(env, 0)]
    assert rewards == [0.0] * (len(rewards) - 1) + [1.0]


def test_seeding_is_reproducible_and_draws_colour_and_heading():
    a, b = IMazeEnv(size=9), IMazeEnv(size=9)
    actions = np.random.default_rng(0).integers(4, size=300)
    for seed in range(5):
        oa, ob = a.reset(seed=seed)[0], b.reset(seed=seed)[0]
        np.testing.assert_array_equal(oa, ob)
        for action in actions:
            sa, sb = a.step(action), b.step(action)
            np.testing.assert_array_equal(sa[0], sb[0])
            assert sa[1:] == sb[1:]
            if sa[2] or sa[3]:
                break
    colours, headings = [], []
    for seed in range(400):
        a.reset(seed=seed)
        colours.append(a.indicator_colour)
        headings.append(a.heading)
    assert 0.4 < np.mean(colours) < 0.6
    assert np.bincount(headings, minlength=4).min() > 70


def test_observations_are_fresh_arrays():
    env = IMazeEnv(size=9)
    obs, _ = env.reset(seed=0)
    obs[:] = 1
    assert env.step(NOOP)[0].max() <= 1 and env.step(NOOP)[0].sum() < obs.sum()


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"size": 4}, "size"),
        ({"size": 3}, "size"),
        ({"size": 10}, "size"),
        ({"max_steps": 0}, "max_steps"),
        ({"shaping_reward": -1.0}, "shaping_reward"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_arguments_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        IMazeEnv(**kwargs)


def test_bad_action_is_an_error():
    env = IMazeEnv(size=9)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(7)


def test_render_rgb_array_and_ansi():
    env = IMazeEnv(size=9, render_mode="rgb_array")
    reset_with(env, colour=RED, heading=RIGHT)
    image = env.render()
    assert image.shape == (9 * 16, 9 * 16, 3) and image.dtype == np.uint8
    agent_cell = image[16:32, 16:32]
    assert (agent_cell == [255, 140, 0]).all(axis=-1).sum() > 20
    # the arrow points right: its tip is in the cell's right half, its wide base in the left
    mask = (agent_cell == [255, 140, 0]).all(axis=-1)
    assert mask[:, :8].sum() > mask[:, 8:].sum() > 0
    indicator = image[16:32, 7 * 16 : 8 * 16].reshape(-1, 3)
    assert (indicator == [210, 50, 50]).all(axis=-1).mean() > 0.5

    env = IMazeEnv(size=9, render_mode="ansi")
    reset_with(env, colour=GREEN, heading=DOWN)
    text = env.render()
    rows = text.splitlines()
    assert len(rows) == 9 and all(len(r) == 9 for r in rows)
    assert rows[1][1] == "v" and rows[1][7] == "G" and rows[7][1] == "o" and rows[0] == "#" * 9
    assert IMazeEnv.metadata["render_fps"] > 0
