"""ALD: the runner, replay, distillation, gradient routing, pacing, and SB3's contract."""

import copy
import csv
import threading
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import Interrupt, RecallEnv, TupleActions, rollouts, worker_threads
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_ald  # noqa: F401
from sb3_ald.ald import ALD, actor_kl_term
from sb3_ald.buffers import ReplayBuffer, TrajectoryBatch
from sb3_ald.distill import DistillError, HogwildAdam
from sb3_ald.policies import GTrXLPolicy

SMALL_LEARNER = dict(d_model=32, n_layers=1, n_heads=2, head_dim=16, mem_len=16)


def vec_env(n: int = 4, seed: int = 0):
    return make_vec_env("IMaze-9-v0", n_envs=n, seed=seed, vec_env_cls=DummyVecEnv)


def make_ald(n_envs: int = 4, **kwargs) -> ALD:
    kwargs = {
        "n_steps": 8,
        "batch_size": 4,
        "seed": 0,
        "learner_policy_kwargs": SMALL_LEARNER,
        "n_distill_workers": 2,
        "async_learner": True,  # the learner and distill threads these tests are about, on any machine
        **kwargs,
    }
    return ALD("LstmPolicy", vec_env(n_envs), **kwargs)


def params(module: th.nn.Module) -> th.Tensor:
    return th.cat([p.detach().flatten() for p in module.parameters()]).clone()


@pytest.mark.parametrize("async_learner", [True, False])
def test_learn_trains_learner_and_actor_and_joins_its_threads(async_learner):
    model = make_ald(async_learner=async_learner)
    actor, learner = params(model.policy), params(model.learner)
    assert model.learn(512) is model
    assert model.n_updates > 0 and model.distillation.distiller.steps > 0
    assert not th.equal(actor, params(model.policy)) and not th.equal(learner, params(model.learner))
    assert worker_threads() == []
    obs = model.env.reset()
    actions, state = model.predict(obs, None, np.ones(4, dtype=bool), deterministic=True)
    assert actions.shape == (4,) and isinstance(state, tuple)  # the LSTM actor's state


def prepared_rollout(model: ALD) -> TrajectoryBatch:
    """One rollout through the learner runner, as the learner receives it."""
    return model.runner.prepare(rollouts(model)[0])


def test_the_learner_update_moves_only_the_learner_and_distillation_only_the_actor():
    model = make_ald(async_learner=False)
    model.learn(64)
    batch = prepared_rollout(model)
    actor, learner = params(model.policy), params(model.learner)
    model.objective.update(batch, model.learning_rate)
    assert th.equal(actor, params(model.policy)) and not th.equal(learner, params(model.learner))
    learner = params(model.learner)
    assert model.distillation.distiller.step()
    assert th.equal(learner, params(model.learner)) and not th.equal(actor, params(model.policy))


def regulariser_on_random_logits(learner_kl_coef: float):
    """The regulariser on random learner logits, and KL(pi_A || pi_L) computed by hand."""
    model = make_ald(async_learner=False, learner_kl_coef=learner_kl_coef)
    batch = prepared_rollout(model)
    logits = th.randn(*batch.behaviour_logits.shape, requires_grad=True)
    loss, stats = actor_kl_term(model.learner, model.learner_kl_coef)(batch, logits)
    p = batch.behaviour_logits.softmax(-1)
    expected = (p * (p.log() - logits.log_softmax(-1))).sum(-1).mean()
    return batch, logits, loss, stats, expected


def test_learner_kl_regulariser_is_kl_actor_to_learner_into_the_learner():
    batch, logits, loss, stats, expected = regulariser_on_random_logits(2.0)
    th.testing.assert_close(loss, 2.0 * expected)
    assert stats["train/learner_actor_kl"] == pytest.approx(expected.item())
    loss.backward()
    assert logits.grad is not None and not batch.behaviour_logits.requires_grad


