"""VMPO follows SB3's algorithm contract, with the learner in a thread or inline."""

import csv
import dataclasses
import multiprocessing

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import Interrupt, TupleActions, rollouts, worker_threads
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import sb3_ald  # noqa: F401
from sb3_ald.learning.loop import LearnerError
from sb3_ald.vmpo import VMPO

SMALL_GTRXL = dict(d_model=32, n_layers=1, n_heads=2, head_dim=16, mem_len=16)
POLICIES = {
    "LstmPolicy": {},
    "GTrXLPolicy": SMALL_GTRXL,
    "AsymmetricPolicy": {"critic_kwargs": SMALL_GTRXL},
}


def vec_env(n: int = 4, env_id: str = "IMaze-9-v0", seed: int = 0):
    return make_vec_env(env_id, n_envs=n, seed=seed, vec_env_cls=DummyVecEnv)


def make_model(policy: str = "LstmPolicy", n_envs: int = 4, **kwargs) -> VMPO:
    kwargs = {"n_steps": 8, "batch_size": 4, "seed": 0, "policy_kwargs": POLICIES[policy], **kwargs}
    return VMPO(policy, vec_env(n_envs), **kwargs)


def flat_params(model: VMPO) -> th.Tensor:
    return th.cat([p.detach().flatten() for p in model.policy.parameters()])


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("async_learner", [True, False])
def test_learn_returns_self_and_updates_the_model(policy, async_learner):
    model = make_model(policy, async_learner=async_learner)
    before = flat_params(model).clone()
    assert model.learn(256) is model
    assert model.num_timesteps >= 256
    assert model.n_updates > 0
    assert not th.equal(before, flat_params(model))
    assert worker_threads() == []
    obs = model.env.reset()
    actions, state = model.predict(obs, None, np.ones(4, dtype=bool))
    actions, state = model.predict(obs, state, np.zeros(4, dtype=bool), deterministic=True)
    assert actions.shape == (4,)


def test_n_epochs_takes_that_many_steps_on_each_batch_and_popart_sees_it_once():
    one, three = make_model(async_learner=False), make_model(async_learner=False, n_epochs=3)
    rollout = one.runner.prepare(rollouts(one)[0])
    one.objective.update(rollout, 1e-4)
    three.objective.update(rollout, 1e-4)
    assert (one.n_updates, three.n_updates) == (1, 3)
    assert one.policy.value_net.count == three.policy.value_net.count == 1
    th.testing.assert_close(one.policy.value_net.mu, three.policy.value_net.mu)
    assert not th.equal(flat_params(one), flat_params(three))  # two more steps on the same batch


def test_importance_weighted_e_step_reweights_only_where_the_target_differs_from_the_behaviour():
    plain, weighted = (
        make_model(async_learner=False),
        make_model(async_learner=False, estep_importance_weights=True),
    )
    rollout = plain.runner.prepare(rollouts(plain)[0])
    # the acting copy is the target network (its runner pass agrees up to float rounding)
    th.testing.assert_close(rollout.target_logits, rollout.behaviour_logits)
    # on-policy the weights are all 1: the same E-step
    assert weighted.objective.loss(rollout)[2] == pytest.approx(plain.objective.loss(rollout)[2], rel=1e-5)
    # a target that has moved away from the behaviour reweights the top half (and nothing else)
    noise = th.randn(rollout.target_logits.shape, generator=th.Generator().manual_seed(0))
    moved = dataclasses.replace(rollout, target_logits=rollout.target_logits + noise)
    plain_stats, weighted_stats = plain.objective.loss(moved)[2], weighted.objective.loss(moved)[2]
    assert weighted_stats["train/top_ess"] < plain_stats["train/top_ess"]
    assert weighted_stats["train/value_loss"] == plain_stats["train/value_loss"]


def test_synchronous_learning_is_deterministic():
    params = []
    for _ in range(2):
        model = make_model(async_learner=False)
        model.learn(320)
        params.append(flat_params(model))
    th.testing.assert_close(params[0], params[1], rtol=0, atol=0)


