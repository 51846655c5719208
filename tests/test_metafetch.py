"""Meta-Fetch rules, pinned: view, walls, collection order, reset-on-wrong, no double pay, rounds."""

import numpy as np
import pytest

from envs.metafetch import COLLECTED, FORWARD, FREE, OBJECT, TURN_LEFT, TURN_RIGHT, WALL, MetaFetchEnv

UP, RIGHT, DOWN, LEFT = range(4)


def face(env: MetaFetchEnv, heading: int) -> None:
    while env.heading != heading:
        env.step(TURN_RIGHT)


def go(env: MetaFetchEnv, heading: int, steps: int = 1) -> list[float]:
    face(env, heading)
    return [env.step(FORWARD)[1] for _ in range(steps)]


def cell_types(obs: np.ndarray) -> np.ndarray:
    """(15, 3) cell types from a one-hot observation."""
    return obs.argmax(axis=0)


@pytest.mark.parametrize("k", [3, 4])
def test_spaces_and_one_hot_view(k):
    env = MetaFetchEnv(num_objects=k)
    obs, info = env.reset(seed=0)
    assert obs.shape == (4, 15, 3) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert env.action_space.n == 3
    assert info == {"fetched": 0}
    positions = [*env.object_positions, env.agent_pos]
    assert len(set(positions)) == k + 1
    assert sorted(env.order) == list(range(k))
    for action in np.random.default_rng(0).integers(3, size=300):
        obs = env.step(action)[0]
        np.testing.assert_array_equal(obs.sum(axis=0), np.ones((15, 3)))


def test_view_layout_and_outside_reads_as_wall():
    env = MetaFetchEnv(num_objects=3)
    layout = {
        "agent_pos": (3, 0),
        "heading": RIGHT,
        "object_positions": [(3, 2), (2, 4), (6, 6)],
        "order": [0, 1, 2],
    }
    types = cell_types(env.reset(options=layout)[0])
    # looking right along row 3 from (3,0): cells (3,1)..(3,6) then wall; left = row 2, right = row 4
    assert types[:, 1].tolist() == [FREE, OBJECT] + [FREE] * 4 + [WALL] * 9
    assert types[:, 0].tolist() == [FREE] * 3 + [OBJECT] + [FREE] * 2 + [WALL] * 9
    assert types[:, 2].tolist() == [FREE] * 6 + [WALL] * 9
    # facing the room's wall from its left edge: outside reads as wall, sides included
    assert (look(env, LEFT) == WALL).all()


def test_left_and_right_in_the_view_follow_the_heading():
    env = MetaFetchEnv(num_objects=3)
    layout = {
        "agent_pos": (3, 3),
        "heading": UP,
        "object_positions": [(2, 2), (0, 0), (6, 6)],
        "order": [0, 1, 2],
    }
    types = cell_types(env.reset(options=layout)[0])
    assert types[0].tolist() == [OBJECT, FREE, FREE]  # (2,2) is ahead-left when facing up
    types = cell_types(env.step(TURN_LEFT)[0])  # facing left: (2,2) is now ahead-right
    assert types[0].tolist() == [FREE, FREE, OBJECT]


def look(env: MetaFetchEnv, heading: int) -> np.ndarray:
    """Turn to `heading` and return the cell types then in view."""
    face(env, (heading + 1) % 4)
    return cell_types(env.step(TURN_LEFT)[0])


def test_collection_order_reset_on_wrong_and_no_double_pay():
    env = MetaFetchEnv(num_objects=3)
    a, b, c = (0, 1), (0, 2), (1, 0)
    env.reset(
        options={"agent_pos": (0, 0), "heading": RIGHT, "object_positions": [a, b, c], "order": [0, 1, 2]}
    )

    assert go(env, RIGHT) == [1.0]  # A is first: collected, pays
    # A -> (1,1) -> C: C is not next (B is), so every object resets and C pays nothing
    assert go(env, DOWN) + go(env, LEFT) == [0.0, 0.0]
    assert env.agent_pos == c
    assert look(env, UP)[0, 1] == FREE and look(env, RIGHT)[0, 0] == OBJECT  # A is uncollected again
    # back to A: first in the order again, but it already paid this round
    assert go(env, UP) + go(env, RIGHT) == [0.0, 0.0]
    assert env.agent_pos == a
    assert go(env, RIGHT) == [1.0]  # B pays: it had not paid this round
    # walking back over collected A and onto collected B again changes nothing
    assert go(env, LEFT) + go(env, RIGHT) == [0.0, 0.0]
    # C completes the round: it pays, fetched becomes 1, and every object is uncollected again
    assert go(env, DOWN) + go(env, LEFT, 2) == [0.0, 0.0, 1.0]
    assert env.fetched == 1 and env.agent_pos == c
    types = look(env, RIGHT)  # from C facing right, row 0 (A, B) is on the left
    assert types[0, 0] == OBJECT and types[1, 0] == OBJECT
    # a new round: A pays again, the agent going on from where it stands
    assert go(env, UP) + go(env, RIGHT) == [0.0, 1.0]


