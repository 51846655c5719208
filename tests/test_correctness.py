"""The learner loop under threads: each test pins a defect a review found (issue 11)."""

import io
import threading

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import torch.nn.functional as F
from helpers import rollouts, worker_threads
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_ald  # noqa: F401
from sb3_ald.ald import ALD
from sb3_ald.losses import NonFiniteError, vtrace
from sb3_ald.vmpo import VMPO

SMALL_LEARNER = dict(d_model=32, n_layers=1, n_heads=2, head_dim=16, mem_len=16)


def vec_env(n: int = 4, seed: int = 0, **kwargs):
    return make_vec_env("IMaze-9-v0", n_envs=n, seed=seed, vec_env_cls=DummyVecEnv, **kwargs)


def make_ald(n_envs: int = 4, env=None, **kwargs) -> ALD:
    kwargs = {
        "n_steps": 8,
        "batch_size": 4,
        "seed": 0,
        "learner_policy_kwargs": SMALL_LEARNER,
        "n_distill_workers": 2,
        "async_learner": True,  # the learner and distill threads these tests are about, on any machine
        **kwargs,
    }
    return ALD("LstmPolicy", env if env is not None else vec_env(n_envs), **kwargs)


def params(module: th.nn.Module) -> th.Tensor:
    return th.cat([p.detach().flatten() for p in module.parameters()]).clone()


def first_rollout(model: VMPO):
    return rollouts(model)[0]


def test_ent_coef_takes_the_policy_entropy_off_the_loss():
    model = VMPO("LstmPolicy", vec_env(), n_steps=8, batch_size=4, seed=0, async_learner=False)
    batch = model.runner.prepare(first_rollout(model))
    plain, _, stats = model.objective.loss(batch)
    assert model.objective.ent_coef == 0.0 and "train/entropy" not in stats  # the paper's V-MPO: no bonus
    model.objective.ent_coef = 0.1
    bonus, _, stats = model.objective.loss(batch)
    with th.no_grad():
        state = model.runner.start_state(model.policy, batch)
        out = model.policy.forward_sequence(batch.observations, batch.episode_starts, state)
        entropy = model.policy.action_dist.entropy(out.logits[: batch.n_steps]).mean()
    th.testing.assert_close(bonus, plain - 0.1 * entropy)
    assert stats["train/entropy"] == pytest.approx(entropy.item())
    model.close()


# ---------------------------------------------------------------------- 1. V-trace in VMPO
def test_vmpo_vtrace_uses_the_target_network_for_rho():
    model = VMPO("LstmPolicy", vec_env(), n_steps=8, batch_size=4, seed=0, async_learner=False)
    batch = model.runner.prepare(first_rollout(model))
    # the runner pass ran: the target network's logits, here equal to the acting copy's
    assert batch.target_logits is not None
    th.testing.assert_close(batch.target_logits, batch.behaviour_logits)
    model.objective.use_vtrace = False
    plain = model.objective.loss(batch)[1]
    model.objective.use_vtrace = True
    same = model.objective.loss(batch)[1]
    th.testing.assert_close(same, plain)  # behaviour == target: rho = 1, nothing to correct

    batch.behaviour_logits = th.randn_like(batch.behaviour_logits)
    corrected = model.objective.loss(batch)[1]
    model.objective.use_vtrace = False
    assert not th.allclose(corrected, model.objective.loss(batch)[1])
    # and what it computes is V-trace with rho = pi_target / pi_behaviour
    actions = batch.actions[..., None]
    with th.no_grad():
        values = model.policy.predict_values(batch.observations, batch.episode_starts, batch.initial_state)
    expected = vtrace(
        F.log_softmax(batch.behaviour_logits, -1).gather(-1, actions)[..., 0],
        F.log_softmax(batch.target_logits, -1).gather(-1, actions)[..., 0],
        batch.rewards,
        values[:-1],
        values[-1],
        batch.terminations,
        batch.truncations,
        model.gamma,
        truncation_values=batch.truncation_values,
    )
    th.testing.assert_close(corrected, expected.vs)


