"""CPU thread count chosen from measured step times, so training survives a busy machine.

Why. The networks run thousands of small operations per training step; torch parallelizes each
over its intra-op (OpenMP) threads and every thread waits for the others at the end of each one.
When another process holds one of the cores, one of our threads is descheduled for a scheduler
time slice at a time and every operation waits for it: with 2 threads on 2 cores beside one busy
process a step takes many times longer than alone, while 1 thread slows down only in proportion
to the load (``benchmarks/bench_contention.py`` measures both). On a quiet machine, though, 2
threads are faster. No fixed setting is right for both, and the load changes during a run.

What. :class:`ThreadTuner` times the training steps and, now and then, tries each candidate
thread count for a few steps and keeps the fastest. A step that takes much longer than the chosen
setting's measured time (the load changed) starts a new trial at once; trials that confirm the
choice come less and less often. :class:`ThreadTunerCallback` runs it inside a Lightning fit on
CPU (``threads: auto`` in ``dpocc/conf/train.yaml``).

The thread count changes how some reductions are split, so results of ``auto`` runs can differ
from run to run in the last bits; a fixed ``threads: N`` makes a CPU run bit-reproducible.

Outside the training step. The evaluation metrics (``dpocc.metrics``) are the same kind of work,
many small operations, and run in validation, in ``dpocc.evaluate`` and in scripts, where no
training step is timed. :func:`work_threads` gives each such code path (a ``kind``) a tuner of its
own, timed per unit of its work (a chunk of grid pairs, one call), that chooses among 1 and the
caller's thread count, never more; the caller's count is restored when the block ends. A caller
that fixed one thread therefore keeps one thread. :func:`set_work_thread_policy` turns it off
(``"inherit"``: run at the caller's count, as before) for benchmarks.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator, Sequence
from typing import Any

import lightning as L
import torch

__all__ = [
    "ThreadTuner",
    "ThreadTunerCallback",
    "WorkSteps",
    "available_cpus",
    "configure_threads",
    "reset_work_tuners",
    "set_work_thread_policy",
    "work_thread_policy",
    "work_threads",
]


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def configure_threads(threads: int | str) -> ThreadTuner | None:
    """Apply a ``threads`` setting: ``"auto"`` returns a :class:`ThreadTuner`; an int ``>= 1``
    fixes torch's intra-op thread count and returns None.

    Raises:
        ValueError: for anything else, naming the value.
    """
    if threads == "auto":
        return ThreadTuner()
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be 'auto' or an integer >= 1, got {threads!r}")
    torch.set_num_threads(threads)
    return None


class ThreadTuner:
    """Choose torch's intra-op thread count from measured step times.

    Call :meth:`step_started` and :meth:`step_ended` around every training step. The tuner
    alternates between trials (each candidate for ``trial_steps`` steps, or one step when that
    step is already ``slowdown`` times slower than the best so far; the fastest, by its quickest
    step, is kept) and runs of ``interval`` steps on the chosen count. A trial that keeps
    the previous choice doubles the interval (up to ``max_interval``); one that changes it
    resets the interval. During a run, a step slower than ``slowdown`` times the chosen count's
    trial time starts a trial at once.

    Args:
        candidates: thread counts to try; default ``1`` and every available CPU (also half of
            them on machines with more than 2).
        trial_steps: steps timed per candidate in a trial.
        interval: first number of steps between trials.
        max_interval: the most steps between trials.
        slowdown: factor over the trial time that starts a new trial.

    Attributes:
        threads: the thread count in use.
        history: ``(step, chosen threads, {threads: seconds})`` of every finished trial.
    """

    def __init__(
        self,
        candidates: Sequence[int] | None = None,
        trial_steps: int = 2,
        interval: int = 32,
        max_interval: int = 256,
        slowdown: float = 2.0,
    ) -> None:
        n = available_cpus()
        cands = sorted(set(candidates or {1, max(1, n // 2), n}))
        if not cands or any(isinstance(c, bool) or not isinstance(c, int) or c < 1 for c in cands):
            raise ValueError(f"ThreadTuner: candidates must be integers >= 1, got {candidates!r}")
        if trial_steps < 1 or interval < 1 or max_interval < interval or slowdown <= 1:
            raise ValueError(
                "ThreadTuner: need trial_steps >= 1, 1 <= interval <= max_interval and "
                f"slowdown > 1, got {trial_steps}, {interval}, {max_interval}, {slowdown}"
            )
        self.candidates = cands
        self.trial_steps = trial_steps
        self.base_interval = interval
        self.interval = interval
        self.max_interval = max_interval
        self.slowdown = slowdown
        self.history: list[tuple[int, int, dict[int, float]]] = []
        self.threads = torch.get_num_threads()
        self._step = 0
        self._t0: float | None = None
        self._queue: list[int] = []
        self._times: dict[int, float] = {}
        self._left = 0  # steps left for the candidate on trial
        self._run_left = 0  # steps left before the next trial
        self._reference: float | None = None  # trial time of the chosen count
        self._start_trial()

    def _set(self, threads: int) -> None:
        if threads != torch.get_num_threads():
            torch.set_num_threads(threads)
        self.threads = threads

    def _start_trial(self) -> None:
        # Fewest threads first: the count that suffers from a busy core then meets a best time
        # to lose against after a single step, and a quiet machine loses two steps at most.
        self._queue = list(self.candidates)
        self._times = {}
        self._left = self.trial_steps
        self._set(self._queue[0])

    def step_started(self) -> None:
        """Mark the start of a training step."""
        self._t0 = time.perf_counter()

    def step_ended(self, work: float = 1.0) -> None:
        """Mark its end: record the time and decide the thread count of the next step.

        Args:
            work: the size of this step's work (any unit, e.g. grid cells), > 0; the tuner
                compares seconds per unit of work, so steps of different sizes compare.
        """
        if self._t0 is None:
            return
        dt = (time.perf_counter() - self._t0) / max(work, 1e-30)
        self._t0 = None
        self._step += 1
        if self._queue:  # in a trial
            current = self._queue[0]
            best = min(self._times.values(), default=float("inf"))
            self._times[current] = min(dt, self._times.get(current, float("inf")))
            self._left -= 1
            # A candidate far slower than the best so far loses after one step.
            if self._left > 0 and dt <= self.slowdown * best:
                return
            self._queue.pop(0)
            if self._queue:
                self._left = self.trial_steps
                self._set(self._queue[0])
                return
            self._finish_trial()
            return
        self._run_left -= 1
        late = self._reference is not None and dt > self.slowdown * self._reference
        if late or self._run_left <= 0:
            if late:
                self.interval = self.base_interval
            self._start_trial()

    def _finish_trial(self) -> None:
        best = min(self._times, key=self._times.get)
        previous = self.history[-1][1] if self.history else None
        self.history.append((self._step, best, dict(self._times)))
        if best == previous:
            self.interval = min(2 * self.interval, self.max_interval)
        else:
            self.interval = self.base_interval
        self._reference = self._times[best]
        self._run_left = self.interval
        self._set(best)


class ThreadTunerCallback(L.Callback):
    """Run a :class:`ThreadTuner` around every training step of a CPU fit; logs ``threads``.

    Does nothing when the model trains on an accelerator (the CPU threads then only feed it).

    Args:
        **tuner_kwargs: passed to :class:`ThreadTuner`.
    """

    def __init__(self, **tuner_kwargs: Any) -> None:
        self.tuner_kwargs = tuner_kwargs
        self.tuner: ThreadTuner | None = None

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if pl_module.device.type == "cpu" and available_cpus() > 1:
            self.tuner = ThreadTuner(**self.tuner_kwargs)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if self.tuner is not None:
            self.tuner.step_started()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self.tuner is not None:
            self.tuner.step_ended()
            pl_module.log("threads", float(self.tuner.threads), on_step=True, on_epoch=False)


# ------------------------------------------------------------ small-op work outside training

_WORK_POLICIES = ("auto", "inherit")
_work_policy = "auto"
_work_tuners: dict[tuple[str, int], ThreadTuner] = {}


def set_work_thread_policy(policy: str) -> None:
    """``"auto"`` (default): :func:`work_threads` tunes; ``"inherit"``: it runs every block at
    the caller's thread count (the behaviour before it existed; for benchmarks)."""
    global _work_policy
    if policy not in _WORK_POLICIES:
        raise ValueError(f"work thread policy must be one of {_WORK_POLICIES}, got {policy!r}")
    _work_policy = policy


