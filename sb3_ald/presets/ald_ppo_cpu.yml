# ALD with PPO as the learner's objective (CPU preset; ald_cpu.yml is V-MPO's).
# Each entry has the settings of the V-MPO file's entry for the env (envs, rollout, lambda, gamma, models,
# rates) and PPO's own: learner_objective ppo, 10 passes over each batch in 2 minibatches of trajectories
# (Pendulum: 4, over rollouts of 128 steps), clip 0.2, gradient norm 0.5. These are first picks from
# single-seed probes (2026-12-21), not yet a study. from_preset(..., learner_objective="ppo") and
# python -m sb3_ald.train -conf this file read them.


# CartPoleNoVel-v1: the V-MPO entry's learner, its input convolution included (input_conv 4, 2026-12-24).
CartPoleNoVel-v1:
  policy: LstmPolicy
  normalize: '{''norm_obs'': True, ''norm_reward'': False}'
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.0005
  distill_learning_rate: 0.001
  vtrace_lambda: 0.8
  gamma: 0.98
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 128, n_layers: 1, n_heads: 4, head_dim: 32, mem_len: 32, input_conv: 4}
  n_distill_workers: 1
  target_dprl: 10.0
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5

# PendulumNoVel-v1: the actor distilled at twice the V-MPO entry's rate with four times its actor steps per
# learner step (2e-3 and 40, against 1e-3 and 10), from a replay of the last 80 trajectories (10 batches) instead of 400: the
# learner learns from its actor's actions, and with 1e-3 at 10 the actor trailed so far that the learner did not
# learn either (-1,211, learner -1,288, seed 0; 3 seeds -1,131); 400 trajectories of 128 steps span half the
# run, so their targets were old. 5 seeds -480 / -527 / -371 / -271 / -640 (mean -458; V-MPO's entry -779 then, -351 with 2e-3 at 20 from the same replay), where
# 2e-3 at 20 with the full replay scored -660 / -604 / -423 / -1,177 / -318 (experiments/results/external/,
# probes in experiments/results/probes/README.md, pendulum.jsonl).
PendulumNoVel-v1:
  policy: LstmPolicy
  normalize: '{''norm_obs'': True, ''norm_reward'': False}'
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 128
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.0005
  distill_learning_rate: 0.002
  vtrace_lambda: 0.95
  gamma: 0.9
  target_update_interval: 10
  max_grad_norm: 0.5
  policy_kwargs:
    lstm_hidden_size: 64
    net_arch:
      pi: [64]
      vf: [64]
    activation_fn: ReLU
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  learner_kl_coef: 0.0
  n_distill_workers: 1
  target_dprl: 40.0
  replay_size: 80
  learner_objective: ppo
  n_minibatches: 4
  clip_range: 0.2

popgym-RepeatPreviousEasy-v0:
  policy: LstmPolicy
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.001
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  n_distill_workers: 1
  target_dprl: 10.0
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5

# popgym's cart-pole memory tasks (sb3-ald[benchmarks]): the pole's position only, with noise, and its
# velocities only (popgym spells that id VelocityOnlyCartpole; sb3-ald registers the CartPole spelling
# as the same env). The default entry's settings, not tuned (experiments/results/external/external.md); on
# the noisy-position task the V-MPO entry's learner and distillation (one layer, input_conv 16; the actor
# distilled at 2e-3 with 20 actor steps per learner step, in a process; issue 33, 2026-12-24): 0.23 over 5
# seeds, where the default's settings scored 0.25 and V-MPO with these 0.42.
popgym-NoisyPositionOnlyCartPoleEasy-v0:
  policy: LstmPolicy
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.001
  distill_learning_rate: 0.002
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 1, n_heads: 4, head_dim: 16, mem_len: 32, input_conv: 16}
  n_distill_workers: 1
  distill_in: process
  target_dprl: 20.0
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5

popgym-VelocityOnlyCartPoleEasy-v0: &velocity_only_cartpole
  policy: LstmPolicy
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.001
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  n_distill_workers: 1
  target_dprl: 10.0
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5
popgym-VelocityOnlyCartpoleEasy-v0: *velocity_only_cartpole

# MiniGrid-MemoryS7-v0 (sb3-ald[benchmarks]): the V-MPO entry's settings on MiniGrid's image alone
# (ImgObsWrapper; its observation is a dict with a text mission), with PPO's own. Not tuned.
MiniGrid-MemoryS7-v0:
  policy: LstmPolicy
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
  policy_kwargs: {lstm_hidden_size: 64}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  n_distill_workers: 1
  target_dprl: 10.0
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5

default:
  policy: LstmPolicy
  n_envs: 8
  n_timesteps: 100000.0
  n_steps: 20
  batch_size: 8
  n_epochs: 10
  learning_rate: 0.001
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  n_distill_workers: 1
  target_dprl: 10.0
  learner_objective: ppo
  n_minibatches: 2
  clip_range: 0.2
  max_grad_norm: 0.5