def test_learner_kl_at_weight_zero_is_logged_but_not_backpropagated():
    _, _, loss, stats, expected = regulariser_on_random_logits(0.0)
    assert stats["train/learner_actor_kl"] == pytest.approx(expected.item())
    assert loss.item() == 0.0 and not loss.requires_grad


def test_runner_carries_the_learner_memory_across_rollouts():
    """The runner's targets for two consecutive rollouts equal one pass over both (same target net)."""
    model = make_ald(async_learner=False, target_update_interval=1000)
    prepared = [model.runner.prepare(rollout) for rollout in rollouts(model, 2)]
    obs = th.cat([r.observations[:8] for r in prepared])
    starts = th.cat([r.episode_starts[:8] for r in prepared])
    with th.no_grad():
        whole = model.target_policy.forward_sequence(obs, starts, model.target_policy.initial_state(4))
    th.testing.assert_close(th.cat([r.target_logits for r in prepared]), whole.logits, atol=1e-5, rtol=1e-5)
    th.testing.assert_close(th.cat([r.target_values for r in prepared]), whole.values, atol=1e-5, rtol=1e-5)
    assert len(model.distillation.replay) == 8


def test_acting_copy_follows_the_distilled_actor_every_k_a_steps():
    model = make_ald(async_learner=False, actor_update_interval=3, target_dprl=1.0)
    model.learn(256)
    expected_versions = 1 + model.distillation.distiller.steps // 3  # one at setup, then every K_A steps
    assert model.channel.latest[0] == expected_versions
    published = model.channel.latest[1]
    assert all(k in published for k in model.policy.state_dict())


def test_synchronous_dprl_and_determinism():
    runs = []
    for _ in range(2):
        model = make_ald(async_learner=False, target_dprl=3.0)
        model.learn(512)
        assert model.distillation.dprl >= 3.0
        learned = model.distillation.pacer.learned
        assert model.distillation.dprl < 3.0 + 4 * 8 / learned * 2  # at most a step over
        runs.append((params(model.policy), params(model.learner)))
    th.testing.assert_close(runs[0][0], runs[1][0], rtol=0, atol=0)
    th.testing.assert_close(runs[0][1], runs[1][1], rtol=0, atol=0)


@pytest.mark.parametrize("actor_update_interval", [1, 2, 3])
def test_distilling_beside_a_synchronous_update_computes_what_distilling_after_it_does(actor_update_interval):
    """Synchronous learning distills each batch's share (2 steps here) in a thread while the caller updates
    the learner on it, up to a step due to publish (every K_A steps), and the caller does the rest after the
    update. Both orders compute the same, bit for bit: the thread touches nothing the update reads, and
    publishes, which take the learner's statistics, wait for the update, as the steps after them do."""
    runs = []
    for workers in (0, 1):
        threads: set[str] = set()
        model = make_ald(
            async_learner=False, n_distill_workers=workers, target_dprl=2.0,
            actor_update_interval=actor_update_interval, torch_threads=1,
        )  # fmt: skip
        distiller = model.distillation.distiller
        distiller.stats.listeners.append(lambda _, seen=threads: seen.add(threading.current_thread().name))
        model.learn(512)
        assert worker_threads() == []
        runs.append((params(model.policy), params(model.learner), distiller.steps, threads))
    (actor_inline, learner_inline, steps_inline, inline), (actor, learner, steps, beside) = runs
    assert inline == {"MainThread"} and any(name.startswith("sb3-ald-distill") for name in beside)
    assert steps == steps_inline > 0
    th.testing.assert_close(actor, actor_inline, rtol=0, atol=0)
    th.testing.assert_close(learner, learner_inline, rtol=0, atol=0)


def test_without_distill_threads_the_learner_thread_distills_inline():
    model = make_ald(n_distill_workers=0, target_dprl=3.0)
    actor = params(model.policy)
    model.learn(1024)
    assert model.distillation.distiller.steps > 0 and model.distillation.dprl >= 3.0
    assert not th.equal(actor, params(model.policy))
    assert worker_threads() == []


