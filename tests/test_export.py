"""The deployable actor: every export format computes what the training code's LSTM actor computes."""

import json
import subprocess
import sys
from collections import OrderedDict
from importlib.util import find_spec

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from gymnasium import spaces
from gymnasium.wrappers import FilterObservation
from helpers import SPACES_ID, action_space, observation_space
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize, VecTransposeImage

from sb3_ald import ALD, VMPO
from sb3_ald.actor import ActorLoop, ActorSpec
from sb3_ald.actor_runtimes import NumpyMirror, TorchActor, make_runtime
from sb3_ald.export import example_observation, load_policy, main, numpy_supports, write_actor
from sb3_ald.policies import AsymmetricPolicy, GTrXLPolicy, LstmPolicy
from sb3_ald.registry import register_envs
from sb3_ald.runtime import NumpyActor, latency_us, load_actor

needs_onnx = pytest.mark.skipif(
    find_spec("onnx") is None or find_spec("onnxruntime") is None, reason="needs sb3-ald[deploy]"
)
FORMATS = ["numpy", pytest.param("onnx", marks=needs_onnx), "torchscript"]
TOLERANCE = dict(atol=1e-5, rtol=1e-4)  # float32 through 200 recurrent steps


def policy_for(obs_kind: str, act_kind: str, seed: int = 0) -> LstmPolicy:
    """An LSTM actor with random weights and PopArt statistics away from the identity."""
    th.manual_seed(seed)
    space = observation_space(obs_kind)
    if obs_kind == "image":  # the policy sees what VecTransposeImage makes of it
        space = VecTransposeImage.transpose_space(space)
    policy = LstmPolicy(space, action_space(act_kind), lambda _: 0.0, lstm_hidden_size=16, log_std_init=-0.5)
    policy.value_net.set_statistics(th.tensor(2.0), th.tensor(13.0), th.tensor(1.0))
    with th.no_grad():
        for parameter in policy.parameters():  # larger than the init, so the gates saturate somewhere
            parameter.mul_(3.0)
    return policy


def random_trajectory(space: spaces.Space, steps: int, n: int, seed: int = 0) -> tuple[object, np.ndarray]:
    """Observations [T, B, ...] sampled from the space, and episode starts [T, B] (about 1 in 10)."""
    space.seed(seed)
    samples = [[space.sample() for _ in range(n)] for _ in range(steps)]
    if isinstance(space, spaces.Dict):
        obs = {key: np.array([[s[key] for s in row] for row in samples]) for key in space.spaces}
    else:
        obs = np.array(samples)
    starts = (np.random.default_rng(seed).random((steps, n)) < 0.1).astype(np.float32)
    starts[0] = 1.0
    return obs, starts


def index(obs, t):
    return {key: value[t] for key, value in obs.items()} if isinstance(obs, dict) else obs[t]


