# VMPO-LSTM: the LSTM baseline (python -m sb3_ald.train --algo vmpo).
# PAPER preset: appendix A of the paper. N_A = n_envs = 30 actors, batch 64 trajectories, T_U = n_steps = 20,
# Adam lr 1e-4, gamma 0.99, K_L = target_update_interval 10; LSTM 32 (I-Maze) / 128 (Meta-Fetch);
# GTrXL d 256, 8 heads x 32, memory 64, 2 layers (I-Maze 9) / 4 (I-Maze 15, Meta-Fetch).
# It needs far more than two CPU cores; vmpo_cpu.yml is the preset that trains on two cores in minutes.
# actors: processes runs each of the N_A actors in its own process at batch 1, as in the paper.

IMaze-9-v0:
  policy: LstmPolicy
  n_envs: 30
  actors: processes
  n_timesteps: !!float 1e7
  n_steps: 20
  batch_size: 64
  learning_rate: !!float 1e-4
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 32}

IMaze-15-v0:
  policy: LstmPolicy
  n_envs: 30
  actors: processes
  n_timesteps: !!float 1e7
  n_steps: 20
  batch_size: 64
  learning_rate: !!float 1e-4
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 32}

MetaFetch-3-v0:
  policy: LstmPolicy
  n_envs: 30
  actors: processes
  n_timesteps: !!float 1e7
  n_steps: 20
  batch_size: 64
  learning_rate: !!float 1e-4
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 128}

MetaFetch-4-v0:
  policy: LstmPolicy
  n_envs: 30
  actors: processes
  n_timesteps: !!float 1e7
  n_steps: 20
  batch_size: 64
  learning_rate: !!float 1e-4
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 128}

# rl-zoo3's CartPoleNoVel-v1 (CartPole without velocities; import rl_zoo3.import_envs), at rl-zoo3's
# RecurrentPPO budget, 100k env steps: observations normalised (VecNormalize, as rl-zoo3's tuned
# ppo_lstm entry), gamma 0.98, one rollout of 8 envs per batch with 10 gradient steps on it, TD(lambda 0.8)
# targets, the duals at lr 1e-2 (experiments/results/external/CartPoleNoVel-v1.md).
CartPoleNoVel-v1:
  policy: LstmPolicy
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_envs: 8
  n_timesteps: !!float 1e5
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: !!float 1e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.8
  gamma: 0.98
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}

# rl-zoo3's PendulumNoVel-v1 (Pendulum without its angular velocity; continuous actions), observations
# normalised and rl-zoo3's RecurrentPPO gamma 0.9. The best of what was tried at 100k env steps (issue 13;
# experiments/results/external/PendulumNoVel-v1_diagnosis.jsonl): credit over longer stretches (T_U 40,
# V-trace lambda 0.95), a hidden ReLU layer of 64 before each head, gradients clipped at 0.5 and tight trust
# regions on the Gaussian's mean and std. The Gaussian's noise held for 4 env steps (noise_hold; RecurrentPPO's
# entry resamples gSDE every 4): seeds 0-9 -606 (worst -844) against -847 (worst -1,179), ahead in every seed
# (issue 33, 2026-12-25; experiments/results/probes/held_noise.jsonl). Still far from RecurrentPPO there.
PendulumNoVel-v1:
  policy: LstmPolicy
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_envs: 8
  n_timesteps: !!float 1e5
  n_steps: 40
  batch_size: 8
  n_epochs: 10
  learning_rate: !!float 1e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.95
  gamma: 0.9
  target_update_interval: 10
  max_grad_norm: 0.5
  eps_alpha_mean: !!float 1e-3
  eps_alpha_cov: !!float 1e-6
  noise_hold: 4
  policy_kwargs: {lstm_hidden_size: 64, net_arch: {pi: [64], vf: [64]}, activation_fn: ReLU}

# MiniGrid-MemoryS7-v0 (sb3-ald[benchmarks]): the default entry on MiniGrid's image alone (ImgObsWrapper;
# its observation is a dict with a text mission). Not tuned yet (issue 13).
MiniGrid-MemoryS7-v0:
  policy: LstmPolicy
  env_wrapper: minigrid.wrappers.ImgObsWrapper
  n_envs: 8
  n_timesteps: !!float 5e5
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: !!float 1e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}

# popgym's RepeatPreviousEasy (sb3-ald[benchmarks]; popgym registers its ids when imported): the default
# entry's settings, not tuned: 0.37 in 3 seeds at 100k env steps, where ALD with the same settings and its
# transformer learner scores 1.00 (experiments/results/external/external.md).
popgym-RepeatPreviousEasy-v0:
  policy: LstmPolicy
  n_envs: 8
  n_timesteps: !!float 1e5
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: !!float 1e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}

# popgym's cart-pole memory tasks (sb3-ald[benchmarks]): the pole's position only, with noise, and its
# velocities only (popgym spells that id VelocityOnlyCartpole; sb3-ald registers the CartPole spelling
# as the same env). The default entry's settings, not tuned (experiments/results/external/external.md).
popgym-NoisyPositionOnlyCartPoleEasy-v0:
  policy: LstmPolicy
  n_envs: 8
  n_timesteps: !!float 1e5
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: !!float 1e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}

popgym-VelocityOnlyCartPoleEasy-v0: &velocity_only_cartpole
  policy: LstmPolicy
  n_envs: 8
  n_timesteps: !!float 1e5
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: !!float 1e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}
popgym-VelocityOnlyCartpoleEasy-v0: *velocity_only_cartpole

# Any other env (rl-zoo3 falls back to this entry): small-budget settings, not tuned per env. 8 envs,
# T_U 20, batches of one rollout (8 trajectories), 10 gradient steps on each (n_epochs), lr 1e-3 and the
# duals at 1e-2 (so the temperature follows the advantages within a few thousand updates), TD(lambda 0.8)
# targets, LSTM 64. Envs with unscaled vector observations want `normalize` too (see CartPoleNoVel-v1).
default:
  policy: LstmPolicy
  n_envs: 8
  n_timesteps: !!float 1e5
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: !!float 1e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}
