"""The recurrent-policy contract of LstmPolicy, GTrXLPolicy and AsymmetricPolicy."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import sb3_ald  # noqa: F401
from sb3_ald.distributions import Categorical
from sb3_ald.gtrxl import GTrXLMemory
from sb3_ald.policies import (
    POLICY_ALIASES,
    AsymmetricPolicy,
    GTrXLPolicy,
    LstmPolicy,
)

SMALL_GTRXL = dict(d_model=32, n_layers=2, n_heads=4, head_dim=8, mem_len=16)
HEAD_LAYERS = {"net_arch": dict(pi=[16], vf=[8, 8])}
POLICIES = {
    "lstm": (LstmPolicy, {}),
    "gtrxl": (GTrXLPolicy, SMALL_GTRXL),
    "asymmetric": (AsymmetricPolicy, {"critic_kwargs": SMALL_GTRXL}),
    # the same invariants with hidden layers before the heads (net_arch)
    "lstm-net_arch": (LstmPolicy, HEAD_LAYERS),
    "gtrxl-net_arch": (GTrXLPolicy, {**SMALL_GTRXL, **HEAD_LAYERS}),
    "asymmetric-net_arch": (AsymmetricPolicy, {"critic_kwargs": SMALL_GTRXL, **HEAD_LAYERS}),
    # a memory shorter than the test's sequences: acting equals the sequence pass through the window only
    "gtrxl-sliding_window": (GTrXLPolicy, {**SMALL_GTRXL, "mem_len": 4, "sliding_window": True}),
    "gtrxl-input_conv": (GTrXLPolicy, {**SMALL_GTRXL, "mem_len": 4, "sliding_window": True, "input_conv": 3}),
}


def make(name: str, env_id: str = "IMaze-9-v0", seed: int = 0):
    th.manual_seed(seed)
    env = gym.make(env_id)
    cls, kwargs = POLICIES[name]
    return cls(env.observation_space, env.action_space, lambda _: 1e-3, **kwargs), env


def random_batch(policy, t: int = 12, b: int = 3, seed: int = 0, dense: bool = False):
    """Random observations with episode starts: two (fused LSTM stretches) or at most steps (dense)."""
    gen = th.Generator().manual_seed(seed)
    obs = th.rand(t, b, *policy.observation_space.shape, generator=gen)
    starts = th.zeros(t, b)
    starts[0] = 1
    starts[5, 1] = starts[9, 2] = 1
    if dense:
        starts[1::2, 0] = starts[2::4, 2] = 1
    return obs, starts


@pytest.mark.parametrize("name", POLICIES)
def test_predict_single_and_batched(name):
    policy, env = make(name)
    obs, _ = env.reset(seed=0)
    action, state = policy.predict(obs)
    assert np.shape(action) == () and env.action_space.contains(int(action))
    actions, state = policy.predict(np.stack([obs] * 5), None, np.ones(5), deterministic=True)
    assert actions.shape == (5,) and actions.dtype == np.int64
    actions2, _ = policy.predict(np.stack([obs] * 5), state, np.zeros(5), deterministic=True)
    assert actions2.shape == (5,)
    with pytest.raises(ValueError, match="observation"):
        policy.predict(np.zeros((2, 4)))


@pytest.mark.parametrize("dense", [False, True])
@pytest.mark.parametrize("name", POLICIES)
def test_acting_step_by_step_equals_the_sequence_method(name, dense):
    """The lean batch-1 acting path gives the logits (so the greedy actions) of the batched path."""
    policy, _ = make(name)
    obs, starts = random_batch(policy, dense=dense)
    with th.no_grad():
        logits = policy.forward_sequence(obs, starts, policy.initial_state(3)).logits
        state, stepped = policy.initial_acting_state(3), []
        for t in range(obs.shape[0]):
            step_logits, state = policy.act(obs[t], starts[t], state)
            stepped.append(step_logits)
    th.testing.assert_close(th.stack(stepped), logits, atol=1e-5, rtol=1e-5)
    # predict (numpy, one env at a time, batch 1) chooses the same greedy actions
    for b in range(3):
        state = None
        for t in range(obs.shape[0]):
            action, state = policy.predict(
                obs[t, b].numpy(), state, starts[t, b : b + 1].numpy(), deterministic=True
            )
            assert action == logits[t, b].argmax().item()


@pytest.mark.parametrize("starts_at", ["none", "sparse", "dense"])
def test_lstm_sequence_resets_only_the_columns_that_start(starts_at):
    """From a state mid-episode, a column that does not start at the first step keeps its state, whether
    the sequence runs as fused stretches or step by step: as acting step by step from that state does."""
    policy, _ = make("lstm")
    obs, starts = random_batch(policy, dense=starts_at == "dense")
    starts[0] = th.tensor([0.0, 1.0, 0.0])
    if starts_at == "none":
        starts.zero_()
    gen = th.Generator().manual_seed(1)
    state = tuple(th.randn(1, 3, policy.lstm_hidden_size, generator=gen) for _ in range(2))
    with th.no_grad():
        out = policy.forward_sequence(obs, starts, state)
        stepped, acting = [], state
        for t in range(obs.shape[0]):
            logits, acting = policy.act(obs[t], starts[t], acting)
            stepped.append(logits)
    th.testing.assert_close(th.stack(stepped), out.logits, atol=1e-5, rtol=1e-5)
    th.testing.assert_close(out.state, acting, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("name", POLICIES)
def test_chunked_sequences_equal_one_call(name):
    policy, _ = make(name)
    obs, starts = random_batch(policy, t=12)
    with th.no_grad():
        whole = policy.forward_sequence(obs, starts, policy.initial_state(3))
        first = policy.forward_sequence(obs[:7], starts[:7], policy.initial_state(3))
        second = policy.forward_sequence(obs[7:], starts[7:], first.state)
    th.testing.assert_close(th.cat([first.logits, second.logits]), whole.logits, atol=1e-5, rtol=1e-5)
    th.testing.assert_close(th.cat([first.values, second.values]), whole.values, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("name", POLICIES)
def test_episode_start_cuts_off_the_past(name):
    policy, _ = make(name)
    obs, starts = random_batch(policy)
    other = obs.clone()
    other[:5, 1] = th.rand(5, *policy.observation_space.shape)  # before column 1's start at t=5
    with th.no_grad():
        a = policy.forward_sequence(obs, starts, policy.initial_state(3))
        b = policy.forward_sequence(other, starts, policy.initial_state(3))
    th.testing.assert_close(a.logits[5:, 1], b.logits[5:, 1])
    th.testing.assert_close(a.values[5:, 1], b.values[5:, 1])
    assert not th.allclose(a.logits[:5, 1], b.logits[:5, 1])


@pytest.mark.parametrize("name", POLICIES)
def test_gradients_reach_every_parameter(name):
    policy, _ = make(name)
    obs, starts = random_batch(policy)
    out = policy.forward_sequence(obs, starts, policy.initial_state(3))
    (out.logits.logsumexp(-1).sum() + out.values.pow(2).sum()).backward()
    missing = [n for n, p in policy.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert missing == []


def test_lstm_value_head_trains_the_lstm():
    """Unlike sb3-contrib's shared_lstm, the value loss reaches the LSTM (value distillation needs it)."""
    policy, _ = make("lstm")
    obs, starts = random_batch(policy)
    policy.forward_sequence(obs, starts, policy.initial_state(3)).values.sum().backward()
    assert policy.lstm.weight_hh_l0.grad.abs().sum() > 0


