"""The learner side's parts, which VMPO and ALD assemble: the runner (the target over each rollout) and the
objective (the loss over a batch and its update)."""
