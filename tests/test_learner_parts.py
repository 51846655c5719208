"""The learner side's parts through their own interfaces: the runner, the objective and the channel."""

import threading

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.channel import ParameterChannel
from sb3_ald.learning.objective import VMPOObjective
from sb3_ald.learning.runner import Runner
from sb3_ald.learning.step import GuardedStep
from sb3_ald.policies import GTrXLPolicy, LstmPolicy

OBS, ACTIONS = spaces.Box(0.0, 1.0, (5,), np.float32), spaces.Discrete(3)
SMALL_GTRXL = {"d_model": 16, "n_layers": 1, "n_heads": 2, "head_dim": 8, "mem_len": 16}
VMPO_SETTINGS = dict(
    learning_rate=1e-3,
    gamma=0.99,
    n_epochs=2,
    use_vtrace=True,
    vtrace_lambda=1.0,
    estep_importance_weights=False,
    dual_learning_rate=None,
    initial_eta=1.0,
    initial_alpha=1.0,
    eps_eta=0.1,
    eps_alpha=0.004,
    eps_alpha_mean=0.01,
    eps_alpha_cov=5e-5,
    top_fraction=0.5,
    vf_coef=0.5,
    ent_coef=0.0,
    max_grad_norm=None,
)


def learner(seed: int = 0) -> GTrXLPolicy:
    th.manual_seed(seed)
    return GTrXLPolicy(OBS, ACTIONS, lambda _: 1e-3, **SMALL_GTRXL)


def rollout(steps: int = 8, envs: int = 2, seed: int = 0, truncate_at: tuple[int, int] | None = (3, 1)):
    """A batch as acting hands it over: random observations and actions, one time limit cut."""
    g = th.Generator().manual_seed(seed)
    truncations = th.zeros(steps, envs, dtype=th.bool)
    if truncate_at is not None:
        truncations[truncate_at] = True
    episode_starts = th.zeros(steps + 1, envs)
    episode_starts[0] = 1.0
    if truncate_at is not None:
        episode_starts[truncate_at[0] + 1, truncate_at[1]] = 1.0
    return TrajectoryBatch(
        observations=th.rand(steps + 1, envs, 5, generator=g),
        episode_starts=episode_starts,
        actions=th.randint(0, 3, (steps, envs), generator=g),
        rewards=th.rand(steps, envs, generator=g),
        terminations=th.zeros(steps, envs, dtype=th.bool),
        truncations=truncations,
        truncation_values=th.zeros(steps, envs),
        final_observations=th.rand(steps, envs, 5, generator=g),
        behaviour_logits=th.randn(steps, envs, 3, generator=g),
        initial_state=None,
        env_ids=th.arange(envs),
    )


def test_the_runner_returns_a_new_batch_and_changes_nothing_it_is_given():
    runner, batch = Runner(learner(), whole_state=True), rollout()
    runner.reset(2)
    before = {name: getattr(batch, name) for name in ("truncation_values", "target_logits", "learner_state")}
    kept = batch.truncation_values.clone()
    received = []
    runner.sinks.append(received.append)
    prepared = runner.prepare(batch)
    assert prepared is not batch and received == [prepared]
    assert th.equal(batch.truncation_values, kept) and batch.target_logits is None
    assert all(getattr(batch, name) is value for name, value in before.items())
    assert prepared.target_logits.shape == (8, 2, 3) and prepared.target_values.shape == (8, 2)
    assert prepared.truncation_values[3, 1] != 0 and th.count_nonzero(prepared.truncation_values) == 1


def test_the_runner_carries_each_envs_memory_so_two_halves_give_what_the_whole_gives():
    target, whole = learner(), rollout(steps=8, truncate_at=None)
    one, two = Runner(target, whole_state=True), Runner(target, whole_state=True)
    one.reset(2)
    two.reset(2)
    at_once = one.prepare(whole).target_logits

    def half(sl: slice) -> TrajectoryBatch:
        steps = slice(sl.start, sl.stop + 1)
        return TrajectoryBatch(
            observations=whole.observations[steps],
            episode_starts=whole.episode_starts[steps],
            actions=whole.actions[sl],
            rewards=whole.rewards[sl],
            terminations=whole.terminations[sl],
            truncations=whole.truncations[sl],
            truncation_values=whole.truncation_values[sl],
            final_observations=whole.final_observations[sl],
            behaviour_logits=whole.behaviour_logits[sl],
            initial_state=None,
            env_ids=whole.env_ids,
        )

    halves = [two.prepare(half(slice(0, 4))), two.prepare(half(slice(4, 8)))]
    in_halves = th.cat([prepared.target_logits for prepared in halves])
    th.testing.assert_close(in_halves, at_once, rtol=1e-5, atol=1e-6)


def test_a_disabled_runner_hands_the_rollout_back_as_it_is():
    runner, batch = Runner(learner(), whole_state=False, enabled=False), rollout()
    assert runner.prepare(batch) is batch


def objective(model: GTrXLPolicy, runner: Runner, **kwargs) -> VMPOObjective:
    return VMPOObjective(model, lambda batch: runner.start_state(model, batch), **{**VMPO_SETTINGS, **kwargs})