def test_acting_copy_is_the_target_network_refreshed_every_k_l_updates():
    model = make_model(async_learner=False, target_update_interval=3)
    model.learn(8 * 4 * 2)  # two rollouts of 4 trajectories: two updates, no refresh yet
    acting = th.cat([p.flatten() for p in model.acting_policy.parameters()])
    assert model.n_updates == 2 and not th.equal(acting, flat_params(model))
    model.learn(8 * 4 * 2, reset_num_timesteps=False)  # updates 3 and 4; refreshed at 3, used from rollout 4
    assert model.acting_version == 1


def save_load_actions(model: VMPO, loaded: VMPO, n: int) -> None:
    obs = np.stack([model.observation_space.sample() for _ in range(n)])
    state_a = state_b = None
    for t in range(5):
        starts = np.full(n, t == 0)
        a, state_a = model.predict(obs, state_a, starts, deterministic=True)
        b, state_b = loaded.predict(obs, state_b, starts, deterministic=True)
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("policy", POLICIES)
def test_save_load_round_trip(policy, tmp_path):
    model = make_model(policy)
    model.learn(256)
    model.save(tmp_path / "vmpo")
    for env in (None, vec_env(4), vec_env(2)):
        loaded = VMPO.load(tmp_path / "vmpo", env=env)
        for n in (1, 3):
            save_load_actions(model, loaded, n)
        th.testing.assert_close(loaded.duals.eta, model.duals.eta)
        th.testing.assert_close(loaded.policy.value_net.mu, model.policy.value_net.mu)
        assert loaded.n_updates == model.n_updates
    loaded = VMPO.load(tmp_path / "vmpo", env=vec_env(2))
    loaded.learn(128, reset_num_timesteps=False)  # a loaded model goes on training
    assert loaded.num_timesteps >= model.num_timesteps + 128


def test_net_arch_trains_saves_and_loads(tmp_path):
    """Hidden layers before the heads (RecurrentPPO's net_arch) train and come back from a save."""
    kwargs = dict(net_arch=dict(pi=[16], vf=[16, 8]), activation_fn=th.nn.ReLU)
    model = make_model(policy_kwargs=kwargs)
    before = [
        p.detach().clone()
        for p in (*model.policy.policy_mlp.parameters(), *model.policy.value_mlp.parameters())
    ]
    model.learn(256)
    after = [*model.policy.policy_mlp.parameters(), *model.policy.value_mlp.parameters()]
    assert all(not th.equal(a, b) for a, b in zip(after, before, strict=True))
    model.save(tmp_path / "vmpo")
    loaded = VMPO.load(tmp_path / "vmpo", env=vec_env(2))
    assert isinstance(loaded.policy.value_mlp[3], th.nn.ReLU) and loaded.policy.net_arch == kwargs["net_arch"]
    save_load_actions(model, loaded, 2)


def test_get_and_set_parameters():
    model = make_model()
    params = model.get_parameters()
    assert set(params) == {"policy", "policy.optimizer", "duals", "dual_optimizer"}
    original = {k: v.clone() for k, v in params["policy"].items()}
    params["policy"] = {k: v + 1.0 if v.is_floating_point() else v for k, v in params["policy"].items()}
    model.set_parameters(params, exact_match=True)
    for key, value in model.policy.state_dict().items():
        if value.is_floating_point():
            th.testing.assert_close(value, original[key] + 1.0)
    # the acting copy follows
    for key, value in model.acting_policy.state_dict().items():
        th.testing.assert_close(value, model.policy.state_dict()[key])
    with pytest.raises(ValueError):
        model.set_parameters({"policy": params["policy"]}, exact_match=True)
    # as SB3's own test does: every state-dict entry can be randomised and set back
    random = {k: v if "optim" in k else {n: th.rand_like(t) for n, t in v.items()} for k, v in params.items()}
    model.set_parameters(random, exact_match=True)
    th.testing.assert_close(model.policy.value_net.count, random["policy"]["value_net.count"])


