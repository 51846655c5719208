"""Every space RecurrentPPO takes, for ALD and VMPO: learn, predict, save/load, evaluate_policy, pools."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import (
    ACTION_KINDS,
    OBSERVATION_KINDS,
    SPACES_ID,
    SpacesEnv,
    action_space,
    observation_space,
    rollouts,
)
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_ald  # noqa: F401
from sb3_ald.ald import ALD
from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.observations import check_observation_space
from sb3_ald.policies import CnnLstmPolicy, LstmPolicy
from sb3_ald.vmpo import VMPO

SMALL_GTRXL = dict(d_model=16, n_layers=1, n_heads=2, head_dim=8, mem_len=8)
CASES = (
    [(obs, "discrete") for obs in OBSERVATION_KINDS]
    + [("box", act) for act in ACTION_KINDS if act != "discrete"]
    + [("dict", "box"), ("image", "multibinary")]
)


def make(algo: str, env, **kwargs):
    kwargs = {"policy_kwargs": {"lstm_hidden_size": 8}, **kwargs}
    common = dict(n_steps=6, batch_size=2, n_envs=2, seed=0, **kwargs)
    if algo == "ald":
        return ALD(
            "LstmPolicy",
            env,
            learner_policy_kwargs=SMALL_GTRXL,
            n_distill_workers=1,
            distill_batch_size=2,
            **common,
        )
    return VMPO("LstmPolicy", env, **common)


def vec_env(obs: str, act: str, n: int = 2) -> DummyVecEnv:
    return DummyVecEnv([lambda: Monitor(SpacesEnv(obs, act)) for _ in range(n)])


@pytest.mark.parametrize("algo", ["ald", "vmpo"])
@pytest.mark.parametrize(("obs", "act"), CASES)
def test_learn_predict_save_load_evaluate(algo, obs, act, tmp_path):
    model = make(algo, vec_env(obs, act))
    model.learn(48)
    assert model.num_timesteps >= 48 and model.n_updates > 0

    raw = SpacesEnv(obs, act)  # unwrapped: channel-last images, as a user's own env gives them
    single, _ = raw.reset(seed=1)
    action, state = model.predict(single, deterministic=True)
    assert isinstance(action, np.ndarray) and action.shape == raw.action_space.shape
    assert raw.action_space.contains(np.asarray(action, raw.action_space.dtype))
    assert all(isinstance(x, np.ndarray) for x in state)  # numpy states, as RecurrentPPO returns
    batch = (
        {k: np.stack([v, v]) for k, v in single.items()}
        if isinstance(single, dict)
        else np.stack([single] * 2)
    )
    actions, state = model.predict(batch, state=None, episode_start=np.ones(2), deterministic=True)
    assert actions.shape == (2, *raw.action_space.shape)
    # same observation, same fresh state, same action (to round-off: a batch of 2 is another kernel)
    np.testing.assert_allclose(actions[0], action, rtol=1e-5, atol=1e-6)

    model.save(tmp_path / "model")
    loaded = type(model).load(tmp_path / "model")
    np.testing.assert_allclose(loaded.predict(single, deterministic=True)[0], action, rtol=1e-5, atol=1e-6)
    mean, _ = evaluate_policy(loaded, Monitor(raw), n_eval_episodes=2)
    assert np.isfinite(mean)
    model.close()


@pytest.mark.parametrize(("obs", "act"), [("dict", "box"), ("image", "multidiscrete")])
def test_actor_processes_carry_every_space(obs, act):
    env = gym.make(SPACES_ID, obs=obs, act=act)
    model = make("ald", env, actors="processes")
    model.learn(48)
    assert model.num_timesteps >= 48 and model.n_updates > 0
    model.close()


def test_dict_observations_travel_as_dicts_of_arrays():
    model = make("ald", vec_env("dict", "discrete"))
    (rollout,) = rollouts(model)
    assert isinstance(rollout, TrajectoryBatch)
    assert set(rollout.observations) == {"image", "cue", "vec"}
    assert rollout.observations["image"].shape == (7, 2, 3, 36, 36)  # transposed by SB3, steps T + 1
    assert rollout.observations["image"].dtype == th.uint8  # images stay uint8 in the buffers
    model.runner.prepare(rollout)
    sample = model.distillation.replay.sample(3)
    assert set(sample.observations) == {"image", "cue", "vec"} and sample.observations["vec"].shape == (
        6,
        3,
        3,
    )


def test_images_are_scaled_as_sb3_scales_them():
    space = observation_space("image")
    policy = LstmPolicy(space, action_space("discrete"), lambda _: 1e-3)
    image = th.full((1, 1, 7, 7, 3), 255, dtype=th.uint8)
    features = policy._features(image, (1, 1))
    assert features.max().item() == 1.0  # divided by 255, on the lean path too
    cnn = CnnLstmPolicy(
        gym.spaces.Box(0, 255, (3, 36, 36), np.uint8), action_space("discrete"), lambda _: 1e-3
    )
    assert type(cnn.features_extractor).__name__ == "NatureCNN"


def test_predict_lean_path_equals_the_general_path():
    policy = LstmPolicy(observation_space("box"), action_space("discrete"), lambda _: 1e-3)
    observations = np.random.default_rng(0).uniform(-1, 1, (6, 3)).astype(np.float32)
    starts = [True, False, False, True, False, False]

    def run() -> list:
        state, out = None, []
        for obs, start in zip(observations, starts, strict=True):
            action, state = policy.predict(obs, state, np.array([start]), deterministic=True)
            out.append((action, state))
        return out

    lean = run()
    policy._flat_box = False  # through obs_to_tensor and SB3's extractor instead
    for (a1, s1), (a2, s2) in zip(lean, run(), strict=True):
        assert a1.shape == a2.shape == () and a1 == a2  # one observation: a 0-d array, as SB3
        for x1, x2 in zip(s1, s2, strict=True):
            np.testing.assert_allclose(x1, x2, rtol=1e-6, atol=1e-7)


def test_predict_refuses_the_gym_reset_tuple_with_a_clear_message():
    model = make("vmpo", vec_env("box", "discrete"))
    env = SpacesEnv("box", "discrete")
    with pytest.raises(ValueError, match="mixing Gym API with SB3 VecEnv API"):
        model.predict(env.reset(seed=0))


@pytest.mark.parametrize("algo", [ALD, VMPO])
def test_a_tuple_observation_space_is_refused_at_construction(algo):
    class TupleObs(gym.ObservationWrapper):
        def __init__(self, env):
            super().__init__(env)
            self.observation_space = gym.spaces.Tuple([gym.spaces.Discrete(2), gym.spaces.Discrete(3)])

    with pytest.raises(
        ValueError, match=rf"{algo.__name__} supports .*observation spaces, got Tuple.*FlattenObservation"
    ):
        algo("LstmPolicy", TupleObs(SpacesEnv()))


def test_a_dict_with_text_is_refused_with_the_keys_to_drop():
    space = gym.spaces.Dict(
        {"image": gym.spaces.Box(0, 255, (7, 7, 3), np.uint8), "mission": gym.spaces.Text(8)}
    )
    with pytest.raises(ValueError, match=r"got Dict.*FilterObservation drops the text keys \['mission'\]"):
        check_observation_space(space, "ALD")


def test_minigrid_with_its_mission_is_refused_naming_the_wrapper():
    pytest.importorskip("minigrid")
    with pytest.raises(ValueError, match=r"drops the text keys \['mission'\].*ImgObsWrapper"):
        ALD("LstmPolicy", "MiniGrid-MemoryS7-v0")


def test_a_tuple_observation_space_trains_once_flattened_as_the_error_says():
    class TupleEnv(gym.Env):
        observation_space = gym.spaces.Tuple([gym.spaces.Discrete(2), gym.spaces.Discrete(3)])
        action_space = gym.spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, False, False, {}

    env = gym.wrappers.FlattenObservation(TupleEnv())
    assert env.observation_space.shape == (5,)
    model = ALD("LstmPolicy", env, n_envs=1, n_steps=4, batch_size=1, seed=0)
    model.learn(8)
    assert model.num_timesteps == 8


def test_box_actions_are_clipped_when_stepping_and_stored_unclipped():
    env = vec_env("box", "box")
    model = make("vmpo", env, policy_kwargs={"lstm_hidden_size": 8, "log_std_init": 2.0})
    (rollout,) = rollouts(model)  # SpacesEnv asserts the bounds
    assert rollout.actions.abs().max() > 1.0  # std e^2: the stored actions leave the bounds


def test_minigrid_memory_behind_img_obs_wrapper_when_installed():
    pytest.importorskip("minigrid")
    from minigrid.wrappers import ImgObsWrapper
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env("MiniGrid-MemoryS7-v0", n_envs=2, wrapper_class=ImgObsWrapper, vec_env_cls=DummyVecEnv)
    model = make("ald", env)
    model.learn(48)
    raw = ImgObsWrapper(gym.make("MiniGrid-MemoryS7-v0"))
    mean, _ = evaluate_policy(model, Monitor(raw), n_eval_episodes=1)
    assert np.isfinite(mean)


def test_popgym_multidiscrete_observations_when_installed():
    popgym = pytest.importorskip("popgym")
    env = DummyVecEnv([lambda: Monitor(popgym.envs.count_recall.CountRecallEasy()) for _ in range(2)])
    model = make("vmpo", env)
    model.learn(48)
    assert model.n_updates > 0


def test_gaussian_policies_get_the_decoupled_trust_region():
    model = make("vmpo", vec_env("box", "box"), async_learner=False, eps_alpha_mean=0.02, eps_alpha_cov=1e-4)
    assert model.duals.alpha.shape == (2,)  # one multiplier for the mean, one for the covariance
    assert model.objective.trust_region_eps == (0.02, 1e-4)
    rollout = model.runner.prepare(rollouts(model)[0])
    stats = model.objective.loss(rollout)[2]
    assert {"train/kl_mean", "train/kl_cov", "train/alpha_mean", "train/alpha_cov"} <= set(stats)
    # the Gaussian's std, as SB3's PPO logs it (log_std_init 0: std 1 before any update)
    assert math.isclose(stats["train/std"], 1.0, rel_tol=1e-6)
    discrete = make("vmpo", vec_env("box", "discrete"))
    assert discrete.duals.alpha.shape == () and discrete.objective.trust_region_eps == discrete.eps_alpha


def test_a_cnn_actor_gets_a_cnn_learner_and_learns_on_channel_last_images():
    big = gym.spaces.Box(0, 255, (36, 36, 3), np.uint8)

    class BigImages(gym.ObservationWrapper):
        def __init__(self, inner):
            super().__init__(inner)
            self.observation_space = big

        def observation(self, observation):
            return np.resize(observation, big.shape)

    env = DummyVecEnv([lambda: Monitor(BigImages(SpacesEnv("image", "discrete"))) for _ in range(2)])
    model = ALD("CnnLstmPolicy", env, n_steps=6, batch_size=2, seed=0, learner_policy_kwargs=SMALL_GTRXL)
    assert type(model.policy.features_extractor).__name__ == "NatureCNN"
    assert type(model.learner.features_extractor).__name__ == "NatureCNN"
    model.learn(24)
    action, _ = model.predict(big.sample())  # channel-last, as the env gives it
    assert action.shape == ()


def test_a_state_dependent_log_std_comes_from_the_head():
    space = action_space("box")
    fixed = LstmPolicy(observation_space("box"), space, lambda _: 1e-3, log_std_init=-1.0)
    per_state = LstmPolicy(
        observation_space("box"), space, lambda _: 1e-3, log_std_init=-1.0, state_dependent_std=True
    )
    assert fixed.action_net.out_features == 2 and fixed.log_std.shape == (2,)
    assert per_state.action_net.out_features == 4 and per_state.log_std is None
    obs = th.randn(5, 3)
    for policy in (fixed, per_state):
        logits, _ = policy.act(obs, None, policy.initial_state(5))
        assert logits.shape == (5, 4)
    th.testing.assert_close(fixed.act(obs, None, fixed.initial_state(5))[0][:, 2:], th.full((5, 2), -1.0))
    model = make(
        "vmpo", vec_env("box", "box"), policy_kwargs={"lstm_hidden_size": 8, "state_dependent_std": True}
    )
    model.learn(24)
    assert model.n_updates > 0