def test_async_target_dprl_is_held():
    """The learner waits after each update until distillation holds the target, and a worker steps
    only while below it, so each of the N_D workers overshoots by at most one step."""
    model = make_ald(target_dprl=2.0, n_distill_workers=2)
    model.learn(2048)
    learned, distilled = model.distillation.pacer.learned, model.distillation.pacer.distilled
    one_step = model.distill_batch_size * model.n_steps
    assert learned > 0
    assert 2.0 * learned <= distilled <= 2.0 * learned + model.n_distill_workers * one_step


@pytest.mark.slow
def test_hogwild_adam_counts_every_step_of_concurrent_workers():
    # torch's in-place add on a shared tensor loses increments between threads; without the count lock
    # this ends with some parameters a step or two short (every time, in ~25 s on two cores)
    params = [th.nn.Parameter(th.zeros(())) for _ in range(4)]
    optimizer, grads = HogwildAdam(params, lr=1e-3), [th.ones(()) for _ in params]
    n = 30_000

    def work() -> None:
        for _ in range(n):
            optimizer.apply(grads)

    threads = [threading.Thread(target=work) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=600)
        assert not thread.is_alive(), "a worker did not finish its applies within 600 s"
    assert {int(optimizer.state[p]["step"]) for p in params} == {2 * n}


def test_a_copied_hogwild_adam_still_applies():
    layer = th.nn.Linear(2, 2)
    copied = copy.deepcopy(HogwildAdam(layer.parameters(), lr=1e-2))
    copied.apply([th.ones_like(p) for p in layer.parameters()])
    assert {int(s["step"]) for s in copied.state.values()} == {1}


def test_hogwild_adam_matches_torch_adam():
    th.manual_seed(0)
    a, b = th.nn.Linear(3, 2), th.nn.Linear(3, 2)
    b.load_state_dict(a.state_dict())
    ours, theirs = HogwildAdam(a.parameters(), lr=1e-2), th.optim.Adam(b.parameters(), lr=1e-2)
    for _ in range(5):
        x = th.randn(4, 3)
        grads = th.autograd.grad(a(x).pow(2).sum(), list(a.parameters()))
        ours.apply(list(grads))
        theirs.zero_grad()
        b(x).pow(2).sum().backward()
        theirs.step()
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        th.testing.assert_close(p, q)
    theirs.zero_grad()
    b(x).sum().backward()
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        p.grad = q.grad.clone()
    ours.step()
    theirs.step()
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        th.testing.assert_close(p, q)


def small_batch(n: int, tag: float) -> TrajectoryBatch:
    t = 3
    return TrajectoryBatch(
        observations=th.full((t + 1, n, 2), tag),
        episode_starts=th.zeros(t + 1, n),
        actions=th.zeros(t, n, dtype=th.long),
        rewards=th.zeros(t, n),
        terminations=th.zeros(t, n, dtype=th.bool),
        truncations=th.zeros(t, n, dtype=th.bool),
        truncation_values=th.zeros(t, n),
        final_observations=th.zeros(t, n, 2),
        behaviour_logits=th.zeros(t, n, 2),
        initial_state=(th.full((1, n, 4), tag), th.zeros(1, n, 4)),
        env_ids=th.arange(n),
        target_logits=th.zeros(t, n, 2),
        target_values=th.full((t, n), tag),
    )


def test_replay_is_a_fifo_of_trajectories_sampled_uniformly():
    replay = ReplayBuffer(capacity=8, seed=0)
    assert replay.sample(2) is None
    for tag in range(5):
        replay.add(small_batch(4, float(tag)))
    assert len(replay) == 8  # the last two rollouts
    sample = replay.sample(4000)
    tags = sample.observations[0, :, 0]
    counts = th.bincount(tags.long(), minlength=5)
    assert counts[:3].sum() == 0 and abs(counts[3].item() - counts[4].item()) < 300
    # every field of a sampled trajectory comes from the same stored trajectory
    th.testing.assert_close(sample.initial_state[0][0, :, 0], tags)
    th.testing.assert_close(sample.target_values[1], tags)