def test_evaluate_policy_and_callbacks_while_the_learner_thread_runs(tmp_path):
    model = make_model()
    eval_env = vec_env(1, seed=1)
    mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=2)
    assert 0.0 <= mean <= 1.0
    checkpoints = CheckpointCallback(save_freq=40, save_path=str(tmp_path / "ckpt"), name_prefix="vmpo")
    evals = EvalCallback(eval_env, n_eval_episodes=1, eval_freq=60, log_path=str(tmp_path / "eval"))
    model.learn(640, callback=[checkpoints, evals], progress_bar=True)
    saved = sorted((tmp_path / "ckpt").glob("vmpo_*_steps.zip"))
    assert len(saved) >= 3
    VMPO.load(saved[-1]).predict(eval_env.reset())
    assert (tmp_path / "eval" / "evaluations.npz").exists()


def test_callbacks_fire_on_every_env_step_and_can_stop_training():
    class Count(BaseCallback):
        def __init__(self):
            super().__init__()
            self.steps = 0

        def _on_step(self) -> bool:
            self.steps += 1
            assert self.locals["infos"] is not None and len(self.locals["dones"]) == 4
            return self.steps < 10

    model = make_model()
    count = Count()
    model.learn(1000, callback=count)
    assert count.steps == 10 and model.num_timesteps == 40
    assert worker_threads() == []


def test_logs_and_tensorboard_run_dir(tmp_path):
    model = make_model(tensorboard_log=str(tmp_path / "tb"))
    model.learn(256, log_interval=2)
    assert (tmp_path / "tb" / "VMPO_1").is_dir()
    model = make_model()
    model.set_logger(configure(str(tmp_path / "csv"), ["csv"]))
    model.learn(1280, log_interval=2)  # 320 steps per env: every env ends episodes (horizon 150)
    with open(tmp_path / "csv" / "progress.csv") as f:
        keys = set(next(csv.reader(f)))
    expected = {
        "time/actor_sps",
        "time/learner_sps",
        "time/learner_idle",
        "train/eta",
        "train/alpha",
        "train/kl",
        "train/value_loss",
        "train/policy_loss",
        "train/popart_mean",
        "train/popart_std",
        "rollout/ep_rew_mean",
        "rollout/success_rate",
    }
    assert expected <= keys


def test_learning_rate_schedule_is_followed():
    model = make_model(learning_rate=lambda progress: 1e-3 * progress, async_learner=False)
    model.learn(256)
    lr = model.policy.optimizer.param_groups[0]["lr"]
    assert 0 < lr < 1e-3
    assert model.dual_optimizer.param_groups[0]["lr"] == lr


def test_the_duals_can_have_their_own_learning_rate():
    model = make_model(
        learning_rate=lambda progress: 1e-3 * progress, dual_learning_rate=0.01, async_learner=False
    )
    assert model.dual_optimizer.param_groups[0]["lr"] == 0.01
    model.learn(256)
    assert 0 < model.policy.optimizer.param_groups[0]["lr"] < 1e-3
    assert model.dual_optimizer.param_groups[0]["lr"] == 0.01


def test_set_env_then_learn_on_it():
    model = make_model()
    model.learn(128)
    other = vec_env(4, seed=7)
    model.set_env(other)
    assert model.get_env() is other
    model.learn(128, reset_num_timesteps=False)
    assert model.num_timesteps >= 256


def test_env_id_builds_subprocess_envs_and_close_stops_them():
    model = VMPO("LstmPolicy", "IMaze-9-v0", n_envs=2, n_steps=4, batch_size=2, seed=0)
    assert isinstance(model.env, SubprocVecEnv) and model.n_envs == 2
    model.learn(64)
    model.close()
    assert multiprocessing.active_children() == []


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"n_steps": 0}, "n_steps"),
        ({"batch_size": 0}, "batch_size"),
        ({"n_envs": 0}, "n_envs"),
        ({"policy": "MlpPolicy"}, "policy"),
        ({"gamma": 1.5}, "gamma"),
        ({"initial_eta": 0.0}, "initial_eta"),
        ({"target_update_interval": 0}, "target_update_interval"),
        ({"n_epochs": 0}, "n_epochs"),
        ({"eps_alpha_cov": 0.0}, "eps_alpha_cov"),
        ({"vtrace_lambda": 1.5}, "vtrace_lambda"),
        ({"dual_learning_rate": 0.0}, "dual_learning_rate"),
        ({"n_epochs": True}, "n_epochs"),  # a bool is not a count
        ({"eps_eta": "0.1"}, "eps_eta"),  # a string gets the argument's error, not a TypeError
        ({"top_fraction": 0.0}, "top_fraction"),
        ({"max_grad_norm": -1.0}, "max_grad_norm"),
        ({"max_actor_restarts": -1}, "max_actor_restarts"),
        ({"ent_coef": -0.01}, "ent_coef"),
    ],
)
def test_bad_arguments_fail_before_anything_starts(kwargs, name):
    kwargs = {"policy": "LstmPolicy", "env": "IMaze-9-v0", **kwargs}
    with pytest.raises(ValueError, match=name):
        VMPO(**kwargs)
    assert multiprocessing.active_children() == []


