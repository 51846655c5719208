"""What a new user meets in the first hour, each as SB3's own tests or a first script would meet it:
loading part of the parameters, short runs that log, non-finite env values, bad arguments, envs that
other packages register, and the zoo commands without their extra."""

import csv
import subprocess
import sys
import warnings
from collections import OrderedDict

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import RecallEnv, children
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_ald import ALD, VMPO
from sb3_ald.non_finite import non_finite_envs
from sb3_ald.registry import register_envs

SMALL = {"n_envs": 2, "batch_size": 2, "vec_env_cls": DummyVecEnv, "seed": 0}
ALGOS = {"vmpo": (VMPO, {}), "ald": (ALD, {"n_distill_workers": 1})}


def small(name: str, env="CartPole-v1", **kwargs):
    cls, own = ALGOS[name]
    return cls("LstmPolicy", env, **{**SMALL, **own, **kwargs})


def random_but_the_last(params: dict) -> OrderedDict:
    return OrderedDict((key, th.rand_like(value)) for key, value in [*params.items()][:-1])


@pytest.mark.parametrize("name", ALGOS)
def test_set_parameters_without_exact_match_changes_only_what_it_is_given(name):
    # SB3's test_save_load: every state dict but its last tensor, random; the last stays as it was
    model = small(name)
    before = model.get_parameters()
    given = {  # optimizers as they are (their layout is their own)
        part: params if "optim" in part else random_but_the_last(params) for part, params in before.items()
    }
    model.set_parameters(given, exact_match=False)
    after = model.get_parameters()
    for part, params in before.items():
        if "optim" in part:
            continue
        *changed, kept = params
        assert th.equal(after[part][kept], params[kept]), f"{part}.{kept} was not given, yet it changed"
        for key in changed:
            assert th.equal(after[part][key], given[part][key]), f"{part}.{key} is not what was given"


@pytest.mark.parametrize("name", ALGOS)
def test_a_learn_shorter_than_the_log_interval_still_logs(name, tmp_path):
    model = small(name, tensorboard_log=str(tmp_path), verbose=0)
    model.learn(200, tb_log_name="short")
    (run,) = tmp_path.glob("short_1")
    assert list(run.glob("events.out.tfevents.*"))
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run))
    events.Reload()
    assert "time/actor_sps" in events.Tags()["scalars"]
    model.close()


