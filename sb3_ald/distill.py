"""Distillation of the actor from the learner: N_D workers, lock-free (HOGWILD!) on the actor's parameters.

Each worker samples trajectories from the replay, runs the actor over them from its stored initial
state and minimises ``alpha_pi KL(pi_A || pi_L) + alpha_V 1/2 (V_L - V_A)^2`` against the learner
runner's logits and values (stored unnormalised, normalised with the actor's current PopArt
statistics, which follow the learner's); gradients reach the actor only. Workers are threads that
compute their own gradients and apply them with :class:`HogwildAdam`, without a lock among them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from contextlib import AbstractContextManager
from typing import NamedTuple

import torch as th

from sb3_ald.buffers import ReplayBuffer, ReplaySample
from sb3_ald.losses import (
    MAX_SKIPPED_IN_A_ROW,
    NonFiniteError,
    all_finite,
    value_distillation_loss,
)
from sb3_ald.policies import RecurrentSequencePolicy
from sb3_ald.stats import MetricMeans, Throughput
from sb3_ald.sync import Pacer, SharedExclusiveLock, join_all


class DistillError(RuntimeError):
    """A distill worker failed; the original exception is the cause."""


class HogwildAdam(th.optim.Optimizer):
    """Adam whose update takes the gradients as an argument, so threads can share the parameters.

    Threads cannot share ``param.grad`` (one would zero what another accumulates), so each worker
    gets its gradients from ``torch.autograd.grad`` and calls :meth:`apply`; the parameters and the
    moments are updated in place without a lock, as HOGWILD! does. The step counts are not: torch's
    in-place add on a shared tensor can lose an increment between threads, which would leave parameters
    with different counts (and bias corrections), so they are counted under a lock. The state is created
    up front, so concurrent first steps cannot race on it. ``step`` reads ``param.grad`` for
    single-threaded use.
    """

    def __init__(
        self,
        params: Iterable[th.Tensor],
        lr: float = 1e-4,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        super().__init__(params, {"lr": lr, "betas": betas, "eps": eps})
        self._count_lock = threading.Lock()
        for group in self.param_groups:
            for p in group["params"]:
                self.state[p] = {
                    "step": th.zeros(()),
                    "exp_avg": th.zeros_like(p, memory_format=th.preserve_format),
                    "exp_avg_sq": th.zeros_like(p, memory_format=th.preserve_format),
                }

    def __setstate__(self, state: dict) -> None:
        super().__setstate__(state)
        self._count_lock = threading.Lock()  # a copy or an unpickled optimizer gets its own

    @th.no_grad()
    def apply(self, grads: list[th.Tensor | None]) -> None:
        """One Adam step with `grads`, one per parameter in ``param_groups`` order (None: skip)."""
        grads_iter = iter(grads)
        for group in self.param_groups:
            beta1, beta2 = group["betas"]
            for p in group["params"]:
                grad = next(grads_iter)
                if grad is None:
                    continue
                state = self.state[p]
                with self._count_lock:
                    state["step"] += 1
                    step = state["step"].item()
                state["exp_avg"].mul_(beta1).add_(grad, alpha=1 - beta1)
                state["exp_avg_sq"].mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                denom = (state["exp_avg_sq"] / (1 - beta2**step)).sqrt_().add_(group["eps"])
                # Through .data: another worker's backward may still hold these parameters, and
                # HOGWILD! lets it read them mid-update instead of failing autograd's version check.
                p.data.addcdiv_(state["exp_avg"], denom, value=-group["lr"] / (1 - beta1**step))

    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        loss = closure() if closure is not None else None
        self.apply([p.grad for group in self.param_groups for p in group["params"]])
        return loss


class StepOutcome(NamedTuple):
    """What one distill step did, for the one who counts it (the step may have run in another process)."""

    applied: bool  # False: its loss or gradients were not finite, so nothing was applied
    policy_kl: float
    value_loss: float
    agent_steps: int
    seconds: float
    target_range: tuple[float, float]  # the sample's target values, for the error a run of skips raises


class DistillGradients(NamedTuple):
    loss: th.Tensor
    policy_kl: th.Tensor
    value_loss: th.Tensor
    grads: tuple[th.Tensor | None, ...]  # one per actor parameter (None: unused)


class DistillStep:
    """The arithmetic of one distill step: the actor's losses on a replay sample and their Adam step.

    It keeps no count, so a distill process runs it on the actor's shared parameters and the caller's
    :class:`Distiller` accounts for what it did.
    """

    def __init__(
        self, actor: RecurrentSequencePolicy, optimizer: HogwildAdam, policy_coef: float, value_coef: float
    ) -> None:
        self.actor, self.optimizer = actor, optimizer
        self.policy_coef, self.value_coef = policy_coef, value_coef
        self._params = list(actor.parameters())

    def gradients(self, batch: ReplaySample) -> DistillGradients:
        """The distillation loss on ``batch`` and its gradients with respect to the actor's parameters."""
        out = self.actor.forward_sequence(batch.observations, batch.episode_starts, batch.initial_state)
        policy_kl = self.actor.action_dist.kl(out.logits, batch.target_logits).mean()
        # the targets are stored unnormalised: normalise them with the actor's current statistics
        value_loss = value_distillation_loss(out.values, self.actor.value_net.normalise(batch.target_values))
        loss = self.policy_coef * policy_kl + self.value_coef * value_loss
        return DistillGradients(
            loss, policy_kl, value_loss, th.autograd.grad(loss, self._params, allow_unused=True)
        )

    def __call__(
        self, batch: ReplaySample, learning_rate: float, guard: Callable[[], AbstractContextManager]
    ) -> StepOutcome:
        """Compute the step on ``batch`` and, if finite, apply it at ``learning_rate`` inside ``guard()``."""
        began = time.perf_counter()
        loss, policy_kl, value_loss, grads = self.gradients(batch)
        applied = all_finite([loss, *grads])
        if applied:
            for group in self.optimizer.param_groups:
                group["lr"] = learning_rate
            with guard():
                self.optimizer.apply(list(grads))
            target_range = (0.0, 0.0)
        else:
            target_range = (batch.target_values.min().item(), batch.target_values.max().item())
        return StepOutcome(
            applied,
            policy_kl.item(),
            value_loss.item(),
            batch.target_values.numel(),
            time.perf_counter() - began,
            target_range,
        )


