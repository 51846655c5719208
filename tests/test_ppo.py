"""PPO as the learner's objective: its loss is the reference-checked parts, its update's passes and
minibatches, every action distribution, the choice ``learner_objective=``, and a learning check."""

from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers import StopAtSuccess, small_budget_recall_model
from stable_baselines3.common.vec_env import DummyVecEnv
from test_learner_parts import SMALL_GTRXL, learner, rollout

from sb3_ald import ALD, VMPO
from sb3_ald.learning.objective import VMPOObjective
from sb3_ald.learning.ppo import PPOObjective
from sb3_ald.learning.runner import Runner
from sb3_ald.losses import clipped_surrogate, vtrace
from sb3_ald.policies import GTrXLPolicy

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
PPO_SETTINGS = dict(
    gamma=0.99,
    n_epochs=1,
    n_minibatches=1,
    clip_range=0.2,
    dual_clip=None,
    use_vtrace=True,
    vtrace_lambda=1.0,
    rho_bar=1.0,
    vf_coef=0.5,
    ent_coef=0.01,
    max_grad_norm=0.5,
)


def ppo(model: GTrXLPolicy, runner: Runner, **kwargs) -> PPOObjective:
    return PPOObjective(model, lambda batch: runner.start_state(model, batch), **{**PPO_SETTINGS, **kwargs})


def prepared(model: GTrXLPolicy, envs: int = 4) -> tuple[Runner, object]:
    """A rollout through the runner of a target that lags the model (another seed's parameters)."""
    runner = Runner(learner(seed=1), whole_state=True)
    runner.reset(envs)
    return runner, runner.prepare(rollout(envs=envs))


def by_hand(model: GTrXLPolicy, batch, normalize_advantage: bool = False):
    """The loss and value targets, composed from the model's outputs and the reference-checked functions."""
    out = model.forward_sequence(batch.observations, batch.episode_starts, batch.learner_state)
    dist, popart, steps = model.action_dist, model.value_net, batch.n_steps
    behaviour = dist.log_prob(batch.behaviour_logits, batch.actions)
    target = dist.log_prob(batch.target_logits, batch.actions)
    values = popart.unnormalise(out.values.detach())
    ends = batch.terminations, batch.truncations
    returns = vtrace(
        behaviour, target, batch.rewards, values[:steps], values[steps], *ends, 0.99,
        truncation_values=batch.truncation_values,
    )  # fmt: skip
    advantages = returns.advantages / popart.std
    if normalize_advantage:  # as SB3's PPO: over the minibatch, with its 1e-8
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    surrogate = clipped_surrogate(dist.log_prob(out.logits[:steps], batch.actions), target, advantages, 0.2)
    value_loss = popart.normalised_value_loss(out.values[:steps], returns.vs)
    entropy = dist.entropy(out.logits[:steps]).mean()
    return surrogate.loss + 0.5 * value_loss - 0.01 * entropy, returns.vs


def test_the_loss_is_the_clipped_surrogate_on_vtrace_advantages_plus_value_loss_minus_entropy():
    model = learner()
    runner, batch = prepared(model)
    objective = ppo(model, runner)
    loss, value_targets, stats = objective.loss(batch)
    expected_loss, expected_targets = by_hand(model, batch)
    th.testing.assert_close(loss, expected_loss)
    th.testing.assert_close(value_targets, expected_targets)
    # the target lags the model, so the ratios are not 1 and some leave the clip range
    assert stats["train/approx_kl"] > 0 and 0 < stats["train/clip_fraction"] <= 1
    assert 0 <= stats["train/rho_clipped"] <= 1
    dist, steps = model.action_dist, batch.n_steps
    out = model.forward_sequence(batch.observations, batch.episode_starts, batch.learner_state)
    kl = dist.kl(batch.target_logits, out.logits[:steps]).mean()  # KL(pi_T || pi_L), closed form
    assert stats["train/kl_target"] == pytest.approx(kl.item(), rel=1e-5) and kl > 0


def test_normalize_advantage_standardises_each_minibatchs_advantages():
    model = learner()
    runner, batch = prepared(model)
    plain = ppo(model, runner).loss(batch).loss
    loss = ppo(model, runner, normalize_advantage=True).loss(batch).loss
    th.testing.assert_close(loss, by_hand(model, batch, normalize_advantage=True)[0])
    assert not th.allclose(loss, plain)  # the advantages here are not already standardised