def work_thread_policy() -> str:
    """The policy :func:`set_work_thread_policy` set."""
    return _work_policy


def reset_work_tuners() -> None:
    """Forget what every :func:`work_threads` tuner measured (tests, benchmarks)."""
    _work_tuners.clear()


class WorkSteps:
    """The steps of one :func:`work_threads` block; ``tuner`` is None where nothing is tuned."""

    def __init__(self, tuner: ThreadTuner | None) -> None:
        self.tuner = tuner

    @contextlib.contextmanager
    def step(self, work: float = 1.0) -> Iterator[None]:
        """Time one unit of the block's work of size ``work`` (e.g. cells); a step that raises
        is not recorded."""
        if self.tuner is None:
            yield
            return
        self.tuner.step_started()
        yield
        self.tuner.step_ended(work)


@contextlib.contextmanager
def work_threads(kind: str, device: torch.device | str | None = None) -> Iterator[WorkSteps]:
    """Run a block of small CPU operations at a thread count measured for its ``kind``.

    Inside the block torch uses the choice of the ``kind``'s :class:`ThreadTuner`, whose
    candidates are 1 and the caller's thread count ``n`` (and ``n // 2`` for ``n > 2``): never
    more threads than the caller set. Mark each unit of work with ``steps.step(work)``; the
    tuner times them and may change the count between two steps. The caller's count is
    restored when the block ends, also on an exception. Nothing is tuned (the block runs at the
    caller's count) on a device other than the CPU, with one thread, or under the ``"inherit"``
    policy.

    Only the speed depends on it when the block's results do not depend on the thread count
    (``dpocc.metrics`` tests this for its code paths).

    Args:
        kind: names the code path; each kind (and caller's count) has its own tuner.
        device: where the block's tensors live; None for the CPU.

    Yields:
        :class:`WorkSteps`.
    """
    ceiling = torch.get_num_threads()
    cpu = device is None or torch.device(device).type == "cpu"
    if not cpu or ceiling <= 1 or _work_policy == "inherit":
        yield WorkSteps(None)
        return
    key = (kind, ceiling)
    tuner = _work_tuners.get(key)
    if tuner is None:
        cands = sorted({1, max(1, ceiling // 2), ceiling})
        tuner = _work_tuners[key] = ThreadTuner(candidates=cands)
    try:
        torch.set_num_threads(tuner.threads)
        yield WorkSteps(tuner)
    finally:
        torch.set_num_threads(ceiling)