# ---------------------------------------------------------------------- 3. consistent checkpoints
def slow_applies(model: ALD, record: dict) -> None:
    """Make each distill apply take time in the middle (a save in between would tear it) and record,
    per step, the actor after the apply and after the step's publishing (which rescales its value
    layer to the learner's PopArt statistics): the two whole states a save may see."""
    optimizer, apply = model.policy.optimizer, model.policy.optimizer.apply
    distiller = model.distillation.distiller
    half, after_step = len(list(model.policy.parameters())) // 2, distiller._after_step

    def apply_in_two(grads):
        apply([g if i < half else None for i, g in enumerate(grads)])
        threading.Event().wait(0.002)
        apply([g if i >= half else None for i, g in enumerate(grads)])
        steps = {int(s["step"]) for s in optimizer.state.values()}
        if len(steps) == 1:  # with one worker, always
            record.setdefault(steps.pop(), []).append(params(model.policy))

    def publish_and_record(count):
        after_step(count)
        record.setdefault(count, []).append(params(model.policy))

    optimizer.apply, distiller._after_step = apply_in_two, publish_and_record


class SaveEvery(BaseCallback):
    def __init__(self, every: int) -> None:
        super().__init__()
        self.every, self.saved = every, []

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            buffer = io.BytesIO()
            self.model.save(buffer)
            self.saved.append(buffer)
        return True


@pytest.mark.parametrize("workers", [1, 2])
def test_saves_while_distill_workers_run_are_whole_distill_steps(workers):
    model = make_ald(n_distill_workers=workers, actor_update_interval=1, target_dprl=4.0)
    record: dict = {}
    slow_applies(model, record)
    saver = SaveEvery(every=8)
    model.learn(1024, callback=saver)
    assert len(saver.saved) >= 20 and len(record) > 10
    names = [name for name, _ in model.policy.named_parameters()]
    for buffer in saver.saved:
        buffer.seek(0)
        # the file as written: loading would rescale the actor's value layer to the learner's statistics
        _, saved_params, _ = load_from_zip_file(buffer)
        steps = {int(s["step"]) for s in saved_params["policy.optimizer"]["state"].values()}
        assert len(steps) == 1, f"a save caught an update half-applied: per-parameter steps {steps}"
        (step,) = steps
        if workers == 1 and step:  # one writer: the saved actor is one recorded after that many steps
            saved = th.cat([saved_params["policy"][name].flatten() for name in names])
            assert any(th.equal(saved, actor) for actor in record[step])
        buffer.seek(0)
        ALD.load(buffer)  # and it loads