def test_an_update_takes_n_epochs_passes_of_n_minibatches_steps_and_popart_moves_once():
    model = learner()
    runner, batch = prepared(model, envs=4)
    steps: list[int] = []
    objective = ppo(model, runner, n_epochs=3, n_minibatches=2, on_step=lambda: steps.append(1))
    before = [p.detach().clone() for p in model.parameters()]
    objective.update(batch, learning_rate=1e-3)
    assert len(steps) == 3 * 2
    assert int(model.value_net.count) == 1  # the first pass's targets, once, as V-MPO's update does
    assert any(not th.equal(a, b) for a, b in zip(before, model.parameters(), strict=True))


def test_a_minibatch_is_whole_trajectories_from_their_own_start_state():
    """The loss of a minibatch of columns is the loss of those trajectories alone: the selection carries
    each trajectory's carried learner state."""
    model = learner()
    runner, batch = prepared(model, envs=4)
    objective = ppo(model, runner)
    columns = th.tensor([2, 0])
    part = objective.loss(batch.select(columns)).value_targets
    whole = objective.loss(batch).value_targets
    th.testing.assert_close(part, whole[:, columns], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    "action_space",
    [spaces.Discrete(3), spaces.MultiDiscrete([2, 3]), spaces.MultiBinary(3), spaces.Box(-1.0, 1.0, (2,))],
    ids=["discrete", "multidiscrete", "multibinary", "gaussian"],
)
def test_every_action_distribution_trains_with_ppo(action_space):
    obs = spaces.Box(0.0, 1.0, (5,), np.float32)
    th.manual_seed(0)
    model = GTrXLPolicy(obs, action_space, lambda _: 1e-3, **SMALL_GTRXL)
    dist, steps, envs = model.action_dist, 6, 3
    logits = th.randn(steps, envs, dist.n_params)
    batch = rollout(steps=steps, envs=envs, truncate_at=None)
    batch.behaviour_logits = logits
    batch.actions = dist.sample(logits)
    runner = Runner(model, whole_state=True)
    runner.reset(envs)
    objective = ppo(model, runner, n_epochs=2)
    objective.update(runner.prepare(batch), learning_rate=1e-3)
    logged = objective.stats.pop()
    assert np.isfinite(logged["train/loss"]) and objective.skipped == 0
    if isinstance(action_space, spaces.Box):
        assert logged["train/std"] > 0


def small(cls, objective: str, **kwargs):
    extra = {"learner_policy_kwargs": SMALL_GTRXL} if cls is ALD else {}
    settings = dict(n_envs=2, n_steps=8, batch_size=2, vec_env_cls=DummyVecEnv, seed=0, async_learner=False)
    return cls("LstmPolicy", "IMaze-9-v0", learner_objective=objective, **settings, **extra, **kwargs)


@pytest.mark.parametrize("cls", [VMPO, ALD])
def test_learner_objective_picks_the_objective_and_a_saved_model_keeps_it(cls, tmp_path):
    vmpo, model = small(cls, "vmpo"), small(cls, "ppo", n_epochs=2, n_minibatches=2, normalize_advantage=True)
    assert isinstance(vmpo.objective, VMPOObjective) and isinstance(model.objective, PPOObjective)
    model.learn(32)
    assert model.n_updates == 2 * 2 * 2  # two batches, two passes, two minibatches
    model.save(tmp_path / "ppo.zip")
    loaded = cls.load(tmp_path / "ppo.zip")
    assert isinstance(loaded.objective, PPOObjective) and loaded.n_minibatches == 2
    assert loaded.objective.normalize_advantage and not vmpo.normalize_advantage
    obs = np.zeros((1, *model.observation_space.shape), np.float32)
    action, loaded_action = (m.predict(obs, deterministic=True)[0] for m in (model, loaded))
    assert np.array_equal(loaded_action, action)
    for m in (vmpo, model, loaded):
        m.close()


@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"learner_objective": "a2c"}, "learner_objective must be one of ('vmpo', 'ppo')"),
        ({"n_minibatches": 3}, "n_minibatches must be at most batch_size (2)"),
        ({"n_minibatches": 0}, "n_minibatches"),
        ({"clip_range": 0.0}, "clip_range"),
    ],
)
def test_bad_ppo_settings_are_refused_naming_the_argument(kwargs, named):
    with pytest.raises(ValueError, match=named.replace("(", r"\(").replace(")", r"\)")):
        VMPO("LstmPolicy", "IMaze-9-v0", n_envs=2, batch_size=2, vec_env_cls=DummyVecEnv, **kwargs)


