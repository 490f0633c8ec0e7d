"""One LightningModule for every network in ``dpocc/conf/model/`` (docs/decisions.md, "Training").

Stages:

- ``one_step`` (``extrap_start=None``): teacher forcing; every frame ``t >= 1`` is predicted from
  the true frames ``< t`` (0.1 s ahead).
- ``recursive`` (``extrap_start=5`` for the paper): frames ``0..4`` are inputs, frames ``5..T-1``
  are predicted recursively from the network's own predictions.

The loss is :func:`dpocc.losses.forecast_loss`. For the double prong the fusion is unnormalized in
training ("for training stability", paper, IV-B) and renormalized by ``1 - K`` for validation
and test. Validation and test metrics (:mod:`dpocc.metrics`) run on pignistic p(O) grids of the
predicted frames, per horizon step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import lightning as L
import torch
from hydra.utils import instantiate
from lightning.pytorch.loggers import TensorBoardLogger
from lightning.pytorch.trainer.states import TrainerFn
from omegaconf import DictConfig, OmegaConf
from torch import nn

from dpocc import evidential
from dpocc.checkpoints import READ_ERRORS, read_checkpoint, refusal
from dpocc.losses import forecast_loss
from dpocc.metrics import METRIC_NAMES, OCCUPANCY_NAMES, metric_results, metric_set, score_batch
from dpocc.prong_signals import ProngDiagnostics, prong_grad_norms

__all__ = ["OccupancyForecaster", "load_forecaster"]


def _container(config: Mapping[str, Any] | DictConfig | None) -> dict[str, Any] | None:
    if isinstance(config, DictConfig):
        return OmegaConf.to_container(config, resolve=True)
    return None if config is None else dict(config)


def _without_normalize(net: Mapping[str, Any]) -> dict[str, Any]:
    """A network config without the double prong's former ``normalize`` key (checkpoints made
    before it was removed hold ``normalize: false``: what the network always does now). A true
    value is refused: the fusion's normalization is ``loss.train_fusion_normalized`` now."""
    net = dict(net)
    if "normalize" in net and str(net.get("_target_", "")).endswith("DoubleProng"):
        if net.pop("normalize"):
            raise ValueError(
                "model.normalize=true: the double prong returns the unnormalized fusion and its "
                "conflict; set loss.train_fusion_normalized=true to train on the normalized one"
            )
    return net


