"""A callback for tests of interrupted runs: send a signal to this process once, between the
forward and the backward pass of one training step."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import lightning as L


class SignalAt(L.Callback):
    """Send ``signal`` (a name, e.g. ``"SIGINT"``) to this process at global step ``step``.

    ``once`` is a marker file written just before: a resumed run that reaches the step again (it
    read this callback back from the run's config.yaml) sends nothing.
    """

    def __init__(self, step: int, signal: str, once: str, job: int | None = None) -> None:
        self.step = step
        self.signal = signal
        self.once = Path(once)
        self.job = job  # in a multirun, only in the job of this number

    def on_before_backward(self, trainer: L.Trainer, pl_module: L.LightningModule, loss) -> None:
        if self.job is not None:
            from hydra.core.hydra_config import HydraConfig

            if HydraConfig.get().job.num != self.job:
                return
        if trainer.global_step == self.step and not self.once.exists():
            self.once.touch()
            os.kill(os.getpid(), getattr(signal, self.signal))


class RaiseAt(L.Callback):
    """Fail at global step ``step``, between the forward and the backward pass (a crash). With
    ``once`` (a marker file, as :class:`SignalAt`), only the first time."""

    def __init__(self, step: int, once: str | None = None) -> None:
        self.step = step
        self.once = Path(once) if once else None

    def on_before_backward(self, trainer: L.Trainer, pl_module: L.LightningModule, loss) -> None:
        if trainer.global_step != self.step or (self.once is not None and self.once.exists()):
            return
        if self.once is not None:
            self.once.touch()
        raise RuntimeError(f"RaiseAt: step {self.step}")