def test_ald_with_ppo_recalls_a_cue_with_a_transformer_learner_and_a_distilled_actor():
    """The CPU preset's `default:` entry with PPO (4 passes of 2 minibatches): 0.9 in 8.9-10.1k env steps
    on seeds 0 and 1 (V-MPO: 10.6-12.6k), the learner a small GTrXL, the actor an LSTM distilled from it."""
    model = small_budget_recall_model(ALD, EXPERIMENTS / "ald_cpu.yml", learner_objective="ppo", n_epochs=4,
                                      n_minibatches=2)  # fmt: skip
    stop = StopAtSuccess(0.9)
    try:
        model.learn(18_000, callback=stop)
    finally:
        model.close()
    assert stop.success >= 0.9, f"success {stop.success:.2f} after {model.num_timesteps} steps"


def test_dual_clip_bounds_a_negative_advantages_objective_by_hand():
    """Ratios 5 and 0.5 with advantages -1 and -1, clip 0.2, dual clip 3: PPO's objective min(rA, clip(r)A)
    is -5 and -0.8; the dual clip lifts -5 to max(-5, 3 * -1) = -3 (no gradient) and leaves -0.8. Loss
    (3 + 0.8) / 2 = 1.9; without the dual clip (5 + 0.8) / 2 = 2.9."""
    log_probs = th.log(th.tensor([5.0, 0.5])).requires_grad_()
    advantages = th.tensor([-1.0, -1.0])
    dual = clipped_surrogate(log_probs, th.zeros(2), advantages, 0.2, dual_clip=3.0)
    th.testing.assert_close(dual.loss, th.tensor(1.9))
    dual.loss.backward()
    th.testing.assert_close(log_probs.grad, th.tensor([0.0, 0.0]))  # -3 is flat; -0.8 is the clipped side
    th.testing.assert_close(clipped_surrogate(log_probs, th.zeros(2), advantages, 0.2).loss, th.tensor(2.9))
    with pytest.raises(ValueError, match="dual_clip must be > 1"):
        clipped_surrogate(log_probs, th.zeros(2), advantages, 0.2, dual_clip=1.0)


def test_a_ratio_beyond_floats_range_leaves_the_loss_and_gradient_finite():
    """An actor's action deep in the target's tail (log ratio 200: exp overflows to inf). With advantages
    1, -1 (dual clip 3) and 0, and clip 0.2, the objective is clip(r) A = 1.2, max(-inf, -3) = -3 and 0: the
    loss is -(1.2 - 3 + 0) / 3 = 0.6, flat in every log-prob, where inf * 0 would make it NaN (a PPO study on
    PendulumNoVel stopped on that)."""
    log_probs = th.tensor([200.0, 200.0, 200.0], requires_grad=True)
    advantages = th.tensor([1.0, -1.0, 0.0])
    surrogate = clipped_surrogate(log_probs, th.zeros(3), advantages, 0.2, dual_clip=3.0)
    th.testing.assert_close(surrogate.loss, th.tensor(0.6))
    surrogate.loss.backward()
    th.testing.assert_close(log_probs.grad, th.zeros(3))
    assert th.isfinite(surrogate.approx_kl) and surrogate.clip_fraction == 1.0


def test_appo_is_the_baselines_with_ppo_and_reads_right(tmp_path):
    import inspect

    from sb3_ald import APPO

    model = APPO("GTrXLPolicy", "IMaze-9-v0", n_envs=2, n_steps=8, batch_size=2, vec_env_cls=DummyVecEnv,
                 policy_kwargs=SMALL_GTRXL, seed=0, async_learner=False)  # fmt: skip
    assert isinstance(model.objective, PPOObjective) and (model.n_epochs, model.n_minibatches) == (4, 2)
    assert inspect.signature(APPO.__init__).parameters["learner_objective"].default == "ppo"
    model.learn(16)
    model.save(tmp_path / "appo.zip")
    loaded = APPO.load(tmp_path / "appo.zip")
    assert isinstance(loaded.objective, PPOObjective) and loaded.n_updates == model.n_updates
    for m in (model, loaded):
        m.close()
    with pytest.raises(ValueError, match="APPO trains with learner_objective='ppo'"):
        APPO("LstmPolicy", "IMaze-9-v0", n_envs=2, vec_env_cls=DummyVecEnv, learner_objective="vmpo")
    preset = APPO.from_preset("cpu", "IMaze-9-v0", policy="GTrXLPolicy", n_envs=2)
    assert type(preset.policy).__name__ == "GTrXLPolicy" and preset.learner_objective == "ppo"
    preset.close()
    with pytest.raises(ValueError, match="APPO has CPU presets only"):
        APPO.from_preset("paper", "IMaze-9-v0")
