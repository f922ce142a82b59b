"""A ``ParallelEnv`` that waits for its workers without spinning.

torchrl 0.15's ``ParallelEnv`` (shared-memory buffers) waits for the workers' step results by
spin-polling shared flags in the parent process. With as many workers as cores, as here (2 workers
on 2 cores), the spinning parent takes a core from a worker: measured, a ``ParallelEnv`` of 2 Shadow
Hand envs gave 0.95x the throughput of one env. Polling with short sleeps is not enough either
(every wake-up preempts a worker: 1.25x at 0.2 ms, 1.5x at 1 ms). This subclass first sleeps
through most of the expected step time (``first_sleep`` x an estimate from past waits), then polls
the same flags every ``poll_interval``.

Second trap: the parent hands each step to the workers through a pipe write, and Linux wakes the
worker on the writer's CPU and lets it preempt the writer, so the parent's write to the second
worker waits behind the first worker (measured: the two writes took 0.8-2.5 ms per step of a
~5 ms env step). The workers therefore run under ``SCHED_BATCH`` (Linux; unprivileged: it only
gives up wake-up preemption, their share of the CPU is unchanged): the writes then take 0.12-0.17
ms. Every other behaviour of ``ParallelEnv`` is kept.
"""

from __future__ import annotations

import os
import time

from torchrl.envs import ParallelEnv

__all__ = ["SleepingParallelEnv"]


class SleepingParallelEnv(ParallelEnv):
    """``ParallelEnv`` whose parent sleeps while the workers step (see the module docstring)."""

    poll_interval: float = 1e-4  # s
    first_sleep: float = 0.85  # fraction of the mean wait slept before polling
    _expected_wait: float = 0.0
    batch_scheduled_workers: bool = True  # SCHED_BATCH for the workers (see the module docstring)

    def _start_workers(self) -> None:
        super()._start_workers()
        if self.batch_scheduled_workers and hasattr(os, "SCHED_BATCH"):
            for worker in self._workers:
                try:
                    os.sched_setscheduler(worker.pid, os.SCHED_BATCH, os.sched_param(0))
                except OSError:  # not permitted here (a sandbox): keep the default policy
                    pass

    def _wait_for_workers(self, workers_range):
        flags = getattr(self, "_shm_done_flags", None)
        if not self._use_buffers or flags is None:
            return super()._wait_for_workers(workers_range)
        index = self._worker_indices
        start = time.monotonic()
        deadline = start + self.BATCHED_PIPE_TIMEOUT
        pending = list(workers_range)
        expected = self._expected_wait or self.poll_interval
        time.sleep(self.first_sleep * expected)
        polled = False
        while pending:
            pending = [i for i in pending if not flags[index[i]]]
            if not pending:
                break
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"workers {pending} did not finish within {self.BATCHED_PIPE_TIMEOUT} s; "
                    "raise the BATCHED_PIPE_TIMEOUT env variable if steps are that slow"
                )
            for i in pending:
                if not self._workers[i].is_alive():
                    try:
                        self._shutdown_workers()
                    finally:
                        raise RuntimeError(f"ParallelEnv worker {i} died; see its traceback above")
            time.sleep(self.poll_interval)
            polled = True
        for i in workers_range:
            flags[index[i]] = 0
        # The expected wait follows the step time: it grows by at most 25% per wait (a reset,
        # much longer than a step, barely moves it) and shrinks when the workers were already
        # done after the first sleep (the true time may be shorter).
        waited = time.monotonic() - start
        if polled:
            self._expected_wait = min(0.5 * expected + 0.5 * waited, 1.25 * expected)
        else:
            self._expected_wait = 0.8 * expected