def test_collected_objects_show_as_collected():
    env = MetaFetchEnv(num_objects=3)
    layout = {
        "agent_pos": (0, 0),
        "heading": RIGHT,
        "object_positions": [(0, 1), (0, 2), (6, 6)],
        "order": [1, 0, 2],
    }
    env.reset(options=layout)
    assert go(env, RIGHT) == [0.0]  # A is not first: a reset, with nothing collected yet
    assert go(env, RIGHT) == [1.0]  # B is first
    assert look(env, LEFT)[0, 1] == OBJECT  # A, uncollected
    assert go(env, LEFT) == [1.0]  # A is second
    assert look(env, RIGHT)[0, 1] == COLLECTED  # B
    assert look(env, LEFT)[0, 1] == FREE and look(env, DOWN)[0, 1] == FREE


def test_episode_is_300_steps_with_success_and_fetched():
    env = MetaFetchEnv(num_objects=3)
    env.reset(
        options={
            "agent_pos": (0, 0),
            "heading": RIGHT,
            "object_positions": [(0, 1), (0, 2), (0, 3)],
            "order": [0, 1, 2],
        }
    )
    for t in range(1, 301):
        _, _, terminated, truncated, info = env.step(FORWARD if t <= 3 else TURN_LEFT)
        assert not terminated and truncated == (t == 300)
        assert info["fetched"] == (1 if t >= 3 else 0)
        assert ("is_success" in info) == (t == 300)
    assert info["is_success"] is True
    env.reset(seed=0)
    for _ in range(300):
        info = env.step(TURN_LEFT)[-1]
    assert info["is_success"] is False and info["fetched"] == 0


def test_seeding_is_reproducible():
    a, b = MetaFetchEnv(), MetaFetchEnv()
    actions = np.random.default_rng(0).integers(3, size=300)
    for seed in range(3):
        np.testing.assert_array_equal(a.reset(seed=seed)[0], b.reset(seed=seed)[0])
        assert a.order == b.order and a.object_positions == b.object_positions
        for action in actions:
            sa, sb = a.step(action), b.step(action)
            np.testing.assert_array_equal(sa[0], sb[0])
            assert sa[1:] == sb[1:]
    a.reset(seed=1)
    b.reset(seed=2)
    assert (a.order, a.object_positions) != (b.order, b.object_positions)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"num_objects": 0}, "num_objects"),
        ({"num_objects": 49}, "num_objects"),
        ({"room_size": 1}, "room_size"),
        ({"max_steps": 0}, "max_steps"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_arguments_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        MetaFetchEnv(**kwargs)


@pytest.mark.parametrize(
    "options, name",
    [
        ({"agent_pos": (7, 0)}, "agent_pos"),
        ({"heading": 4}, "heading"),
        ({"order": [0, 0, 1]}, "order"),
        ({"object_positions": [(0, 0), (0, 0), (1, 1)]}, "object_positions"),
        ({"colour": 1}, "unknown"),
        ({"agent_pos": (0, 0), "object_positions": [(0, 0), (0, 1), (1, 1)]}, "agent_pos"),
    ],
)
def test_bad_reset_options_name_the_option(options, name):
    with pytest.raises(ValueError, match=name):
        MetaFetchEnv(num_objects=3).reset(options=options)


def test_render_rgb_array_and_ansi():
    layout = {
        "agent_pos": (0, 0),
        "heading": DOWN,
        "object_positions": [(0, 1), (3, 3), (6, 6)],
        "order": [0, 1, 2],
    }
    env = MetaFetchEnv(num_objects=3, render_mode="rgb_array")
    env.reset(options=layout)
    image = env.render()
    assert image.shape == (9 * 16, 9 * 16, 3) and image.dtype == np.uint8
    mask = (image[16:32, 16:32] == [255, 140, 0]).all(axis=-1)
    assert mask[:8].sum() > mask[8:].sum() > 0  # pointing down: the wide base is at the top
    env = MetaFetchEnv(num_objects=3, render_mode="ansi")
    env.reset(options={**layout, "heading": RIGHT})
    env.step(FORWARD)
    rows = env.render().splitlines()
    assert len(rows) == 9 and rows[0] == "#" * 9
    assert rows[1][1:3] == ".>" and rows[4][4] == "o" and rows[7][7] == "o"


@pytest.mark.parametrize("fixed", ["agent_pos", "object_positions"])
def test_a_fixed_layout_never_puts_an_object_under_the_agent(fixed):
    env = MetaFetchEnv(num_objects=3)
    options = (
        {"agent_pos": (2, 3)} if fixed == "agent_pos" else {"object_positions": [(0, 0), (1, 1), (2, 2)]}
    )
    for seed in range(2000):
        env.reset(seed=seed, options=options)
        assert env._pos not in env._objects.tolist(), f"seed {seed}: an object under the agent"
