"""Subprocesses that start or say why not: the ``if __name__ == "__main__":`` guard, and SB3's SubprocVecEnv.

Under spawn and forkserver (what SubprocVecEnv and the actor pool use) each new process re-runs the
parent's main script. A script that builds a model at its top level, as ``ALD("LstmPolicy",
"CartPole-v1").learn(...)`` written without the guard does, would then start processes again in each
child, which Python refuses with a long traceback per child. Instead the child exits at once with
:data:`UNGUARDED_EXIT`, and the parent raises one short error that says what to do.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable

import gymnasium as gym
from stable_baselines3.common.vec_env import SubprocVecEnv

#: the exit code of a child that found itself re-running an unguarded script
UNGUARDED_EXIT = 87
UNGUARDED_MESSAGE = (
    "the env, actor or distill subprocesses could not start: each re-runs this script, which builds the "
    'model at its top level. Put that code under `if __name__ == "__main__":`, or keep the work in this '
    'process (actors="vecenv", vec_env_cls=DummyVecEnv, distill_in="threads").'
)
_STARTED = (EOFError, BrokenPipeError, ConnectionResetError)  # what a worker dying at start raises
_JOIN_S = 10.0  # the workers that die at start are gone by then; the others are killed


class UnguardedMainError(RuntimeError):
    """Subprocesses could not start because the main script has no ``__name__`` guard."""

    def __init__(self) -> None:
        super().__init__(UNGUARDED_MESSAGE)


def exit_if_reimporting_main() -> None:
    """In a child that is re-running the parent's script, exit quietly; the parent explains.

    Spawn and forkserver run the parent's script in each child before its target, with the process
    marked as inheriting (the flag Python's own refusal reads); code of ours that would start
    processes runs there only when the script lacks the guard.
    """
    if getattr(mp.current_process(), "_inheriting", False):
        os._exit(UNGUARDED_EXIT)  # not SystemExit: the forkserver turns that into exit code 1


def subproc_vec_env(env_fns: list[Callable[[], gym.Env]], start_method: str | None = None) -> SubprocVecEnv:
    """SB3's SubprocVecEnv, for ``make_vec_env``'s ``vec_env_cls``; if its workers die while it starts,
    they are reaped and the error says why (:class:`UnguardedMainError` for a script without the guard)."""
    envs = SubprocVecEnv.__new__(SubprocVecEnv)
    try:
        envs.__init__(env_fns, start_method)  # type: ignore[misc]  (kept apart: its processes to reap)
    except _STARTED as error:
        codes = _reap(getattr(envs, "processes", []))
        if UNGUARDED_EXIT in codes:
            raise UnguardedMainError() from None
        raise RuntimeError(
            f"SubprocVecEnv's workers died while starting (exit codes {codes}); their errors are above"
        ) from error
    return envs


def _reap(processes: list[mp.process.BaseProcess]) -> list[int | None]:
    deadline = time.monotonic() + _JOIN_S
    for process in processes:
        process.join(timeout=max(0.0, deadline - time.monotonic()))
        if process.is_alive():
            process.kill()
            process.join()
    return [process.exitcode for process in processes]
