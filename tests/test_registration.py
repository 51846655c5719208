"""Registration with gymnasium and both env checkers."""

import subprocess
import sys
import warnings

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
import sb3_ald  # noqa: F401

# SB3's advice for observations that are neither 1-D nor images; everything else is a real warning.
SB3_SHAPE_ADVICE = ("non-1D", "image", "channel", "shape")


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("module", ["sb3_ald", "envs"])
def test_importing_either_package_registers_the_envs(module):
    code = f"import gymnasium as gym, {module}\nfor i in {envs.ENV_IDS!r}: gym.make(i).reset(seed=0)"
    result = run_python(code)
    assert result.returncode == 0, result.stderr


def test_envs_prefix_needs_no_import():
    result = run_python("import gymnasium as gym; gym.make('envs:IMaze-9-v0').reset(seed=0)")
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
@pytest.mark.parametrize("render_mode", [None, "rgb_array", "ansi"])
def test_gymnasium_checker_passes_without_warnings(env_id, render_mode):
    env = gym.make(env_id, render_mode=render_mode).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env, skip_render_check=render_mode is None)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_sb3_checker_passes_with_only_its_shape_advice(env_id):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(gym.make(env_id).unwrapped)
    others = [str(w.message) for w in caught if not any(a in str(w.message) for a in SB3_SHAPE_ADVICE)]
    assert others == []


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_render_fps_and_modes_in_metadata(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    assert env.metadata["render_fps"] > 0
    assert set(env.metadata["render_modes"]) == {"rgb_array", "ansi"}
    env.reset(seed=0)
    assert env.render().ndim == 3


@pytest.mark.parametrize("env_id", ["IMaze-9-v0", "MetaFetch-4-v0"])
def test_random_episodes_end_with_is_success(env_id):
    env = gym.make(env_id)
    env.action_space.seed(0)
    for episode in range(5):
        env.reset(seed=episode)
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
            done = terminated or truncated
            assert ("is_success" in info) == done
        assert isinstance(info["is_success"], bool)
