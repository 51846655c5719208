# The GTrXL baseline with PPO (CPU preset): ALD's learner alone, its model ald_cpu.yml's learner.
# Each entry has the settings of the V-MPO file's entry for the env (envs, rollout, lambda, gamma, models,
# rates) and PPO's own: learner_objective ppo, 10 passes over each batch in 2 minibatches of trajectories
# (Pendulum: 4, over rollouts of 128 steps), clip 0.2, gradient norm 0.5. These are first picks from
# single-seed probes (2026-12-21), not yet a study. from_preset(..., learner_objective="ppo") and
# python -m sb3_ald.train -conf this file read them.

# CartPoleNoVel-v1: ALD's learner, its input convolution included (input_conv 4; issue 33, 2026-12-24). Probed
# first on seeds 0-2: 406 / 493 / 180 against 176 / 175 / 121 without (experiments/results/probes/input_conv.jsonl);
# 5 seeds 362 (worst 180) against 174 (experiments/results/external/).
CartPoleNoVel-v1:
  policy: GTrXLPolicy
  normalize: '{''norm_obs'': True, ''norm_reward'': False}'
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.0005
  vtrace_lambda: 0.8
  gamma: 0.98
  target_update_interval: 10
  policy_kwargs: {d_model: 128, n_layers: 1, n_heads: 4, head_dim: 32, mem_len: 32, input_conv: 4}
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5

PendulumNoVel-v1:
  policy: GTrXLPolicy
  normalize: '{''norm_obs'': True, ''norm_reward'': False}'
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 128
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.0005
  vtrace_lambda: 0.95
  gamma: 0.9
  target_update_interval: 10
  max_grad_norm: 0.5
  policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  learner_objective: ppo
  n_minibatches: 4
  clip_range: 0.2

popgym-RepeatPreviousEasy-v0:
  policy: GTrXLPolicy
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.001
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5

# popgym's cart-pole memory tasks (sb3-ald[benchmarks]): the pole's position only, with noise, and its
# velocities only (popgym spells that id VelocityOnlyCartpole; sb3-ald registers the CartPole spelling
# as the same env). The default entry's settings, not tuned (experiments/results/external/external.md); on
# the noisy-position task ALD's learner there (one layer, input_conv 16; issue 33, 2026-12-24).
popgym-NoisyPositionOnlyCartPoleEasy-v0:
  policy: GTrXLPolicy
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.001
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {d_model: 64, n_layers: 1, n_heads: 4, head_dim: 16, mem_len: 32, input_conv: 16}
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5

popgym-VelocityOnlyCartPoleEasy-v0: &velocity_only_cartpole
  policy: GTrXLPolicy
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.001
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5
popgym-VelocityOnlyCartpoleEasy-v0: *velocity_only_cartpole

# MiniGrid-MemoryS7-v0 (sb3-ald[benchmarks]): ALD's learner there on MiniGrid's image alone (ImgObsWrapper;
# its observation is a dict with a text mission). Not tuned.
MiniGrid-MemoryS7-v0:
  policy: GTrXLPolicy
  env_wrapper: minigrid.wrappers.ImgObsWrapper
  n_envs: 8
  n_timesteps: 500000.0
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.001
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5

default:
  policy: GTrXLPolicy
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.001
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5