def test_replay_is_thread_safe():
    replay = ReplayBuffer(capacity=64, seed=0)
    replay.add(small_batch(4, 0.0))
    errors = []

    def add():
        for i in range(200):
            replay.add(small_batch(4, float(i)))

    def sample():
        try:
            for _ in range(200):
                sample = replay.sample(16)
                assert sample.observations.shape[1] == 16
                th.testing.assert_close(sample.target_values[0], sample.observations[0, :, 0])
        except Exception as error:
            errors.append(error)

    threads = [threading.Thread(target=f) for f in (add, sample, sample)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors == [] and len(replay) == 64


def test_save_load_has_one_entry_each_and_continues(tmp_path):
    model = make_ald()
    model.learn(256)
    model.save(tmp_path / "ald")
    names = set(zipfile.ZipFile(tmp_path / "ald.zip").namelist())
    expected = {"policy.pth", "learner.pth", "policy.optimizer.pth", "learner.optimizer.pth", "duals.pth"}
    assert expected | {"dual_optimizer.pth"} <= names
    loaded = ALD.load(tmp_path / "ald")  # no env: predict still works
    obs = np.stack([model.observation_space.sample() for _ in range(3)])
    state_a = state_b = None
    for t in range(4):
        a, state_a = model.predict(obs, state_a, np.full(3, t == 0), deterministic=True)
        b, state_b = loaded.predict(obs, state_b, np.full(3, t == 0), deterministic=True)
        np.testing.assert_array_equal(a, b)
    th.testing.assert_close(params(loaded.learner), params(model.learner))
    assert isinstance(loaded.learner, GTrXLPolicy)
    th.testing.assert_close(
        loaded.policy.optimizer.state_dict()["state"][0]["exp_avg"],
        model.policy.optimizer.state_dict()["state"][0]["exp_avg"],
    )
    loaded = ALD.load(tmp_path / "ald", env=vec_env(2))
    loaded.learn(128, reset_num_timesteps=False)
    assert loaded.num_timesteps >= model.num_timesteps + 128


def test_evaluate_policy_and_callbacks_while_distill_threads_run(tmp_path):
    model = make_ald(tensorboard_log=str(tmp_path / "tb"))
    eval_env = vec_env(1, seed=1)
    checkpoints = CheckpointCallback(save_freq=40, save_path=str(tmp_path / "ckpt"), name_prefix="ald")
    evals = EvalCallback(eval_env, n_eval_episodes=1, eval_freq=60, log_path=str(tmp_path / "eval"))
    model.learn(640, callback=[checkpoints, evals], progress_bar=True)
    saved = sorted((tmp_path / "ckpt").glob("ald_*_steps.zip"))
    assert len(saved) >= 3
    ALD.load(saved[-1]).predict(eval_env.reset())
    assert (tmp_path / "tb" / "ALD_1").is_dir()
    mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=2)
    assert 0.0 <= mean <= 1.0
    assert worker_threads() == []


def test_logged_keys(tmp_path):
    model = make_ald()
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(1280, log_interval=2)
    with open(tmp_path / "progress.csv") as f:
        keys = set(next(csv.reader(f)))
    expected = {
        "time/actor_sps",
        "time/learner_sps",
        "time/distill_sps",
        "time/learner_idle",
        "train/dprl_ratio",
        "train/distill_policy_kl",
        "train/distill_value_loss",
        "train/learner_actor_kl",
        "train/eta",
        "train/alpha",
        "train/kl",
        "train/value_loss",
        "rollout/success_rate",
        "rollout/ep_rew_mean",
    }
    assert expected <= keys


@pytest.mark.parametrize("async_learner", [True, False])
def test_a_distill_worker_exception_stops_learn(async_learner):
    model = make_ald(async_learner=async_learner)

    def broken():
        raise FloatingPointError("distill boom")

    model.distillation.distiller.step = broken
    with pytest.raises(DistillError, match="distill boom"):
        model.learn(100_000)
    assert worker_threads() == []