def test_the_papers_actor_has_no_head_layers_and_net_arch_adds_them_as_sb3s():
    """Without net_arch the state dict is the paper's actor's (so models saved before net_arch load)."""
    env = gym.make("IMaze-9-v0")
    paper = LstmPolicy(env.observation_space, env.action_space, lambda _: 1e-3)
    lstm = ["lstm.weight_ih_l0", "lstm.weight_hh_l0", "lstm.bias_ih_l0", "lstm.bias_hh_l0"]
    value = [
        "value_net.linear.weight",
        "value_net.linear.bias",
        "value_net.mu",
        "value_net.nu",
        "value_net.count",
    ]
    assert sorted(paper.state_dict()) == sorted([*lstm, "action_net.weight", "action_net.bias", *value])
    assert paper.policy_mlp is None and paper.value_mlp is None
    # a list gives each head its own layers of those widths, as in SB3 2.x
    policy = LstmPolicy(
        env.observation_space, env.action_space, lambda _: 1e-3, net_arch=[24, 16], activation_fn=th.nn.ReLU
    )
    for mlp in (policy.policy_mlp, policy.value_mlp):
        assert [type(layer) for layer in mlp] == [th.nn.Linear, th.nn.ReLU, th.nn.Linear, th.nn.ReLU]
        assert (mlp[0].in_features, mlp[0].out_features, mlp[2].out_features) == (32, 24, 16)
    assert policy.policy_mlp is not policy.value_mlp
    assert policy.action_net.in_features == 16 and policy.value_net.linear.in_features == 16
    # a dict may give one head layers and the other none
    policy = LstmPolicy(env.observation_space, env.action_space, lambda _: 1e-3, net_arch=dict(vf=[8]))
    assert policy.policy_mlp is None and policy.value_net.linear.in_features == 8
    # the hidden layers are what the heads read: changing them changes logits and values
    policy, _ = make("lstm-net_arch")
    obs, starts = random_batch(policy)
    with th.no_grad():
        before = policy.forward_sequence(obs, starts, policy.initial_state(3))
        policy.policy_mlp[0].bias.add_(1.0)
        policy.value_mlp[2].bias.add_(1.0)
        after = policy.forward_sequence(obs, starts, policy.initial_state(3))
    assert not th.allclose(before.logits, after.logits) and not th.allclose(before.values, after.values)


