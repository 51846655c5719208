# ALD: LSTM actor distilled from a GTrXL learner (python -m sb3_ald.train --algo ald).
# CPU preset: what two CPU cores train in minutes (the comparison in the README comes from it, through
# experiments/reproduce.py): 32 envs, batch 32 trajectories, T_U = n_steps = 20, lr 1e-3, K_L 10;
# LSTM 32 (I-Maze) / 128 (Meta-Fetch); a small GTrXL (d 64, 2 layers, 4 heads x 16, memory 32).
# No learner-side KL to the actor (learner_kl_coef 0): at these learning rates it holds the learner back
# to its lagging actor (I-Maze 9: 0.49-0.50M env steps to 0.9 without it, 0.61-0.90M with it at 1;
# experiments/results/IMaze-9-v0/lag.md).
# No value distillation on I-Maze (distill_value_coef 0): the actor's value head is not needed to act, and
# fitting it to the learner's value slowed the policy's distillation (I-Maze 9: 0.41M env steps to 0.9
# against 0.50M at alpha_V 0.1; I-Maze 15: 0.48M against 0.53M; lag.md, value_distillation.md).
# ald.yml holds the paper's settings.

IMaze-9-v0:
  policy: LstmPolicy
  n_envs: 32
  n_timesteps: !!float 2e6
  n_steps: 20
  batch_size: 32
  learning_rate: !!float 1e-3
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 32}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  n_distill_workers: 1
  target_dprl: 2.0
  actor_update_interval: 10
  distill_value_coef: 0.0
  learner_kl_coef: 0.0

IMaze-15-v0:
  policy: LstmPolicy
  n_envs: 32
  n_timesteps: !!float 2e6
  n_steps: 20
  batch_size: 32
  learning_rate: !!float 1e-3
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 32}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  n_distill_workers: 1
  target_dprl: 2.0
  actor_update_interval: 10
  distill_value_coef: 0.0
  learner_kl_coef: 0.0

MetaFetch-3-v0:
  policy: LstmPolicy
  n_envs: 32
  n_timesteps: !!float 2e6
  n_steps: 20
  batch_size: 32
  learning_rate: !!float 1e-3
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 128}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  n_distill_workers: 1
  target_dprl: 2.0
  actor_update_interval: 10
  distill_value_coef: 0.1
  learner_kl_coef: 0.0

MetaFetch-4-v0:
  policy: LstmPolicy
  n_envs: 32
  n_timesteps: !!float 2e6
  n_steps: 20
  batch_size: 32
  learning_rate: !!float 1e-3
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 128}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  n_distill_workers: 1
  target_dprl: 2.0
  actor_update_interval: 10
  distill_value_coef: 0.1
  learner_kl_coef: 0.0

# rl-zoo3's CartPoleNoVel-v1 (CartPole without velocities; import rl_zoo3.import_envs), at rl-zoo3's
# RecurrentPPO budget, 100k env steps: observations normalised (VecNormalize, as rl-zoo3's tuned
# ppo_lstm entry), gamma 0.98, one rollout of 8 envs per batch with 10 gradient steps on it, TD(lambda 0.8)
# targets, the duals at lr 1e-2; LSTM 64 actor, DpRL 10. The learner is a one-layer GTrXL of width 128 at lr
# 5e-4 (the actor distils at 1e-3): 383 / 286 / 487 in 3 seeds, where the two-layer GTrXL of 64 at 1e-3 scored
# 351 / 298 / 371 (experiments/results/external/external.md; the sweep in CartPoleNoVel-v1_diagnosis.jsonl).
# Distill steps of 32 trajectories (the same DpRL in a quarter of the steps, each 1.5x the cost of one of 8):
# 20k env steps in 21.5 s against 32.2 s, 1.61x VMPO-LSTM's wall-clock against 2.40x, side by side; returns at
# 100k 482 / 295 / 166 against 125 / 382 / 259 with 8, the same code (experiments/results/wallclock/distill-batch).
# 5 gradient steps per batch (n_epochs), not 10: 435 / 325 / 446 / 341 / 319 in 5 seeds (worst 319, mean 373),
# where 10 scored 48 / 174 / 130 in seeds 0-2 side by side in 1.6x the time (2026-12-22;
# experiments/results/wallclock/epochs/probes.jsonl).
# The learner reads 3 steps back through its input convolution (input_conv 4; issue 33, 2026-12-24):
# 500 / 500 / 484 / 493 / 435 in the same 5 seeds (mean 483, worst 435), learner 500 / 499 / 467 / 500 / 264,
# in 56-62 s a run (experiments/results/probes/input_conv.jsonl): velocities are differences of positions.
CartPoleNoVel-v1:
  policy: LstmPolicy
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_envs: 8
  n_timesteps: !!float 1e5
  n_steps: 20
  batch_size: 8
  n_epochs: 5
  learning_rate: !!float 5e-4
  distill_learning_rate: !!float 1e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.8
  gamma: 0.98
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 128, n_layers: 1, n_heads: 4, head_dim: 32, mem_len: 32, input_conv: 4}
  n_distill_workers: 1
  distill_batch_size: 32
  target_dprl: 10.0