def test_a_gym_env_is_wrapped_in_a_vec_env():
    model = VMPO("LstmPolicy", gym.make("IMaze-9-v0"), n_steps=4, batch_size=1, seed=0)
    assert model.n_envs == 1
    model.learn(40)
    assert model.num_timesteps == 40


def test_tuple_actions_are_refused_at_construction():
    with pytest.raises(ValueError, match=r"VMPO: .*Discrete, MultiDiscrete, MultiBinary and Box.*Tuple"):
        VMPO("LstmPolicy", TupleActions(gym.make("IMaze-9-v0")))


def test_a_learner_exception_stops_learn_and_no_thread_outlives_it():
    model = make_model(async_learner=True)  # the learner's own thread, on any machine

    def broken(*args):
        raise FloatingPointError("boom")

    model.objective.update = broken
    with pytest.raises(LearnerError, match="boom"):
        model.learn(10_000)
    assert worker_threads() == []


def test_keyboard_interrupt_joins_the_learner():
    model = make_model(async_learner=True)
    with pytest.raises(KeyboardInterrupt):
        model.learn(10_000, callback=Interrupt(after=150))
    assert worker_threads() == []


class CrashingEnv(gym.Wrapper):
    """Kills its own process after a few steps, as a segfaulting simulator would."""

    def __init__(self, env):
        super().__init__(env)
        self.steps = 0

    def step(self, action):
        self.steps += 1
        if self.steps > 30:
            import os

            os._exit(1)
        return self.env.step(action)


def test_a_crashed_env_subprocess_stops_learn_and_leaves_no_process():
    env = make_vec_env("IMaze-9-v0", n_envs=2, wrapper_class=CrashingEnv, vec_env_cls=SubprocVecEnv)
    model = VMPO("LstmPolicy", env, n_steps=4, batch_size=2, seed=0)
    with pytest.raises(RuntimeError, match="subprocess"):
        model.learn(10_000)
    assert worker_threads() == []
    assert multiprocessing.active_children() == []


def test_logs_are_dumped_by_env_steps_not_rollouts(monkeypatch):
    """One env and verbose=1 must not print the table every 200 steps (10 rollouts of 20)."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    import sb3_ald.algorithm
    from sb3_ald.vmpo import VMPO

    monkeypatch.setattr(sb3_ald.algorithm, "_LOG_EVERY_ENV_STEPS", 400)  # 10,000 takes too long here
    model = VMPO("LstmPolicy", DummyVecEnv([lambda: gym.make("IMaze-9-v0")]), batch_size=2, verbose=1)
    dumps = []
    monkeypatch.setattr(model, "dump_logs", lambda iteration=0: dumps.append(model.num_timesteps))
    model.learn(800)
    assert dumps == [400, 800]  # every 20 rollouts of 20 steps, not every 10
    model.close()


def test_an_exception_in_learn_closes_the_progress_bar():
    import gymnasium as gym
    from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_ald.vmpo import VMPO

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            raise KeyboardInterrupt

    bar = ProgressBarCallback()
    model = VMPO("LstmPolicy", DummyVecEnv([lambda: gym.make("IMaze-9-v0")]), batch_size=2)
    with pytest.raises(KeyboardInterrupt):
        model.learn(1000, callback=[bar, Interrupt()])
    assert bar.pbar.disable  # what tqdm's close() leaves
    model.close()
