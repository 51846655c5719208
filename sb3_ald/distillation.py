"""Distillation, what ALD adds to the learner side: replay, pacing, distill workers, the actor's publishing.

The runner hands each prepared batch to :meth:`Distillation.receive`, which keeps it in a FIFO replay and
wakes the workers. The actor is distilled (:class:`~sb3_ald.distill.Distiller`) from replay samples, held to
``target_dprl`` against the learner by a :class:`~sb3_ald.sync.Pacer`; every ``actor_update_interval``
distill steps the actor is published to the acting copy, its value head on the learner's PopArt statistics.
The algorithm drives it through :class:`Part`'s hooks. Who distills is the :data:`DistillMode`:

- ``"workers"``: ``n_workers`` HOGWILD! threads beside a learner thread. A batch counts as learned when its
  update begins, so the workers distill its share while the learner updates on it; the learner waits after
  the update until they have.
- ``"beside"``: synchronous learning with one distill thread. When an update begins, the thread distills
  the batch's share while the caller updates the learner, up to the first step that is due to publish: a
  publish takes the learner's PopArt statistics, so it waits for the update, and the steps after it for the
  publish. After the update the caller publishes and distills the rest of the share, as ``"inline"`` does.
  The update reads nothing that distillation writes, so this computes what ``"inline"`` computes, bit for
  bit; the two cores work at once instead of in turn. All of a share runs beside the update only where no
  publish falls due inside it (``actor_update_interval`` a multiple of the distill steps per update); the
  steps after a publish run after the update, in turn with the learner.
- ``"process"``: as ``"beside"``, but the steps beside the update run in a child process
  (:class:`~sb3_ald.distill_process.DistillProcess`), so that they do not take turns with the update's
  small ops on the interpreter lock, and all of the share runs there: a step due to publish waits in the
  child for the learner's PopArt statistics, which the learner's thread sends as soon as the update has
  moved them, and the child hands back the snapshot to publish. The caller draws the samples before the
  update, in the order the thread would, and counts what the steps did and publishes their snapshots after
  it, so this too computes what ``"inline"`` computes.
- ``"inline"``: no distill thread; the learner's thread distills the share after each update.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import AbstractContextManager, ExitStack, contextmanager
from typing import Any, Literal, Protocol, get_args

import torch as th
from stable_baselines3.common.logger import Logger

from sb3_ald.buffers import ReplayBuffer, TrajectoryBatch
from sb3_ald.channel import ParameterChannel, snapshot
from sb3_ald.distill import Distiller, DistillError, HogwildAdam
from sb3_ald.distill_process import DistillProcess
from sb3_ald.policies import RecurrentSequencePolicy
from sb3_ald.stats import Throughput
from sb3_ald.sync import Pacer, SharedExclusiveLock

# DpRL of the synchronous modes when `target_dprl` is None: the calibration's 4 distill steps per update.
_SYNCHRONOUS_DPRL = 4.0

#: who distills the actor (the module's docstring says how each paces against the learner)
DistillMode = Literal["workers", "beside", "process", "inline"]
#: where distill workers run: threads of this process, or one process of their own beside each update
DISTILL_IN = ("threads", "process")


def check_distill_in(distill_in: str) -> None:
    """Refuse what ``distill_in`` cannot be, naming what it takes."""
    if distill_in not in DISTILL_IN:
        raise ValueError(f"distill_in must be one of {DISTILL_IN}, got {distill_in!r}")


def distill_mode(learner_in_thread: bool, n_workers: int, distill_in: str = "threads") -> DistillMode:
    """The mode for a learner in its own thread or not, ``n_workers`` distill workers, and where they run
    (:data:`DISTILL_IN`)."""
    check_distill_in(distill_in)
    if n_workers == 0:
        return "inline"
    if distill_in == "process":
        return "process"
    return "workers" if learner_in_thread else "beside"


class Part(Protocol):
    """What the algorithm shell runs beside its learner, through one ``learn()`` and its saves."""

    #: threads of its own that run torch during ``learn()`` (the shell shares the cores between them)
    n_threads: int

    def start(self) -> None:
        """Before the learner starts."""

    def stop(self) -> None:
        """Before the learner stops; stops every thread of the part."""

    def check(self) -> None:
        """Re-raise what failed in the part's threads."""

    def before_update(self, batch: TrajectoryBatch) -> None:
        """The learner is about to update on ``batch`` (in the learner's thread, timed as its work)."""

    def after_step(self) -> None:
        """After each of the update's applied gradient steps (in the learner's thread, timed as its work)."""

    def after_update(self) -> None:
        """After each learner update, outside its timed work (pacing)."""

    def record(self, logger: Logger) -> None:
        """Log what the part measured since the last call."""

    def consistent(self) -> AbstractContextManager: ...

    def state_dict(self) -> dict[str, Any]:
        """What an exact resume needs (``save_replay_buffer``)."""

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class Distillation:
    """The actor distilled from the learner's target outputs, by threads beside the learner or inline.

    :param actor: the actor (ALD's ``policy``), whose optimizer is a :class:`~sb3_ald.distill.HogwildAdam`.
    :param learner: the learner, whose PopArt statistics the published actor takes.
    :param channel: where the actor is published for the acting copy.
    :param params_lock: the algorithm's lock on parameter changes, held with the distill lock to publish.
    :param mode: who distills (:data:`DistillMode`); ``"beside"`` uses one thread whatever ``n_workers``.
    :param paced: the learner loop's account of its time in ``after_update``, logged as its paced share.
    :param learning_rate: the distill rate now.

    The other parameters are ALD's, documented there.
    """

    def __init__(
        self,
        actor: RecurrentSequencePolicy,
        learner: RecurrentSequencePolicy,
        channel: ParameterChannel,
        params_lock: threading.RLock,
        *,
        replay_size: int,
        batch_size: int,
        policy_coef: float,
        value_coef: float,
        n_workers: int,
        actor_update_interval: int,
        target_dprl: float | None,
        mode: DistillMode,
        paced: Throughput,
        learning_rate: Callable[[], float],
        seed: int | None,
    ) -> None:
        assert isinstance(actor.optimizer, HogwildAdam), "the actor's optimizer must be a HogwildAdam"
        self.actor, self.learner, self.channel, self.params_lock = actor, learner, channel, params_lock
        if mode not in get_args(DistillMode):
            raise ValueError(f"mode must be one of {get_args(DistillMode)}, got {mode!r}")
        self.actor_update_interval, self.mode, self.paced = actor_update_interval, mode, paced
        self.n_threads = {"workers": n_workers, "beside": 1, "process": 1, "inline": 0}[mode]
        self.replay = ReplayBuffer(replay_size, seed=seed)
        synchronous = mode != "workers"
        self.pacer = Pacer(_SYNCHRONOUS_DPRL if target_dprl is None and synchronous else target_dprl)
        self.lock = SharedExclusiveLock()  # workers apply under its shared side, snapshots take it whole
        self.distiller = Distiller(
            actor,
            actor.optimizer,
            self.replay,
            batch_size,
            policy_coef,
            value_coef,
            n_workers,
            pacer=self.pacer,
            lock=self.lock,
            after_step=self._after_step,
            learning_rate=learning_rate,
        )
        self._beside: ThreadPoolExecutor | None = None  # "beside": the distill thread, while learn() runs
        self._share: Future[bool] | None = None  # its distilling of the batch being learned
        self._publishes_elsewhere = False  # steps being counted publish at the update's end, or in the child
        self._stopping = threading.Event()
        self._process = DistillProcess(actor, policy_coef, value_coef) if mode == "process" else None
        self._submitted = ExitStack()  # "process": the distill lock's shared side while steps are out
        self._submitted_lock = threading.Lock()  # released by the learner, or by stop() after a failure
        self._statistics_count = 0  # "process": the learner's PopArt count when the request was sent

    # the runner's sink
    def receive(self, batch: TrajectoryBatch) -> None:
        """Keep a prepared batch in the replay and wake the workers."""
        self.replay.add(batch)
        self.pacer.data_arrived()

    # publishing the actor
    def publish_actor(self) -> int:
        """Publish the actor to the acting copy, between two distill steps, with the learner's PopArt
        statistics: its value layer is rescaled so that its predicted returns are kept, and distillation
        normalises the replay's targets with them."""

        def rescaled_actor() -> dict[str, th.Tensor]:
            with self.lock.exclusive(), self.params_lock:
                learner = self.learner.value_net
                self.actor.value_net.set_statistics(learner.mu, learner.nu, learner.count)
                return snapshot(self.actor)

        return self.channel.publish(rescaled_actor)

    def _after_step(self, count: int) -> None:
        if count % self.actor_update_interval == 0 and not self._publishes_elsewhere:
            self.publish_actor()

    def _distill_share(self, until_publish: bool = False) -> bool:
        """Distill steps until the DpRL holds (or training stops); with ``until_publish``, also stop after a
        step due to publish (beside an update, the publish waits for it). Whether it stopped for one."""
        while not self._stopping.is_set() and self.pacer.distill_behind():
            applied = self.distiller.steps
            if not self.distiller.step():
                return False
            count = self.distiller.steps
            if until_publish and count > applied and count % self.actor_update_interval == 0:
                return True
        return False

    def _submit_beside(self) -> None:
        """Send the child the batch's share, drawn as inline distilling would draw it if no step is
        skipped (the rest, if any, is distilled after the update)."""
        assert self._process is not None
        storage = self.replay.shared_storage()
        if storage is None:
            return
        step_size = storage.target_values.shape[0] * self.distiller.batch_size
        indices = []
        for _ in range(self.pacer.steps_behind(step_size)):
            index = self.replay.sample_index(self.distiller.batch_size)
            assert index is not None
            indices.append(index.tolist())
        if indices:
            self._submitted.enter_context(self.lock.shared())  # a save waits for the child's steps
            self._statistics_count = self.learner.value_net.count.item()
            self._process.submit(
                storage,
                indices,
                self.distiller.learning_rate(),
                self.distiller.steps,
                self.actor_update_interval,
            )

    def _send_statistics(self) -> None:
        """The learner's PopArt statistics, to the child's steps due to publish (once per request)."""
        assert self._process is not None
        value_net = self.learner.value_net
        self._process.send_statistics((value_net.mu, value_net.nu, value_net.count))

    def _count_beside(self) -> None:
        """Wait for the child's steps and count them, in order, publishing the snapshots it handed back."""
        process = self._process
        if process is None or not process.in_flight:
            return
        try:
            if not process.statistics_sent:
                self._send_statistics()  # the update did not move them: a skipped step
            outcomes = process.outcomes()
        finally:
            self._release_submitted()
        self._publishes_elsewhere = True
        try:
            for outcome, published in outcomes:
                self.distiller.account(outcome)
                if published is not None:
                    self.channel.publish(lambda: published)  # noqa: B023 (published now)
        finally:
            self._publishes_elsewhere = False

    def _release_submitted(self) -> None:
        with self._submitted_lock:
            self._submitted.close()

    @property
    def process(self) -> DistillProcess | None:
        """The child of mode ``"process"``, else None."""
        return self._process

    @property
    def dprl(self) -> float:
        """Actor agent steps distilled per learner agent step, so far."""
        return self.pacer.ratio

    # the Part hooks
    def start(self) -> None:
        self.pacer.open()
        self._stopping.clear()
        if self.mode == "workers":
            self.distiller.start()
        elif self.mode == "beside":
            self._beside = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sb3-ald-distill")
        elif self._process is not None:
            self._process.start()

    def stop(self) -> None:
        self._stopping.set()  # a share being distilled beside the learner ends after its current step
        self.pacer.close()  # wakes the learner and the workers wherever they wait on each other
        self.distiller.stop()
        beside, self._beside, self._share = self._beside, None, None
        if beside is not None:
            beside.shutdown(wait=True)
        if self._process is not None:
            self._process.stop()
            self._release_submitted()

    def check(self) -> None:
        self.distiller.check()

    def before_update(self, batch: TrajectoryBatch) -> None:
        """Count the batch as learned, so that its share is distilled while the learner updates on it."""
        self.pacer.add_learned(batch.n_steps * batch.n_trajectories)
        if self.mode == "beside":
            assert self._beside is not None and self._share is None, "a share is distilled per update"
            self._publishes_elsewhere = True
            self._share = self._beside.submit(self._distill_share, until_publish=True)
        elif self.mode == "process":
            self._submit_beside()

    def after_step(self) -> None:
        """Mode "process": once the update has moved the learner's PopArt statistics (it does once), send
        them to the child, whose steps due to publish wait for them."""
        process = self._process
        if (
            process is not None
            and process.in_flight
            and not process.statistics_sent
            and self.learner.value_net.count.item() != self._statistics_count
        ):
            self._send_statistics()

    def after_update(self) -> None:
        """Distill the batch's share inline, or wait until the thread beside the learner or the workers
        have (woken by their progress, or by training stopping)."""
        if self.mode == "inline":
            self._distill_share()
        elif self.mode == "process":
            self._count_beside()
            self._distill_share()
        elif self.mode == "workers":
            self.pacer.wait_for_distillation()
        elif self._share is not None:
            share, self._share = self._share, None
            try:
                publish_due = share.result()
            except Exception as error:
                raise DistillError(f"the distill thread failed: {error!r}") from error
            finally:
                self._publishes_elsewhere = False
            if publish_due:
                self.publish_actor()
            self._distill_share()

    def record(self, logger: Logger) -> None:
        for key, value in self.distiller.stats.pop().items():
            logger.record(key, value)
        logger.record("time/distill_sps", self.distiller.work.pop()[1])
        logger.record("time/learner_paced", self.paced.pop()[2])  # the learner's share of waiting on it
        logger.record("train/dprl_ratio", self.dprl if self.pacer.learned else 0.0)
        logger.record("train/skipped_distill_steps", self.distiller.skipped)

    @contextmanager
    def consistent(self) -> Iterator[None]:
        """Between two distill steps: no HOGWILD! update is half-applied in what is saved."""
        with self.lock.exclusive():
            yield

    def state_dict(self) -> dict[str, Any]:
        pacer = self.pacer
        return {
            "replay": self.replay.state_dict(),
            "distill_steps": self.distiller.steps,
            "pacer": (pacer.learned, pacer.distilled, len(self.replay) > 0),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.replay.load_state_dict(state["replay"])
        self.distiller.steps = state["distill_steps"]
        self.pacer.learned, self.pacer.distilled, has_data = state["pacer"]
        if has_data:
            self.pacer.data_arrived()