# rl-zoo3's PendulumNoVel-v1 (Pendulum without its angular velocity; continuous actions), observations
# normalised and rl-zoo3's RecurrentPPO gamma 0.9. The VMPO entry's settings, the best of what was tried at
# 100k env steps (issue 13; experiments/results/external/PendulumNoVel-v1_diagnosis.jsonl): T_U 40, V-trace
# lambda 0.95, a hidden ReLU layer of 64 before each of the actor's heads, gradients clipped at 0.5, tight
# trust regions on the Gaussian; the learner at lr 5e-4 and the actor distilled at 1e-3 (mean -917 in 3 seeds, at
# 1e-3 for both -961); no learner-side KL to the actor (learner_kl_coef 0), as the I-Maze and Meta-Fetch CPU
# entries: held to its lagging actor (at 1) the learner narrows its Gaussian more slowly (mean -736 without it).
# CartPoleNoVel-v1 keeps the KL: without it 60 / 255 / 276 there (mean 197 against 385). 5 gradient steps per
# batch (issue 34, 2026-12-22): mean -715 in 3 seeds against 10 steps' -736, at 1.72x VMPO-LSTM's wall-clock in
# one queue (experiments/results/wallclock/same-queue-pendulum/). The actor distilled at 2e-3 with 20 actor steps
# per learner step from a replay of the last 80 trajectories (10 batches; was 1e-3, 10 and 400, whose 16,000 env
# steps made old targets), as ALD with PPO's entry (issue 33, 2026-12-24): seeds 0-4 -253 / -254 / -285 / -504 /
# -462 (mean -351) against -661 / -621 / -862 / -798 / -953 (mean -779), in 63-67 s a run against 54 s
# (experiments/results/probes/README.md, pendulum_vmpo.jsonl). Distillation in a process of its own beside
# each update (issue 34, 2026-12-24): the same returns to the digit in 57 s a run, 1.72x VMPO-LSTM's wall-clock
# in one queue, against 62 s and 1.99x (experiments/results/wallclock/pendulum-distill-process/).
# V-MPO's KL multiplier starts at 0.1, not 1 (issue 33, 2026-12-25; the paper sweeps 0.1 to 5): seeds 0-4
# -265 / -269 / -593 / -237 / -434 (mean -360) against -398 / -607 / -680 / -473 / -413 (-514) on the same
# machine (experiments/results/probes/README.md, other-machine/); over seeds 0-9, -464. The learner's heads
# take a ReLU layer of 64 each, as the actor's (issue 33, 2026-12-25): over seeds 0-9 -360 (worst -530) against
# -464 (worst -845), ahead in 7 of 10 and in 4 of the 5 fresh seeds (experiments/results/probes/README.md).
PendulumNoVel-v1:
  policy: LstmPolicy
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_envs: 8
  n_timesteps: !!float 1e5
  n_steps: 40
  batch_size: 8
  n_epochs: 5
  learning_rate: !!float 5e-4
  distill_learning_rate: !!float 2e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.95
  gamma: 0.9
  target_update_interval: 10
  max_grad_norm: 0.5
  eps_alpha_mean: !!float 1e-3
  eps_alpha_cov: !!float 1e-6
  policy_kwargs: {lstm_hidden_size: 64, net_arch: {pi: [64], vf: [64]}, activation_fn: ReLU}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs:
    {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32, net_arch: {pi: [64], vf: [64]}, activation_fn: ReLU}
  learner_kl_coef: 0.0
  n_distill_workers: 1
  distill_in: process
  target_dprl: 20.0
  replay_size: 80
  initial_alpha: 0.1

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
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  n_distill_workers: 1
  target_dprl: 10.0