class OccupancyForecaster(L.LightningModule):
    """Train and evaluate any :class:`dpocc.models.Forecaster` network.

    Built from the ``module`` config group (``dpocc/conf/module/forecaster.yaml``), where every
    argument's value comes from its one home (``stage``, ``loss``, ``model``); so the arguments
    that have a home there have no default here.

    Args:
        net: the network's config (a mapping with ``_target_``, instantiated here so a checkpoint
            alone rebuilds the module) or an ``nn.Module``.
        sequence_length: frames per window ``T`` (20 in the paper).
        extrap_start: first frame predicted recursively (5 in stage 2), or None for teacher forcing.
        alpha: weight of the full-eOGM loss term (10 in the paper).
        masked_weight: optional masked-loss weight for networks without a dynamic output.
        dynamic_cells: None (the paper's plain sum), or the number of cells the dynamic term's
            spatial sum is rescaled to (:func:`dpocc.losses.forecast_loss`); None also for
            checkpoints made before the setting existed.
        train_fusion_normalized: normalize the double prong's fusion in training (paper: False).
        eval_fusion_normalized: normalize it for validation and test (paper: True).
        optimizer: a partial optimizer config (``_target_``, ``_partial_: true``, its arguments
            but the parameters), e.g. Adam with the stage's learning rate; None: a module for
            evaluation only.
        scheduler: None, or a partial learning-rate scheduler config (called with the
            optimizer), stepped every epoch; one that needs a metric watches ``val/mse``.
        figure_every_n_epochs: log a predicted-vs-true figure of a fixed validation window every N
            epochs (0: never).
    """

    def __init__(
        self,
        net: Mapping[str, Any] | DictConfig | nn.Module,
        *,
        sequence_length: int,
        extrap_start: int | None,
        alpha: float,
        masked_weight: float,
        train_fusion_normalized: bool,
        eval_fusion_normalized: bool,
        optimizer: Mapping[str, Any] | DictConfig | None = None,
        scheduler: Mapping[str, Any] | DictConfig | None = None,
        figure_every_n_epochs: int = 0,
        dynamic_cells: int | None = None,
    ) -> None:
        super().__init__()
        optimizer = _container(optimizer)
        scheduler = _container(scheduler)
        if isinstance(net, nn.Module):
            self.save_hyperparameters(ignore=["net"])
            self.net = net
        else:
            if isinstance(net, DictConfig):
                net = OmegaConf.to_container(net, resolve=True)
            net = _without_normalize(net)
            self.save_hyperparameters()
            self.net = instantiate(net)
        # What the run was started with (its overrides, the stage), logged beside the
        # hyperparameters for TensorBoard's HPARAMS tab; dpocc.train sets it.
        self.run_hparams: dict[str, str | float | int | bool] = {}
        if alpha < 0:
            raise ValueError(f"loss.alpha must be >= 0, got {alpha}")
        if extrap_start is not None and not 1 <= extrap_start < sequence_length:
            raise ValueError(
                f"stage.extrap_start must satisfy 1 <= extrap_start < sequence_length "
                f"({sequence_length}), got {extrap_start}"
            )
        self.sequence_length = int(sequence_length)
        self.extrap_start = extrap_start
        self.first_target = 1 if extrap_start is None else int(extrap_start)
        self.horizon = self.sequence_length - self.first_target
        self.alpha = float(alpha)
        self.masked_weight = float(masked_weight)
        self.dynamic_cells = None if dynamic_cells is None else int(dynamic_cells)
        self.optimizer_config = optimizer
        self.scheduler_config = scheduler
        self.train_fusion_normalized = bool(train_fusion_normalized)
        self.eval_fusion_normalized = bool(eval_fusion_normalized)
        self.figure_every_n_epochs = int(figure_every_n_epochs)
        self.val_metrics = metric_set(self.horizon)
        self.test_metrics = metric_set(self.horizon)
        self.results: dict[str, dict[str, Any]] = {}
        self._train_sums: dict[str, tuple[float, int]] = {}  # loss name: (sum * batch, windows)
        self._figure_batch: dict[str, torch.Tensor] | None = None
        # The double prong's per-prong signals (dpocc/prong_signals.py); None for other networks.
        self.prongs = ProngDiagnostics() if getattr(self.net, "has_dynamic_output", False) else None

    def configure_evaluation(self, extrap_start: int | None) -> None:
        """Switch the predicted frames (e.g. a stage-1 network evaluated recursively from 5 inputs)
        and rebuild the metrics for the new horizon."""
        if extrap_start is not None and not 1 <= extrap_start < self.sequence_length:
            raise ValueError(
                f"extrap_start must satisfy 1 <= extrap_start < {self.sequence_length}, "
                f"got {extrap_start}"
            )
        self.extrap_start = extrap_start
        self.first_target = 1 if extrap_start is None else int(extrap_start)
        self.horizon = self.sequence_length - self.first_target
        device = self.device
        self.val_metrics = metric_set(self.horizon).to(device)
        self.test_metrics = metric_set(self.horizon).to(device)

    # ------------------------------------------------------------------ forward
    def forward(self, masses: torch.Tensor, mask: torch.Tensor) -> Any:
        """Run the network on windows ``masses (B, T, 2, H, W)``, ``mask (B, T, H, W)``; its
        :class:`dpocc.models.Prediction` (the double prong's: the unnormalized fusion and its
        conflict ``K``)."""
        needs_mask = getattr(self.net, "needs_mask", False)
        return self.net(masses, mask if needs_mask else None, extrap_start=self.extrap_start)

    @staticmethod
    def _fused(pred: Any, normalized: bool) -> torch.Tensor:
        """``pred.masses``, divided by ``1 - K`` when ``normalized`` and the network fused two
        predictions (it returned their conflict ``K``)."""
        if normalized and pred.conflict is not None:
            return evidential.renormalize(pred.masses, pred.conflict)
        return pred.masses

    def _check_batch(self, batch: Mapping[str, torch.Tensor]) -> None:
        t = batch["masses"].shape[1]
        if t != self.sequence_length:
            raise ValueError(
                f"batch windows have {t} frames but stage.sequence_length is "
                f"{self.sequence_length}; regenerate the data or change the stage config"
            )

    def _loss(
        self, batch: Mapping[str, torch.Tensor], pred: Any = None
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        """Training loss of ``batch``; ``pred`` is the network's output when already computed
        (:meth:`forward`'s)."""
        self._check_batch(batch)
        if pred is None:
            pred = self(batch["masses"], batch["mask"])
        s = slice(self.first_target, None)
        dyn = pred.dynamic[:, s] if pred.dynamic is not None else None
        terms = forecast_loss(
            batch["masses"][:, s],
            batch["mask"][:, s],
            self._fused(pred, self.train_fusion_normalized)[:, s],
            dyn,
            alpha=self.alpha,
            masked_weight=self.masked_weight,
            dynamic_cells=self.dynamic_cells,
        )
        logs = {"loss": terms.total, "loss_full": terms.full}
        if terms.dynamic is not None:
            logs["loss_dynamic"] = terms.dynamic
        if terms.masked is not None:
            logs["loss_masked"] = terms.masked
        return terms.total, logs

    def training_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        loss, logs = self._loss(batch)
        bs = batch["masses"].shape[0]
        for k, v in logs.items():
            self.log(f"train/{k}_step", v, prog_bar=k == "loss", on_step=True, on_epoch=False)
            total, count = self._train_sums.get(k, (0.0, 0))
            self._train_sums[k] = (total + float(v.detach()) * bs, count + bs)
        return loss

    def on_before_optimizer_step(self, optimizer: Any) -> None:
        if self.prongs is not None:
            for name, value in prong_grad_norms(self.net).items():
                self.log(f"train/prongs/{name}", value, on_step=True, on_epoch=False)

    def on_train_epoch_end(self) -> None:
        # Epoch means of the training losses, weighted by batch size. They are kept here rather
        # than by Lightning (on_epoch=True) because Lightning's running sums are not saved in
        # checkpoints: after a resume mid-epoch they would cover only the batches after it.
        for k, (total, count) in self._train_sums.items():
            self.log(f"train/{k}_epoch", total / count, prog_bar=k == "loss", on_epoch=True)
        self._train_sums = {}

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["dpocc"] = {"train_sums": dict(self._train_sums), "results": self.results}

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        state = checkpoint.get("dpocc", {})
        self._train_sums = dict(state.get("train_sums", {}))
        self.results = dict(state.get("results", {}))

    def predict_masses(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Evaluation-mode predicted masses ``(B, horizon, 2, H, W)`` of the predicted frames.

        The double prong's fusion is renormalized here when ``eval_fusion_normalized`` is set.
        """
        return self._eval_masses(self(batch["masses"], batch["mask"]))

    def _eval_masses(self, pred: Any) -> torch.Tensor:
        """The predicted frames of a network output (:meth:`forward`'s), as evaluated."""
        masses = self._fused(pred, self.eval_fusion_normalized)
        return masses[:, self.first_target :].float().clamp(0.0, 1.0)

    def _evaluate(
        self, batch: Mapping[str, torch.Tensor], metrics: nn.ModuleDict, pred: Any = None
    ) -> torch.Tensor:
        """Update ``metrics`` on ``batch``; ``pred`` is :meth:`forward`'s output when already
        computed."""
        self._check_batch(batch)
        pred = self.predict_masses(batch) if pred is None else self._eval_masses(pred)
        s = slice(self.first_target, None)
        score_batch(batch["masses"][:, s], batch["mask"][:, s], pred, metrics)
        return pred

    def validation_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> None:
        out = self(batch["masses"], batch["mask"])
        loss, terms = self._loss(batch, out)
        self.log("val/loss", loss, on_epoch=True, sync_dist=True, batch_size=len(batch["masses"]))
        if self.prongs is not None and not self.trainer.sanity_checking:
            self.prongs.update(
                batch["masses"], batch["mask"], out, self.first_target, self.extrap_start, terms
            )
        pred = self._evaluate(batch, self.val_metrics, out)
        if batch_idx == 0 and self._figure_batch is None:
            self._figure_batch = {
                "masses": batch["masses"][:1].detach().cpu(),
                "mask": batch["mask"][:1].detach().cpu(),
            }
        if batch_idx == 0:
            self._figure_pred = pred[:1].detach().cpu()

    def test_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> None:
        self._evaluate(batch, self.test_metrics)

    def _log_metrics(self, prefix: str, metrics: nn.ModuleDict) -> dict[str, Any]:
        out = metric_results(metrics)
        for name in METRIC_NAMES:
            res = out[name]
            self.log(f"{prefix}/{name}", res["mean"], prog_bar=name in ("mse", "is"))
            self.log(f"{prefix}/{name}_se", res["se"])
            for k, v in enumerate(res["per_step"]):
                if math.isfinite(v):
                    self.log(f"{prefix}/{name}/step_{k + 1:02d}", v)
        for name in OCCUPANCY_NAMES:  # AP, AUC, soft IoU, ECE: the mean over the steps
            if name in out and math.isfinite(out[name]["mean"]):
                self.log(f"{prefix}/{name}", out[name]["mean"])
        return out

    def on_validation_epoch_end(self) -> None:
        res = self._log_metrics("val", self.val_metrics)
        if self.trainer.sanity_checking:
            return
        self.results["val"] = res
        self.results["val"]["epoch"] = int(self.current_epoch)
        if self.prongs is not None:
            signals = self.prongs.compute()
            self.prongs.reset()
            res["prongs"] = signals
            for name, value in signals.items():
                if name != "dynamic_cells" and math.isfinite(value):
                    self.log(f"val/prongs/{name}", value)
        # The epoch of the lowest val/mse (the default checkpoint's, which the test scores):
        # what a sweep compares, and what TensorBoard's HPARAMS tab shows as hp/val_*.
        best = self.results.get("val_best")
        if (
            best is None
            or math.isnan(best["mse"]["mean"])
            or res["mse"]["mean"] < best["mse"]["mean"]
        ):
            self.results["val_best"] = best = res
        for name in METRIC_NAMES:
            self.log(f"hp/val_{name}", best[name]["mean"])
        every = self.figure_every_n_epochs
        if every > 0 and self.current_epoch % every == 0:
            self._log_figure()

    def on_test_epoch_end(self) -> None:
        res = self._log_metrics("test", self.test_metrics)
        self.results["test"] = res
        for name in METRIC_NAMES:
            self.log(f"hp/test_{name}", res[name]["mean"])

    def _log_figure(self) -> None:
        from torch.utils.tensorboard import SummaryWriter

        writer = getattr(self.logger, "experiment", None)
        if self._figure_batch is None or not isinstance(writer, SummaryWriter):
            return
        fig = self.validation_figure()
        # At the step of this validation's scalars: Lightning logs them before it counts the
        # epoch's last training step. A resumed run hides what the stopped one logged from its
        # checkpoint's step on, which must not include this epoch's figure.
        fitting = self.trainer.state.fn == TrainerFn.FITTING
        step = max(self.global_step - 1, 0) if fitting else self.global_step
        writer.add_figure("val/prediction", fig, global_step=step, close=True)

    def validation_figure(self) -> Any:
        """Figure 3's strip of the fixed validation window and the latest prediction of it; in
        stage 1 (teacher forcing) its columns say that each frame is a one-step prediction."""
        from dpocc.viz import DISPLAY_NAMES, figure3

        name = type(self.net).__name__
        masses = self._figure_batch["masses"][0]
        return figure3(
            masses[: self.first_target],
            masses[self.first_target :],
            {DISPLAY_NAMES.get(name, name): self._figure_pred[0]},
            one_step=self.extrap_start is None,
        )

    # ---------------------------------------------------------------- optimizer
    @property
    def lr(self) -> float | None:
        """The optimizer config's learning rate (None without one)."""
        return (self.optimizer_config or {}).get("lr")

    def configure_optimizers(self) -> Any:
        if self.optimizer_config is None:
            raise ValueError("OccupancyForecaster: no optimizer config; this module only evaluates")
        opt = instantiate(self.optimizer_config)(self.parameters())
        if self.scheduler_config is None:
            return opt
        scheduler = instantiate(self.scheduler_config)(opt)
        return {
            "optimizer": opt,
            "lr_scheduler": {"scheduler": scheduler, "interval": "epoch", "monitor": "val/mse"},
        }

    def on_fit_start(self) -> None:
        if self.trainer.ckpt_path:  # a resumed run: its first part logged them at step 0
            return
        if self.loggers:
            initial_hp_metrics = {f"hp/val_{n}": float("nan") for n in METRIC_NAMES}
            initial_hp_metrics.update({f"hp/test_{n}": float("nan") for n in METRIC_NAMES})
            params = {
                "model": type(self.net).__name__,
                "parameters": sum(p.numel() for p in self.net.parameters()),
                "alpha": self.alpha,
                "lr": self.lr,
                "extrap_start": -1 if self.extrap_start is None else self.extrap_start,
                "sequence_length": self.sequence_length,
            }
            params.update({k: v for k, v in self.hparams.items() if k not in params})
            params.update(self.run_hparams)
            for logger in self.loggers:
                # TensorBoard's HPARAMS tab needs the hp/ metrics beside the parameters; the CSV
                # logger takes the parameters alone
                if isinstance(logger, TensorBoardLogger):
                    logger.log_hyperparams(params, initial_hp_metrics)
                else:
                    logger.log_hyperparams(params)


def load_forecaster(path: str | Path) -> OccupancyForecaster:
    """The :class:`OccupancyForecaster` of a checkpoint file, on the CPU.

    The file is first read and its checksum verified by
    :func:`dpocc.checkpoints.read_checkpoint`, then rebuilt by Lightning, also with
    ``weights_only=True``: nothing in it runs.

    Raises:
        FileNotFoundError, CheckpointError: as :func:`~dpocc.checkpoints.read_checkpoint`.
    """
    read_checkpoint(path, mmap=True)
    try:
        return OccupancyForecaster.load_from_checkpoint(path, map_location="cpu", weights_only=True)
    except READ_ERRORS as err:
        raise refusal(Path(path), err) from err