def test_a_loss_term_handed_in_adds_to_the_loss_and_its_stats():
    model, runner = learner(), Runner(learner(1), whole_state=True)
    runner.reset(2)
    batch = runner.prepare(rollout())
    plain = objective(model, runner)

    def term(batch, logits):
        return logits.square().mean(), {"train/square": 1.0}

    added = objective(model, runner, terms=[term])
    base, with_term = plain.loss(batch), added.loss(batch)
    out = model.forward_sequence(batch.observations, batch.episode_starts, runner.start_state(model, batch))
    th.testing.assert_close(with_term.loss, base.loss + out.logits[:8].square().mean())
    assert with_term.stats["train/square"] == 1.0 and "train/square" not in base.stats


class Lock:
    """A lock that says whether it is held."""

    held = False

    def __enter__(self) -> None:
        self.held = True

    def __exit__(self, *exc) -> None:
        self.held = False


def test_an_update_takes_n_epochs_steps_each_applied_under_the_lock():
    model, runner, lock = learner(), Runner(learner(1), whole_state=True), Lock()
    runner.reset(2)
    batch = runner.prepare(rollout())
    held = []
    updates = objective(model, runner, on_step=lambda: held.append(lock.held), lock=lock, n_epochs=3)
    before = [p.detach().clone() for p in model.parameters()]
    updates.update(batch, learning_rate=1e-3)
    assert held == [True, True, True] and model.value_net.count == 1  # PopArt takes the batch once
    assert any(not th.equal(b, p) for b, p in zip(before, model.parameters(), strict=True))
    assert set(updates.stats.pop()) >= {"train/policy_loss", "train/value_loss", "train/kl", "train/eta"}


def test_a_non_finite_batch_is_skipped_and_counted():
    model, runner = learner(), Runner(learner(1), whole_state=True)
    runner.reset(2)
    batch = runner.prepare(rollout())
    batch.rewards[0, 0] = float("nan")
    steps = []
    updates = objective(model, runner, on_step=lambda: steps.append(1))
    before = [p.detach().clone() for p in model.parameters()]
    assert updates.step(batch, learning_rate=1e-3) is False
    assert updates.skipped == 1 and steps == []
    assert all(th.equal(b, p) for b, p in zip(before, model.parameters(), strict=True))


@pytest.mark.parametrize("max_grad_norm", [None, 0.5])
def test_one_non_finite_gradient_skips_the_step_with_or_without_clipping(max_grad_norm):
    """Clipping's norm vouches for the model's gradients when it is finite; when it is not, each is looked
    at, and a finite loss with one infinite gradient is still skipped."""
    model, runner = learner(), Runner(learner(1), whole_state=True)
    runner.reset(2)
    batch = runner.prepare(rollout())
    step = GuardedStep(model, max_grad_norm)
    rates = [(model.optimizer, 1e-3)]
    before = [p.detach().clone() for p in model.parameters()]

    def forward():
        return model.forward_sequence(batch.observations, batch.episode_starts, batch.learner_state)

    hook = model.action_net.bias.register_hook(lambda grad: grad + float("inf"))
    out = forward()
    assert step.apply(out.values.mean() + out.logits.mean(), {}, rates, batch, batch.rewards, None) is False
    assert step.skipped == 1
    assert all(th.equal(b, p) for b, p in zip(before, model.parameters(), strict=True))
    finite = forward().values.mean()
    hook.remove()
    assert step.apply(finite, {}, rates, batch, batch.rewards, None) is True


def test_the_channel_numbers_publishes_and_a_refresh_loads_only_another_version():
    channel = ParameterChannel()
    source, copy = LstmPolicy(OBS, ACTIONS, lambda _: 1e-3), LstmPolicy(OBS, ACTIONS, lambda _: 1e-3)
    assert channel.latest is None and channel.refresh(copy, 0) == 0
    assert channel.publish(source.state_dict) == 1
    assert channel.refresh(copy, 0) == 1
    for key, value in copy.state_dict().items():
        assert th.equal(value, source.state_dict()[key])
    with th.no_grad():
        copy.action_net.weight.add_(1.0)
    assert channel.refresh(copy, 1) == 1  # the version it holds: nothing loaded
    assert not th.equal(copy.action_net.weight, source.action_net.weight)
    versions = []

    def publish() -> None:
        versions.append(channel.publish(source.state_dict))

    threads = [threading.Thread(target=publish) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert sorted(versions) == list(range(2, 10)) and channel.latest[0] == 9


@pytest.mark.parametrize("n_epochs", [1, 2])
def test_the_objective_is_what_vmpo_trains_with(n_epochs):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_ald import VMPO

    settings = {"n_envs": 2, "batch_size": 2, "async_learner": False, "vec_env_cls": DummyVecEnv, "seed": 0}
    model = VMPO("LstmPolicy", "CartPole-v1", n_epochs=n_epochs, **settings)
    model.learn(2 * 20 * 2)
    assert model.objective.model is model.policy and model.duals is model.objective.duals
    assert model.n_updates == 2 * n_epochs