@pytest.mark.parametrize(
    "net_arch, match",
    [
        (dict(pi=[8], qf=[8]), "net_arch's keys must be 'pi' and 'vf'"),
        ([8, 0], "integers >= 1"),
        (dict(pi=[8.5]), "integers >= 1"),
        (64, "net_arch must be a list of widths or dict"),
    ],
)
def test_bad_net_arch_is_named(net_arch, match):
    env = gym.make("IMaze-9-v0")
    with pytest.raises(ValueError, match=match):
        LstmPolicy(env.observation_space, env.action_space, lambda _: 1e-3, net_arch=net_arch)


def test_activation_fn_may_be_named_as_a_yaml_preset_names_it():
    env = gym.make("IMaze-9-v0")
    policy = LstmPolicy(
        env.observation_space, env.action_space, lambda _: 1e-3, net_arch=[8], activation_fn="ReLU"
    )
    assert policy.activation_fn is th.nn.ReLU and type(policy.policy_mlp[1]) is th.nn.ReLU
    for bad in ("relu", "Linear2", "Linear", "GLU", "MultiheadAttention", th.nn.functional.relu):
        with pytest.raises(ValueError, match="activation_fn must be an nn"):
            LstmPolicy(
                env.observation_space, env.action_space, lambda _: 1e-3, net_arch=[8], activation_fn=bad
            )


def test_asymmetric_acts_with_the_lstm_and_values_with_the_gtrxl():
    policy, _ = make("asymmetric")
    obs, starts = random_batch(policy)
    with th.no_grad():
        before = policy.forward_sequence(obs, starts, policy.initial_state(3))
        for p in policy.critic.parameters():
            p.add_(0.1)
        after = policy.forward_sequence(obs, starts, policy.initial_state(3))
    th.testing.assert_close(before.logits, after.logits)
    assert not th.allclose(before.values, after.values)
    acting, critic = policy.split_state(policy.initial_state(3))
    assert isinstance(acting, tuple) and isinstance(critic, GTrXLMemory)
    assert isinstance(policy.join_state(acting, critic), type(policy.initial_state(3)))
    assert isinstance(policy.initial_acting_state(2), tuple)


@pytest.mark.parametrize("name", POLICIES)
def test_recurrent_state_is_not_saved_and_loads_for_any_batch(name, tmp_path):
    policy, _ = make(name)
    keys = policy.state_dict().keys()
    assert not any(k.endswith(("memory", "states", "valid", "h", "c")) for k in keys)
    policy.save(tmp_path / "policy.pth")
    loaded = type(policy).load(tmp_path / "policy.pth")
    obs, starts = random_batch(policy, b=4)
    for n in (1, 4):
        ours, theirs = None, None
        for t in range(6):
            a, ours = policy.predict(obs[t, :n].numpy(), ours, starts[t, :n].numpy(), deterministic=True)
            b, theirs = loaded.predict(obs[t, :n].numpy(), theirs, starts[t, :n].numpy(), deterministic=True)
            np.testing.assert_array_equal(a, b)
    th.testing.assert_close(loaded.value_net.mu, policy.value_net.mu)


@pytest.mark.parametrize("name", POLICIES)
def test_evaluate_policy_runs_the_recurrent_policy(name):
    policy, env = make(name)
    mean, _ = evaluate_policy(policy, Monitor(env), n_eval_episodes=2, deterministic=False)
    assert 0.0 <= mean <= 1.0


def test_categorical_sampling_follows_the_softmax():
    th.manual_seed(0)
    logits = th.tensor([[0.0, 1.0, 2.0, -1.0]]).expand(40000, 4)
    dist = Categorical(4)
    counts = th.bincount(dist.sample(logits), minlength=4).float() / 40000
    th.testing.assert_close(counts, th.softmax(logits[0], -1), atol=0.01, rtol=0)
    assert dist.sample(logits[:2], deterministic=True).tolist() == [2, 2]


def test_policy_aliases_and_metafetch_shapes():
    names = {"LstmPolicy", "GTrXLPolicy", "AsymmetricPolicy", "MlpLstmPolicy", "CnnLstmPolicy"}
    assert names <= set(POLICY_ALIASES)
    policy, env = make("gtrxl", "MetaFetch-4-v0")
    obs, _ = env.reset(seed=0)
    assert policy.features_dim == 4 * 15 * 3
    action, state = policy.predict(obs)
    assert 0 <= action < 3 and state.states.shape[2] == 1


def test_bad_arguments():
    env = gym.make("IMaze-9-v0")
    tuple_space = gym.spaces.Tuple([gym.spaces.Discrete(2), gym.spaces.Discrete(3)])
    for cls in POLICY_ALIASES.values():
        with pytest.raises(ValueError, match=r"action spaces.*Tuple"):
            cls(env.observation_space, tuple_space, lambda _: 1e-3)
        with pytest.raises(ValueError, match=r"observation spaces.*Tuple"):
            cls(tuple_space, env.action_space, lambda _: 1e-3)
    with pytest.raises(ValueError, match="lstm_hidden_size"):
        LstmPolicy(env.observation_space, env.action_space, lambda _: 1e-3, lstm_hidden_size=0)
    with pytest.raises(ValueError, match="d_model"):
        GTrXLPolicy(env.observation_space, env.action_space, lambda _: 1e-3, d_model=0)