# popgym's RepeatPreviousEasy (sb3-ald[benchmarks]; popgym registers its ids when imported): the default
# entry's settings but for 6 gradient steps per batch, a memory of 8 steps (the recall reaches back 4) and
# distillation in a process of its own beside each update (issue 34): 1.00 in 5 seeds at 100k env steps in
# 64 s a run, 1.76x VMPO-LSTM's wall-clock in one queue, where the default's settings also scored 1.00 in 5
# seeds in 109 s, 2.78x (experiments/results/wallclock/repeat-previous-shorter-memory/); RecurrentPPO 0.40 in 5 seeds.
popgym-RepeatPreviousEasy-v0:
  policy: LstmPolicy
  n_envs: 8
  n_timesteps: !!float 1e5
  n_steps: 20
  batch_size: 8
  n_epochs: 6
  learning_rate: !!float 1e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 8}
  n_distill_workers: 1
  distill_in: process
  target_dprl: 10.0

# popgym's cart-pole memory tasks (sb3-ald[benchmarks]): the pole's position only, with noise, and its
# velocities only (popgym spells that id VelocityOnlyCartpole; sb3-ald registers the CartPole spelling
# as the same env). The default entry's settings (experiments/results/external/external.md), but for 5
# gradient steps per batch and a one-layer learner (issue 34): on the velocity-only task 1.00 in 3 seeds in
# 55 s a run, 1.40x VMPO-LSTM's wall-clock in one queue, where the default's settings took 155 s (3.3x)
# (2026-12-22); on the noisy-position task 0.25 over 5 seeds (worst 0.23) in 70 s a run, 1.23x VMPO-LSTM's,
# where the default's scored 0.25 (worst 0.21) in 119 s, 2.38x (2026-12-24,
# experiments/results/wallclock/noisy-position-one-layer/). RepeatPrevious takes 6 steps and a shorter memory
# instead: with 5 steps at this rate it scored -0.47 (seed 1, against 1.00) (experiments/results/wallclock/epochs/).
# The noisy-position task's learner averages 15 steps back through its input convolution (input_conv 16), and
# the actor is distilled at 2e-3 with 20 actor steps per learner step (issue 33, 2026-12-24): seeds 0-4 0.44 /
# 0.45 / 0.39 / 0.38 / 0.43 (mean 0.42), where the convolution alone scored 0.34 (its learner 0.37) and neither
# 0.25 (experiments/results/probes/input_conv.jsonl); distillation in a process of its own beside each update,
# as RepeatPrevious's, for the wall-clock.
popgym-NoisyPositionOnlyCartPoleEasy-v0:
  policy: LstmPolicy
  n_envs: 8
  n_timesteps: !!float 1e5
  n_steps: 20
  batch_size: 8
  n_epochs: 5
  learning_rate: !!float 1e-3
  distill_learning_rate: !!float 2e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 1, n_heads: 4, head_dim: 16, mem_len: 32, input_conv: 16}
  n_distill_workers: 1
  distill_in: process
  target_dprl: 20.0

popgym-VelocityOnlyCartPoleEasy-v0: &velocity_only_cartpole
  policy: LstmPolicy
  n_envs: 8
  n_timesteps: !!float 1e5
  n_steps: 20
  batch_size: 8
  n_epochs: 5
  learning_rate: !!float 1e-3
  dual_learning_rate: !!float 1e-2
  vtrace_lambda: 0.8
  gamma: 0.99
  target_update_interval: 10
  policy_kwargs: {lstm_hidden_size: 64}
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 1, n_heads: 4, head_dim: 16, mem_len: 32}
  n_distill_workers: 1
  target_dprl: 10.0
popgym-VelocityOnlyCartpoleEasy-v0: *velocity_only_cartpole

# Any other env (rl-zoo3 falls back to this entry): small-budget settings, not tuned per env. 8 envs,
# T_U 20, batches of one rollout (8 trajectories), 10 gradient steps on each (n_epochs), lr 1e-3 and the
# duals at 1e-2, TD(lambda 0.8) targets; LSTM 64 actor and a small GTrXL learner (d 64, 2 layers), one
# distill worker at DpRL 10, in a process of its own beside each update (issue 34, 2026-12-25): it computes
# what the thread computes (returns to the digit) in 0.85-0.90x the time on held-out popgym tasks; fewer
# gradient steps (5 or 6) cost the recall in some seeds (experiments/results/probes/default_entry.jsonl).
# Envs with unscaled vector observations want `normalize` too (see CartPoleNoVel-v1).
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
  learner_policy: GTrXLPolicy
  learner_policy_kwargs: {d_model: 64, n_layers: 2, n_heads: 4, head_dim: 16, mem_len: 32}
  n_distill_workers: 1
  distill_in: process
  target_dprl: 10.0