def test_a_short_learn_writes_a_progress_row(tmp_path):
    from stable_baselines3.common.logger import configure

    model = small("vmpo")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(200)
    with open(tmp_path / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 1 and int(rows[0]["time/total_timesteps"]) >= 200
    model.close()


def test_non_finite_envs_finds_the_rows_of_nan_and_inf():
    rewards = np.array([0.0, np.nan, 1.0, 2.0])
    obs = {"x": np.array([[0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [np.inf, 0.0]]), "id": np.array([1, 2, 3, 4])}
    np.testing.assert_array_equal(non_finite_envs(rewards, obs), [1, 3])
    assert len(non_finite_envs(np.zeros(3), np.ones((3, 4), np.float32))) == 0


class NanRewardAt(RecallEnv):
    """RecallEnv whose reward is NaN on its `at`-th step and the step after."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at, self.steps = at, 0

    def step(self, action):
        self.steps += 1
        obs, reward, terminated, truncated, info = super().step(action)
        reward = float("nan") if self.steps in (self.at, self.at + 1) else reward
        return obs, reward, terminated, truncated, info


def test_a_nan_reward_warns_once_naming_the_env_and_the_step():
    env = DummyVecEnv([lambda: RecallEnv(), lambda: NanRewardAt(at=7)])
    model = VMPO("LstmPolicy", env, batch_size=2, n_steps=5, async_learner=False, seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(100)
    ours = [w for w in caught if "NaN or inf" in str(w.message)]
    assert len(ours) == 1, [str(w.message) for w in caught]
    assert "env 1 " in str(ours[0].message) and "env step 14" in str(ours[0].message)


@pytest.mark.parametrize("cls", [VMPO, ALD])
def test_a_bad_learning_rate_is_refused_before_any_env_process_starts(cls):
    before = len(children())
    with pytest.raises(ValueError, match=r"learning_rate must be > 0, got -1\.0"):
        cls("LstmPolicy", "IMaze-9-v0", n_envs=2, learning_rate=-1.0)
    assert len(children()) == before


def test_env_processes_are_closed_when_the_model_then_fails_to_build():
    before = len(children())
    with pytest.raises(TypeError, match="no_such_argument"):
        VMPO("LstmPolicy", "IMaze-9-v0", n_envs=2, policy_kwargs={"no_such_argument": 1})
    assert len(children()) == before


def test_ald_names_batch_size_when_batch_size_is_bad():
    with pytest.raises(ValueError, match=r"^batch_size must be an integer >= 1, got 0"):
        ALD("LstmPolicy", "CartPole-v1", batch_size=0, vec_env_cls=DummyVecEnv)


def test_from_preset_registers_rl_zoo3s_envs():
    pytest.importorskip("rl_zoo3")
    build = "from sb3_ald import ALD; print(ALD.from_preset('cpu', 'CartPoleNoVel-v1', n_envs=2).n_envs)"
    done = subprocess.run([sys.executable, "-c", build], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.split()[-1] == "2", done.stderr[-2000:]


def test_an_env_id_another_package_registers_names_the_extra_when_that_package_is_missing(monkeypatch):
    monkeypatch.delitem(gym.registry, "CartPoleNoVel-v1", raising=False)
    monkeypatch.setitem(sys.modules, "rl_zoo3", None)  # what an install without rl-zoo3 imports
    monkeypatch.setitem(sys.modules, "rl_zoo3.import_envs", None)
    with pytest.raises(ImportError, match=r"pip install 'sb3-ald\[zoo\]'"):
        register_envs("CartPoleNoVel-v1")
    with pytest.raises(ImportError, match=r"pip install 'sb3-ald\[zoo\]'"):
        ALD.from_preset("cpu", "CartPoleNoVel-v1")
    with pytest.raises(ImportError, match=r"pip install 'sb3-ald\[benchmarks\]'"):
        monkeypatch.setitem(sys.modules, "popgym", None)
        register_envs("popgym-NoSuchTask-v0")


@pytest.mark.parametrize("command", ["train", "enjoy", "record_video"])
def test_the_zoo_commands_without_rl_zoo3_name_the_extra(command):
    hide = "import sys; sys.modules['rl_zoo3'] = None; import runpy; "
    done = subprocess.run(
        [sys.executable, "-c", hide + f"runpy.run_module('sb3_ald.{command}', run_name='__main__')"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 1
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError") and "pip install 'sb3-ald[zoo]'" in last, done.stderr[-2000:]


def test_the_main_jobs_default_output_folder_is_ignored_by_git():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        pytest.skip("not a git checkout")
    done = subprocess.run(
        ["git", "check-ignore", "-q", "ald_run/ald_IMaze-9-v0.zip"], cwd=root, capture_output=True, timeout=60
    )
    assert done.returncode == 0, "python -m sb3_ald writes ald_run/ by default; .gitignore must hold it"


@pytest.mark.parametrize(
    ("working", "cores", "expected"),
    [(1, 2, 1), (3, 2, 1), (2, 4, 1), (1, 8, 8), (3, 16, 5)],
)
def test_auto_torch_threads_give_each_op_one_thread_unless_cores_are_spare(working, cores, expected):
    from sb3_ald.threads import intra_op_threads

    assert intra_op_threads(working, cores) == expected


def test_learn_runs_at_the_models_torch_threads_and_restores_the_callers():
    from stable_baselines3.common.callbacks import BaseCallback

    class Threads(BaseCallback):
        def _on_step(self) -> bool:
            self.seen = th.get_num_threads()
            return True

    before = th.get_num_threads()
    model = VMPO("LstmPolicy", "IMaze-9-v0", n_envs=2, batch_size=2, vec_env_cls=DummyVecEnv, torch_threads=1)
    seen = Threads()
    model.learn(80, callback=seen)
    assert seen.seen == 1 == model.intra_op_threads and th.get_num_threads() == before
    model.close()
    with pytest.raises(ValueError, match="torch_threads must be 'auto' or an int >= 1, got 0"):
        VMPO("LstmPolicy", "IMaze-9-v0", n_envs=2, vec_env_cls=DummyVecEnv, torch_threads=0)


@pytest.mark.parametrize(
    ("actors", "device", "update_steps", "cores", "expected"),
    [
        ("vecenv", "cpu", 160, 2, False),  # small updates on two cores shared with batched acting: inline
        ("vecenv", "cpu", 160, 1, False),
        ("vecenv", "cpu", 640, 2, True),  # I-Maze's updates: the thread
        ("vecenv", "cpu", 160, 4, True),
        ("vecenv", "cuda", 160, 2, True),
        ("processes", "cpu", 160, 2, True),
        ("ray", "cpu", 160, 2, True),
    ],
)
def test_auto_async_learner_is_inline_only_for_small_updates_on_two_cpu_cores_with_batched_acting(
    actors, device, update_steps, cores, expected
):
    from sb3_ald.threads import learner_thread_pays

    assert learner_thread_pays(actors, th.device(device), update_steps, cores) is expected


def test_async_learner_auto_follows_the_machine_and_an_explicit_choice_wins():
    from sb3_ald.threads import learner_thread_pays

    settings = dict(n_envs=2, batch_size=2, vec_env_cls=DummyVecEnv, device="cpu")
    auto = VMPO("LstmPolicy", "IMaze-9-v0", **settings)
    assert auto.async_learner == "auto"
    assert auto.learns_in_thread is learner_thread_pays("vecenv", th.device("cpu"), 2 * auto.n_steps)
    for choice in (True, False):
        model = VMPO("LstmPolicy", "IMaze-9-v0", async_learner=choice, **settings)
        assert model.learns_in_thread is choice
        model.close()
    auto.close()
    with pytest.raises(ValueError, match="async_learner must be True, False or 'auto', got 'yes'"):
        VMPO("LstmPolicy", "IMaze-9-v0", async_learner="yes", **settings)