def reference(policy: LstmPolicy, obs, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Logits and unnormalised values from the training code's whole-sequence call."""
    tensors = {k: th.as_tensor(v) for k, v in obs.items()} if isinstance(obs, dict) else th.as_tensor(obs)
    with th.no_grad():
        out = policy.forward_sequence(tensors, th.as_tensor(starts), policy.initial_state(starts.shape[1]))
        return out.logits.numpy(), policy.value_net.unnormalise(out.values).numpy()


def run_runtime(actor, obs, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    state, logits, values = actor.initial_state(starts.shape[1]), [], []
    for t in range(len(starts)):
        values.append(actor.values(index(obs, t), actor._reset(state, starts[t])))
        params, state = actor.forward(index(obs, t), state, starts[t])
        logits.append(params)
    return np.stack(logits), np.stack(values)


def assert_exported_actor_matches(
    policy: LstmPolicy, fmt: str, tmp_path, steps: int = 40, n: int = 2
) -> None:
    """The actor written in `fmt` gives the sequence model's logits and values on a random trajectory."""
    obs, starts = random_trajectory(policy.observation_space, steps=steps, n=n)
    logits, values = reference(policy, obs, starts)
    got_logits, got_values = run_runtime(
        load_actor(write_actor(policy, tmp_path / "actor", fmt)), obs, starts
    )
    np.testing.assert_allclose(got_logits, logits, **TOLERANCE)
    np.testing.assert_allclose(got_values, values, **TOLERANCE)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("act", ["discrete", "multidiscrete", "multibinary", "box"])
def test_every_format_gives_the_sequence_models_logits_values_and_greedy_actions(fmt, act, tmp_path):
    policy = policy_for("box", act)
    obs, starts = random_trajectory(policy.observation_space, steps=200, n=3)
    logits, values = reference(policy, obs, starts)
    actor = load_actor(write_actor(policy, tmp_path / "actor", fmt))
    got_logits, got_values = run_runtime(actor, obs, starts)
    np.testing.assert_allclose(got_logits, logits, **TOLERANCE)
    np.testing.assert_allclose(got_values, values, **TOLERANCE)
    greedy = policy.action_dist.sample(th.as_tensor(logits), deterministic=True).numpy()
    np.testing.assert_allclose(actor.sample(got_logits, deterministic=True), greedy, **TOLERANCE)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize(
    "obs_kind", ["image", "image-channel-first", "discrete", "multidiscrete", "multibinary"]
)
def test_observation_preprocessing_is_sb3s(fmt, obs_kind, tmp_path):
    policy = policy_for(obs_kind, "discrete")
    obs, starts = random_trajectory(policy.observation_space, steps=40, n=2)
    logits, _ = reference(policy, obs, starts)
    got, _ = run_runtime(load_actor(write_actor(policy, tmp_path / "actor", fmt)), obs, starts)
    np.testing.assert_allclose(got, logits, **TOLERANCE)


@pytest.mark.parametrize("fmt", FORMATS)
def test_dict_observations(fmt, tmp_path):
    th.manual_seed(0)
    space = spaces.Dict({"cue": spaces.Discrete(2), "vec": spaces.Box(-1, 1, (3,), np.float32)})
    assert_exported_actor_matches(LstmPolicy(space, spaces.Discrete(3), lambda _: 0.0), fmt, tmp_path)


@pytest.mark.parametrize("fmt", [pytest.param("onnx", marks=needs_onnx), "torchscript"])
def test_a_cnn_extractor_exports_as_a_graph_and_numpy_says_why_not(fmt, tmp_path):
    space = observation_space("dict")
    space["image"] = VecTransposeImage.transpose_space(space["image"])
    policy = LstmPolicy(space, spaces.Discrete(3), lambda _: 0.0)
    why = numpy_supports(policy)
    assert why is not None and "onnx" in why
    with pytest.raises(ValueError, match="onnx or torchscript"):
        write_actor(policy, tmp_path / "actor", "numpy")
    obs, starts = random_trajectory(policy.observation_space, steps=10, n=2)
    logits, _ = reference(policy, obs, starts)
    got, _ = run_runtime(load_actor(write_actor(policy, tmp_path / "actor", fmt)), obs, starts)
    np.testing.assert_allclose(got, logits, **TOLERANCE)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("activation_fn", [th.nn.Tanh, th.nn.ReLU])
def test_hidden_layers_before_the_heads_export_in_every_format(fmt, activation_fn, tmp_path):
    th.manual_seed(0)
    space = observation_space("box")
    policy = LstmPolicy(
        space,
        action_space("box"),
        lambda _: 0.0,
        lstm_hidden_size=16,
        net_arch=dict(pi=[12, 8], vf=[10]),
        activation_fn=activation_fn,
    )
    policy.value_net.set_statistics(th.tensor(2.0), th.tensor(13.0), th.tensor(1.0))
    assert_exported_actor_matches(policy, fmt, tmp_path, steps=50, n=3)


def test_an_activation_numpy_lacks_exports_as_a_graph_and_acts_with_torch(tmp_path):
    env = gym.make("IMaze-9-v0")
    policy = LstmPolicy(
        env.observation_space, env.action_space, lambda _: 0.0, net_arch=[8], activation_fn=th.nn.ELU
    )
    why = numpy_supports(policy)
    assert why is not None and "ELU" in why and "torchscript" in why
    with pytest.raises(ValueError, match="ELU"):
        write_actor(policy, tmp_path / "actor", "numpy")
    assert isinstance(make_runtime("auto", policy, 0), TorchActor)
    obs, starts = random_trajectory(env.observation_space, steps=20, n=2)
    got, _ = run_runtime(load_actor(write_actor(policy, tmp_path / "actor", "torchscript")), obs, starts)
    np.testing.assert_allclose(got, reference(policy, obs, starts)[0], **TOLERANCE)


def test_a_numpy_file_of_format_version_1_still_runs(tmp_path):
    """Version 1 files (before net_arch) carry no head layers in their metadata."""
    policy = policy_for("box", "discrete")
    path = write_actor(policy, tmp_path / "actor", "numpy")
    with np.load(path) as archive:
        arrays = {name: archive[name] for name in archive.files}
    meta = json.loads(str(arrays.pop("meta")))
    del meta["head_layers"], meta["activation"]
    meta["format"]["version"] = 1
    old = NumpyActor.from_arrays(meta, arrays)
    obs, starts = random_trajectory(policy.observation_space, steps=20, n=2)
    np.testing.assert_allclose(
        run_runtime(old, obs, starts)[0], reference(policy, obs, starts)[0], **TOLERANCE
    )
    meta["format"]["version"] = 99
    with pytest.raises(ValueError, match="not an exported sb3-ald actor"):
        NumpyActor.from_arrays(meta, arrays)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("act", ["discrete", "box"])
def test_step_follows_predicts_conventions(fmt, act, tmp_path):
    """One observation gives one action (0-d for Discrete), Box actions are clipped, channel-last
    images are transposed, and the state comes back as predict's."""
    policy = policy_for("image", act)
    actor = load_actor(write_actor(policy, tmp_path / "actor", fmt), seed=0)
    env_space = observation_space("image")  # channel-last, as the env gives it
    env_space.seed(1)
    state, policy_state, start = None, None, np.array([True])
    for t in range(30):
        obs = env_space.sample()
        action, state = actor.step(obs, state, start, deterministic=True)
        expected, policy_state = policy.predict(obs, policy_state, start, deterministic=True)
        assert action.shape == expected.shape
        np.testing.assert_allclose(action, expected, **TOLERANCE)
        np.testing.assert_allclose(state[0], policy_state[0], **TOLERANCE)
        start = np.array([t % 10 == 9])
    batch = np.stack([env_space.sample() for _ in range(4)])
    actions, (h, c) = actor.step(batch)
    assert len(actions) == 4 and h.shape == c.shape == (1, 4, 16)
    if act == "box":
        assert np.all(np.abs(actions) <= 1.0)


def test_sampling_follows_the_distributions():
    policy = policy_for("box", "discrete")
    actor = NumpyActor.from_arrays(*_meta_and_arrays(policy), seed=0)
    params = np.log(np.array([[0.7, 0.2, 0.1]], np.float32)).repeat(20_000, axis=0)
    frequencies = np.bincount(actor.sample(params), minlength=3) / len(params)
    np.testing.assert_allclose(frequencies, [0.7, 0.2, 0.1], atol=0.015)
    gaussian = NumpyActor.from_arrays(*_meta_and_arrays(policy_for("box", "box")), seed=0)
    draws = gaussian.sample(np.array([[0.5, -1.0, np.log(0.3), 0.0]], np.float32).repeat(20_000, axis=0))
    np.testing.assert_allclose(draws.mean(axis=0), [0.5, -1.0], atol=0.03)
    np.testing.assert_allclose(draws.std(axis=0), [0.3, 1.0], atol=0.03)


def _meta_and_arrays(policy):
    from sb3_ald.export import actor_metadata, numpy_arrays

    return actor_metadata(policy), numpy_arrays(policy)


def test_only_lstm_actors_export_and_the_asymmetric_one_without_its_critic(tmp_path):
    env = gym.make("IMaze-9-v0")
    gtrxl = GTrXLPolicy(env.observation_space, env.action_space, lambda _: 0.0, d_model=32, n_layers=1)
    with pytest.raises(ValueError, match="only an LSTM actor"):
        write_actor(gtrxl, tmp_path / "actor", "numpy")
    asymmetric = AsymmetricPolicy(env.observation_space, env.action_space, lambda _: 0.0)
    actor = load_actor(write_actor(asymmetric, tmp_path / "actor", "numpy"))
    assert not actor.has_value
    with pytest.raises(ValueError, match="without its value head"):
        actor.values(env.observation_space.sample()[None], actor.initial_state(1))
    with pytest.raises(ValueError, match="fmt must be one of"):
        write_actor(asymmetric, tmp_path / "actor", "tflite")


# ---------------------------------------------------------------------- the command, and numpy alone
@pytest.fixture(scope="module")
def saved_ald(tmp_path_factory):
    model = ALD(
        "LstmPolicy",
        DummyVecEnv([lambda: gym.make("IMaze-9-v0")] * 2),
        learner_policy_kwargs=dict(d_model=32, n_layers=1, n_heads=2, head_dim=16, mem_len=16),
        n_steps=8,
        batch_size=2,
        n_distill_workers=1,
        seed=0,
    )
    model.learn(64)
    path = tmp_path_factory.mktemp("model") / "ald.zip"
    model.save(path)
    model.close()
    return path


BLOCKED_TORCH = """
import json, sys
import numpy as np
sys.modules["torch"] = None  # any import of torch now fails
from sb3_ald.runtime import NumpyActor
actor = NumpyActor(sys.argv[1])
obs = np.load(sys.argv[2])
state, start, actions = None, np.array([True]), []
for o in obs:
    action, state = actor.step(o, state, start, deterministic=True)
    actions.append(int(action))
    start = np.array([False])
heavy = sorted(
    m for m, module in sys.modules.items()
    if module is not None and m.split(".")[0] in ("torch", "stable_baselines3", "sb3_contrib")
)
print(json.dumps({"actions": actions, "heavy": heavy}))
"""


def test_the_export_command_writes_an_actor_that_runs_without_torch(saved_ald, tmp_path):
    out = tmp_path / "actor"
    done = subprocess.run(
        [sys.executable, "-m", "sb3_ald.export", str(saved_ald), str(out), "--format", "numpy"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "actor.npz" in done.stdout
    env = gym.make("IMaze-9-v0")
    env.observation_space.seed(0)
    obs = np.stack([env.observation_space.sample() for _ in range(50)])
    np.save(tmp_path / "obs.npy", obs)
    ran = subprocess.run(
        [sys.executable, "-c", BLOCKED_TORCH, str(tmp_path / "actor.npz"), str(tmp_path / "obs.npy")],
        capture_output=True,
        text=True,
        check=True,
    )
    result = json.loads(ran.stdout)
    assert result["heavy"] == []
    model = ALD.load(saved_ald, device="cpu")
    state, start, expected = None, np.array([True]), []
    for o in obs:
        action, state = model.predict(o, state, start, deterministic=True)
        expected.append(int(action))
        start = np.array([False])
    assert result["actions"] == expected


def test_the_export_command_checks_a_latency_budget(saved_ald, tmp_path, capsys):
    assert main([str(saved_ald), str(tmp_path / "a"), "--check-latency", "1e9"]) == 0
    assert "p99" in capsys.readouterr().out
    assert main([str(saved_ald), str(tmp_path / "b"), "--check-latency", "0.001"]) == 1
    assert "over the budget" in capsys.readouterr().err
    policy = load_policy(saved_ald)
    assert isinstance(policy, LstmPolicy)


def test_latency_is_measured_in_microseconds():
    actor = make_runtime("numpy", policy_for("box", "discrete"), seed=0)
    measured = latency_us(actor, example_observation(actor.policy.observation_space), n_steps=50, warmup=5)
    assert 0 < measured["p50_us"] <= measured["p99_us"]


# ---------------------------------------------------------------------- VecNormalize's statistics
@pytest.fixture(scope="module")
def normalised_model():
    """A VMPO LSTM actor behind VecNormalize on CartPole, and the VecNormalize, whose statistics come
    from 200 random steps: far from mean 0 and variance 1, so an actor that skips them acts otherwise."""
    env = VecNormalize(
        make_vec_env("CartPole-v1", n_envs=2, seed=0, vec_env_cls=DummyVecEnv), norm_reward=False
    )
    model = VMPO(
        "LstmPolicy", env, n_steps=8, seed=0, async_learner=False, policy_kwargs=dict(lstm_hidden_size=16)
    )
    with th.no_grad():
        for parameter in model.policy.parameters():  # larger than the init, so actions follow the obs
            parameter.mul_(3.0)
    env.action_space.seed(0)
    env.reset()
    for _ in range(200):
        env.step(np.array([env.action_space.sample() for _ in range(env.num_envs)]))
    yield model, env
    model.close()


def cartpole_trajectory(steps: int = 80, n: int = 2, seed: int = 1) -> list[tuple[np.ndarray, np.ndarray]]:
    """(raw observations [n, 4], episode starts [n]) of CartPole under random actions, step by step."""
    env = make_vec_env("CartPole-v1", n_envs=n, seed=seed, vec_env_cls=DummyVecEnv)
    env.action_space.seed(seed)
    obs, starts, trajectory = env.reset(), np.ones(n, bool), []
    for _ in range(steps):
        trajectory.append((obs, starts))
        obs, _, starts, _ = env.step(np.array([env.action_space.sample() for _ in range(n)]))
    return trajectory


def greedy_actions(act, trajectory) -> np.ndarray:
    """The actions of `act(obs, state, episode_start)`, with predict's signature, along the trajectory."""
    state, actions = None, []
    for obs, starts in trajectory:
        action, state = act(obs, state, starts)
        actions.append(action)
    return np.array(actions)


def trained_actions(model, env: VecNormalize, trajectory) -> np.ndarray:
    """What the model does in training: predict on VecNormalize's observations."""
    return greedy_actions(
        lambda o, s, e: model.predict(env.normalize_obs(o), s, e, deterministic=True), trajectory
    )


def deployed_actions(path, trajectory) -> np.ndarray:
    actor = load_actor(path)
    return greedy_actions(lambda o, s, e: actor.step(o, s, e, deterministic=True), trajectory)


@pytest.mark.parametrize("fmt", FORMATS)
def test_an_actor_trained_on_normalised_observations_acts_on_raw_ones_as_in_training(
    fmt, normalised_model, tmp_path
):
    model, env = normalised_model
    trajectory = cartpole_trajectory()
    expected = trained_actions(model, env, trajectory)
    path = write_actor(model.policy, tmp_path / "actor", fmt, vec_normalize=env)
    np.testing.assert_array_equal(deployed_actions(path, trajectory), expected)
    on_raw = greedy_actions(lambda o, s, e: model.predict(o, s, e, deterministic=True), trajectory)
    assert np.mean(on_raw != expected) > 0.1  # the statistics matter here


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_dict_observation_is_normalised_in_the_keys_vecnormalize_normalised(fmt, tmp_path):
    env = VecNormalize(
        DummyVecEnv([lambda: FilterObservation(gym.make(SPACES_ID, obs="dict"), ["cue", "vec"])]),
        norm_obs_keys=["vec"],
        clip_obs=3.0,  # some of the normalised values are clipped
    )
    env.obs_rms["vec"].update(np.random.default_rng(0).normal([2.0, -1.0, 0.0], [0.5, 2.0, 0.1], (500, 3)))
    th.manual_seed(0)
    policy = LstmPolicy(env.observation_space, spaces.Discrete(3), lambda _: 0.0)
    obs, starts = random_trajectory(policy.observation_space, steps=30, n=2)
    logits, values = reference(policy, env.normalize_obs(obs), starts)
    actor = load_actor(write_actor(policy, tmp_path / "actor", fmt, vec_normalize=env))
    got_logits, got_values = run_runtime(actor, obs, starts)
    np.testing.assert_allclose(got_logits, logits, **TOLERANCE)
    np.testing.assert_allclose(got_values, values, **TOLERANCE)


def test_the_model_says_whether_it_trained_on_normalised_observations(tmp_path):
    register_envs("CartPoleNoVel-v1")
    normalised = ALD.from_preset("cpu", "CartPoleNoVel-v1", n_envs=1, async_learner=False)
    raw = VMPO("LstmPolicy", DummyVecEnv([lambda: gym.make("CartPole-v1")]), async_learner=False)
    for model, expected in ((normalised, True), (raw, False)):
        assert model.normalized_obs is expected
        model.save(tmp_path / "model.zip")
        model.close()
        assert type(model).load(tmp_path / "model.zip", device="cpu").normalized_obs is expected


def test_the_export_command_refuses_a_normalised_model_without_its_statistics_and_names_the_file(
    normalised_model, saved_ald, tmp_path, capsys
):
    model, env = normalised_model
    model.save(tmp_path / "model.zip")
    with pytest.raises(SystemExit):
        main([str(tmp_path / "model.zip"), str(tmp_path / "actor")])
    assert f"--vecnormalize {tmp_path / 'model' / 'vecnormalize.pkl'}" in capsys.readouterr().err
    stats = tmp_path / "stats.pkl"
    env.save(str(stats))
    assert main([str(tmp_path / "model.zip"), str(tmp_path / "actor"), "--vecnormalize", str(stats)]) == 0
    assert "stats.pkl" in capsys.readouterr().out
    trajectory = cartpole_trajectory()
    np.testing.assert_array_equal(
        deployed_actions(tmp_path / "actor.npz", trajectory), trained_actions(model, env, trajectory)
    )
    with pytest.raises(SystemExit):  # a model trained on raw observations must not see normalised ones
        main([str(saved_ald), str(tmp_path / "ald"), "--vecnormalize", str(stats)])
    assert "trained on raw observations" in capsys.readouterr().err
    model.save(tmp_path / "old.zip", exclude=["normalized_obs"])  # as models saved before it was recorded
    with pytest.warns(UserWarning, match="does not say whether"):
        assert main([str(tmp_path / "old.zip"), str(tmp_path / "old")]) == 0


def test_the_export_command_finds_rl_zoo3s_statistics_beside_the_model(normalised_model, tmp_path, capsys):
    """rl-zoo3 saves logs/<algo>/<env>_<n>/<env>.zip (and best_model.zip), and beside them <env>/ with the
    run's config.yml and vecnormalize.pkl. Models saved before ALD and VMPO recorded ``normalized_obs``
    leave the decision to the config."""
    model, env = normalised_model
    run = tmp_path / "logs" / "vmpo" / "CartPole-v1_1"
    params = run / "CartPole-v1"
    params.mkdir(parents=True)
    config = OrderedDict(n_envs=2, normalize="dict(norm_obs=True, norm_reward=False)", policy="LstmPolicy")
    (params / "config.yml").write_text(yaml.dump(config))  # as rl-zoo3 writes it
    models = [run / "CartPole-v1.zip", run / "best_model.zip"]
    for path in models:
        model.save(path, exclude=["normalized_obs"])
        with pytest.raises(SystemExit):
            main([str(path), str(tmp_path / "actor")])
        assert f"--vecnormalize {params / 'vecnormalize.pkl'}" in capsys.readouterr().err
    env.save(str(params / "vecnormalize.pkl"))
    trajectory = cartpole_trajectory()
    expected = trained_actions(model, env, trajectory)
    for path in models:
        assert main([str(path), str(tmp_path / path.stem)]) == 0
        assert str(params / "vecnormalize.pkl") in capsys.readouterr().out
        np.testing.assert_array_equal(deployed_actions(tmp_path / f"{path.stem}.npz", trajectory), expected)
    obs = np.concatenate([o for o, _ in cartpole_trajectory(steps=40, n=1)])  # one env's, as one episode
    np.save(tmp_path / "obs.npy", obs)
    ran = subprocess.run(  # and the numpy runtime normalises them without torch
        [sys.executable, "-c", BLOCKED_TORCH, str(tmp_path / "best_model.npz"), str(tmp_path / "obs.npy")],
        capture_output=True,
        text=True,
        check=True,
    )
    one_episode = [(o[None], np.array([t == 0])) for t, o in enumerate(obs)]
    assert json.loads(ran.stdout)["actions"] == trained_actions(model, env, one_episode).ravel().tolist()


# ---------------------------------------------------------------------- the seam in the actors
def test_actors_act_with_numpy_where_it_can_and_torch_otherwise():
    env = gym.make("IMaze-9-v0")
    lstm = LstmPolicy(env.observation_space, env.action_space, lambda _: 0.0)
    assert isinstance(make_runtime("auto", lstm, 0), NumpyMirror)
    assert isinstance(make_runtime("torch", lstm, 0), TorchActor)
    asymmetric = AsymmetricPolicy(env.observation_space, env.action_space, lambda _: 0.0)
    assert isinstance(make_runtime("auto", asymmetric, 0), TorchActor)  # its values need the critic
    layered = LstmPolicy(env.observation_space, env.action_space, lambda _: 0.0, net_arch=[16])
    assert isinstance(make_runtime("auto", layered, 0), NumpyMirror)
    with pytest.raises(ValueError, match="actor_runtime must be one of"):
        make_runtime("jax", lstm, 0)


@pytest.mark.parametrize("kwargs", [{}, {"net_arch": [16, 8], "activation_fn": th.nn.ReLU}])
def test_a_numpy_actor_follows_the_parameters_it_is_sent(kwargs):
    env = gym.make("IMaze-9-v0")
    spec = ActorSpec(gym.spec("IMaze-9-v0"), LstmPolicy, kwargs, env.observation_space, env.action_space, 8)
    actor = ActorLoop(spec, actor_id=0, seed=0)
    assert isinstance(actor.runtime, NumpyMirror)
    other = LstmPolicy(env.observation_space, env.action_space, lambda _: 0.0, **kwargs)
    actor.load(other.state_dict(), version=1)
    obs, starts = random_trajectory(env.observation_space, steps=20, n=1)
    np.testing.assert_allclose(
        run_runtime(actor.runtime, obs, starts)[0], reference(other, obs, starts)[0], **TOLERANCE
    )


class CountingRuntime(TorchActor):
    """A user's runtime: the torch one, counting its steps."""

    steps = 0

    def forward(self, obs, state, episode_start=None):
        CountingRuntime.steps += 1
        return super().forward(obs, state, episode_start)


def test_a_users_runtime_plugs_in_through_the_spec():
    env = gym.make(SPACES_ID, obs="box", act="box")
    spec = ActorSpec(env.spec, LstmPolicy, {}, env.observation_space, env.action_space, 8, CountingRuntime)
    actor = ActorLoop(spec, actor_id=0, seed=0)
    before = CountingRuntime.steps
    trajectory = actor.rollout()
    assert CountingRuntime.steps - before == 8 and trajectory.n_steps == 8


def test_the_latency_budget_refuses_a_slow_actor_with_the_measured_figure():
    env = DummyVecEnv([lambda: gym.make("IMaze-9-v0")])
    with pytest.raises(ValueError, match=r"actor_latency_budget_us=0.001: .* us per step at p99"):
        ALD("LstmPolicy", env, actor_latency_budget_us=0.001)
    with pytest.raises(ValueError, match="actor_latency_budget_us must be > 0"):
        ALD("LstmPolicy", env, actor_latency_budget_us=-1.0)
    with pytest.raises(ValueError, match="actor_runtime='numpy' cannot run GTrXLPolicy"):
        VMPO("GTrXLPolicy", env, actor_runtime="numpy")
    model = ALD("LstmPolicy", env, actor_latency_budget_us=1e9)
    assert model.actor_latency["p99_us"] > 0
    model.close()