class Distiller:
    """Distill steps on the actor, inline or from `n_workers` threads.

    Workers compute their gradients concurrently and apply them under the shared side of `lock`,
    so a save or a published snapshot (the exclusive side) never sees an update half-applied;
    among themselves they stay lock-free, as HOGWILD! is. A step whose loss or gradients are not
    finite is skipped and counted, never applied.

    :param actor: the shared actor (its parameters are what HOGWILD! updates).
    :param optimizer: the actor's :class:`HogwildAdam`.
    :param replay: where trajectories with the learner runner's targets come from.
    :param batch_size: trajectories per distill step.
    :param policy_coef: alpha_pi.
    :param value_coef: alpha_V.
    :param n_workers: threads in asynchronous mode.
    :param pacer: threaded workers wait on it before each step (DpRL pacing) and count their steps in it.
    :param lock: applies take its shared side.
    :param after_step: called after each step with the running count of steps (K_A publishing).
    :param learning_rate: called before each step for the current learning rate.
    """

    def __init__(
        self,
        actor: RecurrentSequencePolicy,
        optimizer: HogwildAdam,
        replay: ReplayBuffer,
        batch_size: int,
        policy_coef: float,
        value_coef: float,
        n_workers: int,
        pacer: Pacer,
        lock: SharedExclusiveLock,
        after_step: Callable[[int], None],
        learning_rate: Callable[[], float],
    ) -> None:
        self.replay, self.batch_size, self.n_workers = replay, batch_size, n_workers
        self.compute = DistillStep(actor, optimizer, policy_coef, value_coef)
        self.pacer, self.lock = pacer, lock
        self._after_step, self.learning_rate = after_step, learning_rate
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._count_lock = threading.Lock()
        self.steps = 0
        self.skipped = 0  # steps whose loss or gradients were not finite
        self._skipped_in_a_row = 0
        self.error: BaseException | None = None
        self.work = Throughput()  # agent steps distilled
        self.stats = MetricMeans()

    def step(self) -> bool:
        """One distill step on a replay sample; False if the replay is still empty."""
        batch = self.replay.sample(self.batch_size)
        if batch is None:
            return False
        self.account(self.compute(batch, self.learning_rate(), self.lock.shared))
        return True

    def account(self, outcome: StepOutcome) -> None:
        """Count a step that ran (here or in a distill process): the pacer, the statistics, the skips."""
        if not outcome.applied:
            with self._count_lock:
                self.skipped += 1
                self._skipped_in_a_row += 1
                if self._skipped_in_a_row >= MAX_SKIPPED_IN_A_ROW:
                    low, high = outcome.target_range
                    raise NonFiniteError(
                        f"{self._skipped_in_a_row} distill steps in a row had a non-finite loss or gradient "
                        f"(policy KL {outcome.policy_kl}, value loss {outcome.value_loss}; target values in "
                        f"[{low}, {high}])"
                    )
            self.pacer.add_distilled(outcome.agent_steps)  # counted as done, so pacing cannot stall on it
            return
        with self._count_lock:
            self.steps += 1
            self._skipped_in_a_row = 0
            count = self.steps
        self.work.add(outcome.seconds, outcome.agent_steps)
        self.pacer.add_distilled(outcome.agent_steps)
        self.stats.record(
            {"train/distill_policy_kl": outcome.policy_kl, "train/distill_value_loss": outcome.value_loss}
        )
        self._after_step(count)

    def start(self) -> None:
        self._stop.clear()
        self.error = None
        self._threads = [
            threading.Thread(target=self._run, name=f"sb3-ald-distill-{i}", daemon=True)
            for i in range(self.n_workers)
        ]
        for thread in self._threads:
            thread.start()

    def stop(self) -> None:
        """Stop every worker after its current step and wait for them (the pacer must be closed)."""
        self._stop.set()
        threads, self._threads = self._threads, []
        join_all(threads)

    def check(self) -> None:
        """Re-raise a worker's exception in the caller."""
        if self.error is not None:
            raise DistillError(f"a distill worker failed: {self.error!r}") from self.error

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if self.pacer.wait_to_distill():
                    self.step()
                else:
                    return  # closed: training stops
        except BaseException as error:  # re-raised in the main thread by check()
            self.error = error
            self._stop.set()
            self.pacer.close()  # the learner must not wait for a worker that is gone