# ---------------------------------------------------------------------- 4. publish versions
def test_publish_versions_are_unique_and_newer_means_newer_from_many_threads():
    model = make_ald(async_learner=False)
    first = model.channel.latest[0]
    offers = []
    clock = iter(range(10**6))
    mine = threading.local()

    def snapshot():
        mine.tick = next(clock)  # taken in the order the snapshots are
        return {"tick": th.tensor(mine.tick)}

    def offer():
        for _ in range(50):
            offers.append((model.channel.publish(snapshot), mine.tick))
            model.distillation.publish_actor()  # the distill workers' path, racing the others

    threads = [threading.Thread(target=offer) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    versions = sorted(v for v, _ in offers)
    assert len(set(versions)) == len(versions) == 400
    assert model.channel.latest[0] == first + 800  # none lost: 400 offers and 400 actors
    ticks = [tick for _, tick in sorted(offers)]
    assert ticks == sorted(ticks)  # a higher version always holds a later snapshot


# ---------------------------------------------------------------------- 5. drain on return
def test_learn_trains_on_every_counted_rollout_and_the_runner_memory_has_no_hole():
    model = make_ald(target_update_interval=10**6, target_dprl=None, n_distill_workers=1)
    submitted = []
    update = model.objective.update

    def record(rollout):  # the runner sees the rollouts in the order they were produced
        submitted.append((rollout.observations[:-1].clone(), rollout.episode_starts[:-1].clone()))

    def slow_update(*args):
        threading.Event().wait(0.02)  # the queue fills while the learner works
        update(*args)

    model.runner.sinks.append(record)
    model.objective.update = slow_update
    model.learn(320)
    model.learn(320, reset_num_timesteps=False)
    # a rollout of the 4 envs is one batch of 4: nothing waits for a fuller batch
    assert model.distillation.pacer.learned == model.num_timesteps == 640
    state = model.target_policy.initial_state(4)
    with th.no_grad():
        for obs, starts in submitted:
            state = model.target_policy.forward_sequence(obs, starts, state).state
    carried = model.target_policy.initial_state(4)
    for i, column in enumerate(model.runner.states):
        carried.states[:, :, i] = column.states[:, :, 0]
        carried.valid[:, i] = column.valid[:, 0]
    th.testing.assert_close(carried.states, state.states, atol=1e-5, rtol=1e-5)
    assert th.equal(carried.valid, state.valid)


# ---------------------------------------------------------------------- 6. PopArt and the replay
def test_replay_keeps_unnormalised_targets_and_the_actor_follows_the_learner_scale():
    model = make_ald(async_learner=False)
    batch = model.runner.prepare(first_rollout(model))
    with th.no_grad():
        expected = model.target_policy.predict_values(
            batch.observations[:-1], batch.episode_starts[:-1], model.target_policy.initial_state(4)
        )
    stored = model.distillation.replay._storage.target_values[:, :4]
    th.testing.assert_close(stored, expected, atol=1e-5, rtol=1e-5)

    # the learner's scale moves: the actor takes it without changing the returns it predicts
    obs, starts, state = batch.observations[:-1], batch.episode_starts[:-1], batch.initial_state
    with th.no_grad():
        before = model.policy.predict_values(obs, starts, state)
    model.learner.value_net.update(th.full((64,), 50.0))
    model.distillation.publish_actor()
    assert model.policy.value_net.mean == model.learner.value_net.mean
    with th.no_grad():
        th.testing.assert_close(model.policy.predict_values(obs, starts, state), before, atol=1e-4, rtol=1e-4)


def test_time_limits_bootstrap_from_the_target_learner():
    env = vec_env(2, env_kwargs={"max_episode_steps": 5})
    model = make_ald(env=env, async_learner=False)
    rollout = first_rollout(model)
    assert rollout.truncations.any()
    acting = rollout.truncation_values.clone()
    batch = model.runner.prepare(rollout)
    target = model.target_policy
    for t, b in th.nonzero(batch.truncations).tolist():
        with th.no_grad():
            out = target.forward_sequence(
                batch.observations[: t + 1, b : b + 1],
                batch.episode_starts[: t + 1, b : b + 1],
                target.initial_state(1),
            )
            value = target.state_values(batch.final_observations[t, b : b + 1], out.state)
        th.testing.assert_close(batch.truncation_values[t, b], value[0], atol=1e-5, rtol=1e-5)
        assert batch.truncation_values[t, b] != acting[t, b]  # the actor's guess is replaced


# ---------------------------------------------------------------------- 7. the smaller ones
def test_ald_learn_takes_sb3_positional_arguments(tmp_path):
    model = make_ald(async_learner=False, tensorboard_log=str(tmp_path))
    assert model.learn(64, None, 1, "positional") is model
    assert (tmp_path / "positional_1").is_dir()


def test_close_stops_the_distill_threads():
    model = make_ald()
    model.distillation.start()
    assert any(t.name.startswith("sb3-ald-distill") for t in worker_threads())
    model.close()
    assert worker_threads() == []


def test_a_ctrl_c_while_close_waits_for_a_distill_thread_still_stops_every_thread():
    """A second Ctrl-C during cleanup once left the threads running and the process aborted at exit."""
    model = make_ald()
    model.distillation.start()
    distill = next(t for t in worker_threads() if t.name.startswith("sb3-ald-distill"))
    join, calls = distill.join, []

    def interrupted_once(timeout: float | None = None) -> None:
        calls.append(timeout)
        if len(calls) == 1:
            raise KeyboardInterrupt
        join(timeout)

    distill.join = interrupted_once
    with pytest.raises(KeyboardInterrupt):
        model.close()
    assert len(calls) == 2 and worker_threads() == []


class StopAt(BaseCallback):
    def __init__(self, at: int) -> None:
        super().__init__()
        self.at, self.new_obs = at, None

    def _on_step(self) -> bool:
        if self.n_calls == self.at:
            self.new_obs = self.locals["new_obs"].copy()
            return False
        return True


def test_a_callback_stop_mid_rollout_leaves_acting_in_step_with_the_envs():
    model = make_ald(async_learner=False)
    stop = StopAt(at=3)
    model.learn(1000, callback=stop)
    np.testing.assert_array_equal(model._last_obs, stop.new_obs)  # where the envs are
    assert model._last_episode_starts.all()  # every memory restarts there: none spans dropped steps
    model.learn(64, reset_num_timesteps=False)


# ---------------------------------------------------------------------- non-finite values
class RewardAt(gym.Wrapper):
    """Reward `value` on the `at`-th step of each env (`every`: on every step from then on)."""

    def __init__(self, env: gym.Env, value: float, at: int = 10, every: bool = False) -> None:
        super().__init__(env)
        self.value, self.at, self.every, self._t = value, at, every, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._t += 1
        if self._t == self.at or (self.every and self._t > self.at):
            reward = self.value
        return obs, reward, terminated, truncated, info


def test_a_nan_reward_skips_that_update_and_training_goes_on():
    env = vec_env(4, wrapper_class=RewardAt, wrapper_kwargs={"value": float("nan")})
    model = make_ald(env=env, async_learner=False)
    model.learn(512)
    assert model.objective.skipped >= 1 and model.n_updates > 0
    for module in (model.policy, model.learner):
        assert th.isfinite(params(module)).all()
    assert th.isfinite(model.learner.value_net.mean) and th.isfinite(model.learner.value_net.std)


@pytest.mark.parametrize("async_learner", [True, False])
def test_huge_rewards_stop_training_with_the_batch_statistics(async_learner):
    env = vec_env(4, wrapper_class=RewardAt, wrapper_kwargs={"value": 1e30, "at": 1, "every": True})
    model = make_ald(env=env, async_learner=async_learner)
    before = params(model.learner)
    with pytest.raises(Exception, match=r"in a row .* rewards in \[") as raised:
        model.learn(2048)
    error = raised.value if isinstance(raised.value, NonFiniteError) else raised.value.__cause__
    assert isinstance(error, NonFiniteError)
    th.testing.assert_close(params(model.learner), before, rtol=0, atol=0)  # never reached the parameters
    assert worker_threads() == []


# ---------------------------------------------------------------------- exact resume
@pytest.mark.parametrize("algo", ["ald", "ald-process", "vmpo", "vmpo-held-noise"])
def test_save_load_and_replay_resume_bit_identically(tmp_path, algo):
    def make():
        env = vec_env(3)
        if algo == "vmpo-held-noise":  # the split falls inside a held draw (80 steps per env, held 3)
            env = make_vec_env("Pendulum-v1", n_envs=3, seed=0, vec_env_cls=DummyVecEnv)
            return VMPO("LstmPolicy", env, n_steps=8, batch_size=4, seed=0, async_learner=False, noise_hold=3)
        if algo.startswith("ald"):
            distill_in = "process" if algo == "ald-process" else "threads"
            return make_ald(env=env, async_learner=False, distill_in=distill_in)
        return VMPO(
            "AsymmetricPolicy",
            env,
            n_steps=8,
            batch_size=4,
            seed=0,
            async_learner=False,
            policy_kwargs={"critic_kwargs": SMALL_LEARNER},
        )

    cls = ALD if algo.startswith("ald") else VMPO
    whole = make()
    whole.learn(480)
    split = make()
    split.learn(240)
    split.save(tmp_path / "model")
    split.save_replay_buffer(tmp_path / "resume")
    resumed = cls.load(tmp_path / "model", env=split.env, force_reset=False)
    resumed.load_replay_buffer(tmp_path / "resume")
    resumed.learn(240, reset_num_timesteps=False)
    assert resumed.num_timesteps == whole.num_timesteps
    modules = ["policy"] + (["learner"] if algo.startswith("ald") else [])
    for name in modules:
        th.testing.assert_close(params(getattr(resumed, name)), params(getattr(whole, name)), rtol=0, atol=0)
