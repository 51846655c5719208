"""A fixed batch through each learner's objective: the loss, what it logs, the online outputs, the value
targets and every gradient, so a speed change of the learner side (a fused kernel, another way to compute
an attention term) shows that it computes the same, to float tolerance, before the golden runs
(tests/golden.py) are re-recorded. ``python tests/learner_fixed_batch.py`` records it with the code it
imports (run it with ``PYTHONPATH`` on the tree before the change); tests/test_learner_fixed_batch.py
compares.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch as th
from golden import COMMON  # the golden runs' settings: a few small synchronous updates
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_ald
from sb3_ald import ALD, VMPO

FIXED = Path(__file__).resolve().parent / "data" / "learner_fixed_batch.pt"
SMALL_GTRXL = {"d_model": 32, "n_layers": 2, "n_heads": 2, "head_dim": 16, "mem_len": 16}
RUNS: dict[str, tuple[type, str, dict[str, Any]]] = {
    "ald": (ALD, "LstmPolicy", {"learner_policy_kwargs": SMALL_GTRXL}),
    "ald-ppo": (ALD, "LstmPolicy", {"learner_policy_kwargs": SMALL_GTRXL, "learner_objective": "ppo"}),
    "vmpo-lstm": (VMPO, "LstmPolicy", {}),
}


def build(name: str) -> Any:
    cls, policy, kwargs = RUNS[name]
    env = make_vec_env("IMaze-9-v0", n_envs=4, seed=0, vec_env_cls=DummyVecEnv)
    return cls(policy, env, **COMMON, **kwargs)


def record(name: str) -> dict[str, Any]:
    """Three rollouts of learning, then the fixed batch (the last through the runner) and the state."""
    model = build(name)
    batches: list[Any] = []
    model.runner.sinks.append(batches.append)
    model.learn(3 * 4 * COMMON["n_steps"])
    objective = model.objective
    duals = getattr(objective, "duals", None)
    state = {
        "model": model.learner_model.state_dict(),
        "duals": None if duals is None else duals.state_dict(),
    }
    return {"batch": batches[-1], "state": state, "computed": compute(model, batches[-1])}


def load(name: str, state: dict[str, Any]) -> Any:
    """A model of that run with the recorded parameters (and duals)."""
    model = build(name)
    model.learner_model.load_state_dict(state["model"])
    if state["duals"] is not None:
        model.objective.duals.load_state_dict(state["duals"])
    return model


def compute(model: Any, batch: Any) -> dict[str, Any]:
    """What the objective computes on the batch: loss, logged values, outputs, targets, gradients."""
    learner = model.learner_model
    learner.zero_grad(set_to_none=True)
    loss, value_targets, stats = model.objective.loss(batch)
    loss.backward()
    with th.no_grad():
        out = learner.forward_sequence(
            batch.observations, batch.episode_starts, model.runner.start_state(learner, batch)
        )
    return {
        "loss": loss.item(),
        "stats": stats,
        "value_targets": value_targets.detach().clone(),
        "logits": out.logits.clone(),
        "values": out.values.clone(),
        "grads": {n: p.grad.clone() for n, p in learner.named_parameters() if p.grad is not None},
    }


if __name__ == "__main__":
    th.set_num_threads(1)
    th.save({name: record(name) for name in RUNS}, FIXED)
    print(f"recorded {FIXED} with the sb3_ald of {Path(sb3_ald.__file__).parent}")