def test_keyboard_interrupt_and_close_leave_nothing_running():
    model = make_ald()
    with pytest.raises(KeyboardInterrupt):
        model.learn(100_000, callback=Interrupt(after=150))
    assert worker_threads() == []
    model.close()
    assert worker_threads() == []


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"learner_policy": "MlpPolicy"}, "learner_policy"),
        ({"learner_policy": th.nn.Linear}, "learner_policy"),
        ({"learner_policy": "LstmPolicy"}, "learner_policy"),  # the actor's model, not a learner
        ({"n_distill_workers": -1}, "n_distill_workers"),
        ({"replay_size": 2}, "replay_size"),
        ({"distill_policy_coef": -1.0}, "distill_policy_coef"),
        ({"distill_value_coef": -0.1}, "distill_value_coef"),
        ({"learner_kl_coef": -1.0}, "learner_kl_coef"),
        ({"target_dprl": 0.0}, "target_dprl"),
        ({"actor_update_interval": 0}, "actor_update_interval"),
        ({"distill_learning_rate": 0.0}, "distill_learning_rate"),
        ({"distill_in": "thread"}, "distill_in"),
    ],
)
def test_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ALD("LstmPolicy", "IMaze-9-v0", batch_size=4, **kwargs)
    assert worker_threads() == []


def test_numpy_integers_count_as_integers_as_in_vmpo():
    model = make_ald(n_distill_workers=np.int64(1), replay_size=np.int64(8), n_epochs=np.int64(2))
    assert model.n_distill_workers == 1 and model.replay_size == 8 and model.n_epochs == 2
    model.close()


def test_distillation_can_have_its_own_learning_rate():
    model = make_ald(
        learning_rate=lambda progress: 1e-3 * progress, distill_learning_rate=2e-3, async_learner=False
    )
    assert model.policy.optimizer.param_groups[0]["lr"] == 2e-3
    model.learn(256)
    assert model.distillation.distiller.steps > 0 and model.policy.optimizer.param_groups[0]["lr"] == 2e-3
    assert 0 < model.learner.optimizer.param_groups[0]["lr"] < 1e-3


def test_tuple_actions_are_refused_at_construction():
    with pytest.raises(ValueError, match=r"ALD: .*Discrete, MultiDiscrete, MultiBinary and Box.*Tuple"):
        ALD("LstmPolicy", TupleActions(gym.make("IMaze-9-v0")))


def test_ald_learns_to_recall_with_the_actor_distilled_from_the_learner():
    env = make_vec_env(RecallEnv, n_envs=16, seed=0, vec_env_cls=DummyVecEnv, env_kwargs={"delay": 5})
    model = ALD(
        "LstmPolicy",
        env,
        learner_policy_kwargs=SMALL_LEARNER,
        learning_rate=3e-3,
        batch_size=16,
        seed=0,
        async_learner=False,
        target_dprl=4.0,
    )
    model.learn(60_000)
    eval_env = make_vec_env(RecallEnv, n_envs=8, seed=1, vec_env_cls=DummyVecEnv, env_kwargs={"delay": 5})
    actor_return, _ = evaluate_policy(model, eval_env, n_eval_episodes=100)
    assert actor_return >= 0.9  # the deployed actor, trained by distillation only


def test_alds_actor_starts_where_the_lstm_baseline_does_at_the_same_seed():
    """ALD seeds once for its learner and once more for the actor, so that its actor's initial parameters
    are VMPO-LSTM's at the same seed: the two start from the same LSTM, whatever the learner draws."""
    from sb3_ald import VMPO

    ald = make_ald(seed=3)
    baseline = VMPO("LstmPolicy", vec_env(4), n_steps=8, batch_size=4, seed=3)
    assert th.equal(params(ald.policy), params(baseline.policy))
    assert isinstance(ald.policy.optimizer, HogwildAdam)  # the actor's optimizer is the distill workers'
    ald.close()
    baseline.close()
