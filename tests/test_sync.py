"""The Pacer, the SharedExclusiveLock and join_all: who waits for whom, checked by states, never by durations.

A thread that should be blocked is checked with a short join: a correct implementation keeps it
blocked however loaded the machine is, so these checks cannot fail spuriously.
"""

import threading

import pytest

from sb3_ald.sync import Pacer, SharedExclusiveLock, join_all

DEADLINE_S = 10.0


def run(target) -> tuple[threading.Thread, list]:
    result: list = []
    thread = threading.Thread(target=lambda: result.append(target()), daemon=True)
    thread.start()
    return thread, result


def blocked(thread: threading.Thread) -> bool:
    thread.join(0.05)
    return thread.is_alive()


def finished(thread: threading.Thread) -> bool:
    thread.join(DEADLINE_S)
    return not thread.is_alive()


def test_the_learner_waits_until_distillation_holds_the_target():
    pacer = Pacer(target=2.0)
    pacer.add_learned(10)
    assert pacer.distill_behind() and pacer.ratio == 0.0
    thread, result = run(pacer.wait_for_distillation)
    assert blocked(thread)
    pacer.add_distilled(19)
    assert blocked(thread)  # 1.9 < 2
    pacer.add_distilled(1)
    assert finished(thread), "the learner was not woken when distillation caught up"
    assert result == [True]


def test_workers_wait_for_data_then_for_the_learner():
    pacer = Pacer(target=2.0)
    thread, result = run(pacer.wait_to_distill)
    assert blocked(thread)  # no data yet
    pacer.data_arrived()
    assert blocked(thread)  # data, but nothing learned: DpRL would be infinite
    pacer.add_learned(10)
    assert finished(thread) and result == [True]
    pacer.add_distilled(20)  # at the target: the next step waits for the learner
    thread, result = run(pacer.wait_to_distill)
    assert blocked(thread)
    pacer.add_learned(1)
    assert finished(thread) and result == [True]


def test_unpaced_workers_only_wait_for_data():
    pacer = Pacer(target=None)
    thread, result = run(pacer.wait_to_distill)
    assert blocked(thread)
    pacer.data_arrived()
    assert finished(thread) and result == [True]
    pacer.add_distilled(10**6)
    assert pacer.wait_to_distill(timeout=DEADLINE_S) and not pacer.distill_behind()


def test_close_wakes_every_waiter_with_false_and_open_rearms():
    pacer = Pacer(target=1.0)
    pacer.add_learned(5)
    learner, learner_result = run(pacer.wait_for_distillation)
    worker, worker_result = run(pacer.wait_to_distill)  # no data: waits
    assert blocked(learner) and blocked(worker)
    pacer.close()
    assert finished(learner) and finished(worker)
    assert learner_result == [False] and worker_result == [False]
    pacer.open()
    thread, _ = run(pacer.wait_for_distillation)
    assert blocked(thread)
    pacer.close()
    assert finished(thread)


def test_exclusive_waits_for_shared_holders_and_bars_new_ones():
    lock = SharedExclusiveLock()
    release = threading.Event()
    entered = threading.Event()

    def hold_shared():
        with lock.shared():
            entered.set()
            release.wait(DEADLINE_S)

    holder = threading.Thread(target=hold_shared, daemon=True)
    holder.start()
    assert entered.wait(DEADLINE_S)
    saved, done = threading.Event(), threading.Event()

    def save():
        with lock.exclusive():
            saved.set()
            done.wait(DEADLINE_S)

    saver, _ = run(save)
    assert blocked(saver) and not saved.is_set()  # a worker is mid-update
    late, _ = run(lambda: lock.shared().__enter__())
    assert blocked(late)  # a waiting save bars new updates, so it is not starved
    release.set()
    assert saved.wait(DEADLINE_S)
    assert blocked(late)  # the save holds it now
    done.set()
    assert finished(saver) and finished(late)


def test_exclusive_is_reentrant_and_shared_holders_run_together():
    lock = SharedExclusiveLock()
    with lock.exclusive(), lock.exclusive():  # save() inside _consistent(), then get_parameters()
        pass
    inside = threading.Barrier(3, timeout=DEADLINE_S)

    def shared_together():
        with lock.shared():
            inside.wait()  # all three hold the shared side at once, or this times out

    threads = [threading.Thread(target=shared_together) for _ in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        assert finished(thread)
    with lock.exclusive():
        pass


class Interrupted:
    """A thread stand-in whose first ``times`` joins are cut short by a Ctrl-C."""

    def __init__(self, times: int = 1) -> None:
        self.times, self.joins = times, 0
        self.joined = False

    def join(self) -> None:
        self.joins += 1
        if self.joins <= self.times:
            raise KeyboardInterrupt
        self.joined = True


def test_join_all_waits_for_every_thread_through_a_ctrl_c_then_raises_it():
    threads = [Interrupted(), Interrupted(times=0)]
    with pytest.raises(KeyboardInterrupt):
        join_all(threads)
    assert [t.joined for t in threads] == [True, True]
    join_all([])  # nothing to wait for, nothing raised


def test_a_second_ctrl_c_while_join_all_waits_raises_at_once():
    stuck, after = Interrupted(times=2), Interrupted(times=0)
    with pytest.raises(KeyboardInterrupt):
        join_all([stuck, after])
    assert stuck.joins == 2 and not stuck.joined and after.joins == 0
