"""Is this machine ready for `make paper`? The GPU check (`make gpu-check`), under 8 minutes.

    .venv/bin/python benchmarks/gpu_check.py                       # on the GPU, the paper's sizes
    .venv/bin/python benchmarks/gpu_check.py --device cpu --quick  # the same code, tiny, on CPU
    .venv/bin/python benchmarks/gpu_check.py --memory              # saved-tensor memory table (CPU)

What it runs, in order, each part printing lines that say what they measured:

1. ``cuda-tests``: the test suite's CUDA tests (``pytest -m "not slow"``, the tests that run
   on CUDA where it is there); skipped on the CPU.
2. ``step``: one training step (forward, loss, backward, Adam) of each network of
   ``dpocc/conf/model`` at ``size=paper`` on a 128 x 128 grid, batch 16 x 20 frames, bf16
   autocast, channels-last (the configs' default), composed from ``dpocc/conf`` with
   ``experiment=paper`` as ``dpocc.train`` composes it; with activation checkpointing off and
   on (``model.checkpoint``), in stage 1 and, with the config's checkpointing, in stage 2; and
   one evaluation forward pass. The best of ``--repeats`` timed steps after one warm-up, and
   the peak memory of a step (CUDA: ``torch.cuda.max_memory_allocated``; CPU: the peak of live
   tensor bytes, :class:`LiveBytes`).
3. ``train``: ``dpocc.train.train`` of the double prong at the paper's size for
   ``--train-seconds`` (``trainer.max_time``) on a synthetic dataset of moving squares written
   with ``dpocc.shards`` (or ``--data``): the training loss of the first and last steps.
4. ``evaluate``: ``dpocc.evaluate.evaluate_run`` of that run's checkpoint on CUDA (fp32, TF32
   off) and on the CPU: every metric's mean and per-step values must agree within
   :data:`RTOL` (relative) or :data:`ATOL` (absolute).
5. ``projection``: the wall time of `make paper`'s trainings and evaluations from the measured
   step times and the step counts of ``dpocc/conf/pipeline/paper.yaml`` and
   ``experiment=paper`` (generation and the report, CPU work, not included).

Everything printed also goes to ``<out>/gpu_check.txt``; ``<out>/gpu_check.json`` holds the
numbers. ``--device cpu --quick`` runs the same code on a 16 x 16 grid, batch 2, 8 frames,
``size=tiny``, a few training steps: what the test suite checks in seconds.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import platform
import subprocess
import sys
import time
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_flatten

REPO = Path(__file__).resolve().parents[1]
MODELS = ("double_prong", "prednet", "predrnnpp", "mim")
RTOL = 1e-4
"""CUDA against CPU evaluation: the largest relative difference of a metric allowed."""
ATOL = 1e-6
"""... or absolute (metrics near 0: dynamic MSEs of 1e-5)."""
PAPER_TEST_WINDOWS = 1071
"""Test windows of the projection: the paper's count (paper, IV-B), for lack of the dataset's."""


def log(msg: str, out: list[str]) -> None:
    """Print ``msg`` and keep it for ``gpu_check.txt``."""
    print(msg, flush=True)
    out.append(msg)


# ------------------------------------------------------------------------------ memory


class LiveBytes(TorchDispatchMode):
    """Peak of the bytes of live tensor storages created while active (any device).

    Every tensor an operation returns is counted once per storage, until the storage is freed
    (a weak reference on it); views and in-place results add nothing. ``peak`` is the most
    bytes alive at once, what a GPU's allocator would have to hold, without its rounding,
    fragmentation and library workspaces (cuDNN). Tensors made before it started (parameters,
    the batch) are not counted.
    """

    def __init__(self) -> None:
        super().__init__()
        self.live = 0
        self.peak = 0
        self._seen: dict[int, int] = {}

    def _track(self, t: torch.Tensor) -> None:
        st = t.untyped_storage()
        key = id(st)
        if key in self._seen:
            return
        n = st.nbytes()
        self._seen[key] = n
        self.live += n
        self.peak = max(self.peak, self.live)

        def free(key: int = key, n: int = n) -> None:
            if self._seen.pop(key, None) is not None:
                self.live -= n

        weakref.finalize(st, free)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        for t in tree_flatten(out)[0]:
            if isinstance(t, torch.Tensor) and t.device.type != "meta":
                self._track(t)
        return out


@contextlib.contextmanager
def saved_tensor_bytes() -> Iterator[dict[str, int]]:
    """Sum of the unique storages autograd saves for the backward pass while active.

    Yields a dict whose ``bytes`` is filled in as the forward pass runs. Tensors saved inside
    a checkpointed region are the checkpoint's, not counted here.
    """
    seen: dict[int, int] = {}
    acc = {"bytes": 0}

    def pack(t: torch.Tensor) -> torch.Tensor:
        st = t.untyped_storage()
        if st.data_ptr() not in seen:
            seen[st.data_ptr()] = st.nbytes()
            acc["bytes"] += st.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        yield acc


# ------------------------------------------------------------------------ the networks


def compose(overrides: list[str]):
    """The training config of ``dpocc.train`` composed from ``dpocc/conf`` with ``overrides``."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from dpocc.conf import CONF_MODULE

    GlobalHydra.instance().clear()
    with initialize_config_module(CONF_MODULE, version_base="1.3"):
        return hydra_compose("train", overrides=overrides)


_COMPOSED: dict[tuple, Any] = {}


def build_module(model: str, size: str, grid: int, frames: int, stage: str, checkpoint: bool):
    """The ``OccupancyForecaster`` that ``dpocc.train`` builds for ``model`` (``experiment=
    paper``), ``size``, ``stage``, on a ``grid x grid`` grid of ``frames``-frame windows."""
    import hydra
    from omegaconf import OmegaConf, open_dict

    key = (model, size, stage, frames)
    if key not in _COMPOSED:
        _COMPOSED[key] = compose(
            [
                f"model={model}",
                f"size={size}",
                "experiment=paper",
                f"stage={stage}",
                f"stage.sequence_length={frames}",
            ]
        )
    cfg = OmegaConf.create(OmegaConf.to_container(_COMPOSED[key]))  # a copy, interpolations kept
    with open_dict(cfg):
        cfg.model.checkpoint = checkpoint  # what model.checkpoint=... on the command line sets
        for k in ("height", "width"):  # MIM's per-cell weights follow the grid
            if k in cfg.model:
                cfg.model[k] = grid
    return hydra.utils.instantiate(cfg.module, _recursive_=False), cfg


def random_batch(batch: int, frames: int, grid: int, device: torch.device) -> dict:
    """eOGM-like masses ``(B, T, 2, H, W)`` (10 % occupied, 63 % free) and a 2 % dynamic mask
    ``(B, T, H, W)``."""
    g = torch.Generator().manual_seed(0)
    occ = (torch.rand(batch, frames, grid, grid, generator=g) < 0.1).float() * 0.95
    free = (1 - occ / 0.95) * (torch.rand(batch, frames, grid, grid, generator=g) < 0.7) * 0.95
    mask = (torch.rand(batch, frames, grid, grid, generator=g) < 0.02).float()
    return {"masses": torch.stack([occ, free], dim=2).to(device), "mask": mask.to(device)}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def measure_step(
    module, batch: dict, device: torch.device, repeats: int, train: bool = True
) -> dict[str, Any]:
    """Seconds of one training step (``train``) or evaluation forward pass, best of
    ``repeats`` after a warm-up, and its peak memory in bytes (see the module docstring)."""
    module.to(device).train(train)
    opt = module.configure_optimizers() if train else None
    if isinstance(opt, dict):
        opt = opt["optimizer"]
    autocast = torch.autocast(device.type, dtype=torch.bfloat16)

    def step() -> None:
        if train:
            with autocast:
                loss, _ = module._loss(batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        else:
            with torch.no_grad(), autocast:
                module.predict_masses(batch)

    step()  # warm-up: cuDNN algorithms, allocations, Adam's state
    _sync(device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        _sync(device)
        best = min(best, time.perf_counter() - t0)
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated()
        step_peak = peak - base
    else:
        with LiveBytes() as live:
            step()
        peak = step_peak = live.peak
    return {"seconds": best, "peak_bytes": int(peak), "step_peak_bytes": int(step_peak)}


# --------------------------------------------------------------------------- data, train


def write_dataset(root: Path, grid: int, frames: int, segments: int, seq: int) -> Path:
    """Shards of squares moving across a partly unknown area (``dpocc.shards``): masses
    ``(frames, 2, grid, grid)`` float16, the squares as the dynamic mask."""
    from dpocc.shards import build_manifest, write_manifest, write_segment

    rng = np.random.default_rng(0)
    records = []
    for s in range(segments):
        masses = np.zeros((frames, 2, grid, grid), np.float32)
        mask = np.zeros((frames, grid, grid), np.uint8)
        masses[:, 1] = 0.95
        masses[:, 1, :, : grid // 4] = 0.0  # an unknown strip
        side = max(2, grid // 16)
        squares = [(int(rng.integers(1, grid - side - 1)), int(rng.integers(1, 3))) for _ in "ab"]
        for t in range(frames):
            for k, (row, speed) in enumerate(squares):
                col = (2 + 5 * k + speed * t) % (grid - side)
                masses[t, 0, row : row + side, col : col + side] = 0.95
                masses[t, 1, row : row + side, col : col + side] = 0.0
                mask[t, row : row + side, col : col + side] = 1
        poses = np.broadcast_to(np.eye(4), (frames, 4, 4))
        records.append(
            write_segment(
                root,
                f"gpucheck-{s:03d}",
                masses.astype(np.float16),
                mask,
                timestamps=[t * 100_000 for t in range(frames)],
                poses=poses,
                segment_hash="gpucheck",
            )
        )
    manifest = build_manifest(
        records,
        settings={"gpu_check": True},
        segment_hash="gpucheck",
        grid={"height": grid, "width": grid, "resolution": 1 / 3},
        dataset={
            "sequence_length": seq,
            "split": {"seed": 0, "fractions": {"train": 0.6, "val": 0.2, "test": 0.2}},
            "val": {"stride": seq},
        },
    )
    write_manifest(root, manifest)
    return root


def _dd_hh_mm_ss(seconds: int) -> str:
    """Lightning's ``max_time`` string ``DD:HH:MM:SS`` of ``seconds``."""
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    d, h = divmod(h, 24)
    return f"{d:02d}:{h:02d}:{m:02d}:{s:02d}"


def train_run(args, data: Path, run_dir: Path, accelerator: str) -> dict[str, Any]:
    """``dpocc.train.train`` of the double prong; its step losses from the CSV log."""
    import csv

    from dpocc.train import train

    overrides = [
        "model=double_prong",
        f"size={args.size}",
        "experiment=paper",
        f"data.root={data}",
        f"run_dir={run_dir}",
        f"stage.sequence_length={args.frames}",
        f"data.batch_size={args.batch}",
        f"data.samples_per_epoch={args.batch * args.train_steps_per_epoch}",
        "data.val_limit=4",
        "data.num_workers=0",
        "stage.max_epochs=1000"
        if args.train_epochs is None
        else f"stage.max_epochs={args.train_epochs}",
        "logger=all",  # logger=csv alone fails in on_fit_start (log_hyperparams)
        "~callbacks.progress",
        "+trainer.enable_progress_bar=false",
        "+trainer.enable_model_summary=false",
        "test_after_fit=false",
        "figure_every_n_epochs=0",
        "trainer.log_every_n_steps=1",
        "trainer.num_sanity_val_steps=0",
        f"+trainer.max_time={_dd_hh_mm_ss(args.train_seconds)}",
        "threads=auto",
    ]
    if accelerator == "cpu":
        overrides += ["trainer.accelerator=cpu", "trainer.precision=32-true"]
    if args.quick:
        overrides += ["stage.lr=3e-3"]  # a few steps of a tiny network: a visible fall
    t0 = time.perf_counter()
    summary = train(compose(overrides), overrides=overrides)
    seconds = time.perf_counter() - t0
    losses = []
    with open(run_dir / "csv" / "metrics.csv") as fh:
        for row in csv.DictReader(fh):
            if row.get("train/loss_step"):
                losses.append(float(row["train/loss_step"]))
    return {"seconds": seconds, "steps": summary["global_step"], "losses": losses}


MIN_JUDGED_STEPS = 20
"""The loss must fall over a training of at least this many steps (fewer: too noisy to tell)."""


def loss_trend(losses: list[float]) -> dict[str, Any]:
    """Mean step loss of the first and the last fifth of ``losses``; ``falls`` when the last is
    lower, ``judged`` when there are :data:`MIN_JUDGED_STEPS` steps (batches differ: a few
    steps tell nothing)."""
    k = max(1, len(losses) // 5)
    first = float(np.mean(losses[:k])) if losses else math.nan
    last = float(np.mean(losses[-k:])) if losses else math.nan
    return {
        "k": k,
        "first": first,
        "last": last,
        "falls": bool(last < first),
        "judged": len(losses) >= MIN_JUDGED_STEPS,
    }


def compare_evaluations(a: dict, b: dict) -> dict[str, Any]:
    """Largest absolute and relative differences of every metric (mean and per step)."""
    from dpocc.metrics import METRIC_NAMES

    out: dict[str, Any] = {}
    for name in METRIC_NAMES:
        x = np.array([a[name]["mean"], *a[name]["per_step"]], dtype=np.float64)
        y = np.array([b[name]["mean"], *b[name]["per_step"]], dtype=np.float64)
        ok = ~(np.isnan(x) & np.isnan(y))
        d = np.abs(x[ok] - y[ok])
        rel = d / np.maximum(np.abs(y[ok]), 1e-30)
        out[name] = {
            "max_abs": float(d.max(initial=0.0)),
            "max_rel": float(rel.max(initial=0.0)),
            "ok": bool(np.all((d <= ATOL) | (rel <= RTOL))),
            "mean_a": a[name]["mean"],
            "mean_b": b[name]["mean"],
        }
    return out


# ------------------------------------------------------------------------------- parts


def cuda_tests(out: list[str]) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "not slow", "tests/test_metrics.py"]
    cmd += ["tests/test_train.py", "-k", "cuda or every_experiment_config"]
    res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    last = (res.stdout.strip().splitlines() or ["(no output)"])[-1]
    log(f"cuda-tests  {'PASS' if res.returncode == 0 else 'FAIL'}  {last}", out)
    return {"returncode": res.returncode, "summary": last}


def gib(n: float) -> str:
    """Bytes as GiB, or MiB below 1 GiB."""
    return f"{n / 2**30:.2f} GiB" if n >= 2**30 else f"{n / 2**20:.1f} MiB"


_CHECKPOINT: dict[str, bool] = {}


def config_checkpoint(model: str) -> bool:
    """``model.checkpoint`` of ``dpocc/conf/model/<model>.yaml``."""
    if model not in _CHECKPOINT:
        _CHECKPOINT[model] = bool(compose([f"model={model}"]).model.checkpoint)
    return _CHECKPOINT[model]


def network_steps(args, device: torch.device, out: list[str]) -> dict[str, Any]:
    results: dict[str, Any] = {}
    batch = random_batch(args.batch, args.frames, args.grid, device)
    for model in args.models:
        res: dict[str, Any] = {}
        default_ckpt = config_checkpoint(model)
        cases: list[tuple[str, bool | None, bool]] = [
            ("one_step", False, True),
            ("one_step", True, True),
            ("recursive", None, True),  # None: the config's checkpointing
            ("eval", None, False),
        ]
        for stage, ckpt, train in cases:
            st = "one_step" if stage == "eval" else stage
            use = default_ckpt if ckpt is None else ckpt
            module, _ = build_module(model, args.size, args.grid, args.frames, st, use)
            if stage == "eval":
                module.configure_evaluation(5 if args.frames > 5 else None)
            key = f"{stage}/checkpoint={'on' if use else 'off'}"
            try:
                r = measure_step(module, batch, device, args.repeats, train=train)
            except torch.OutOfMemoryError as e:
                r = {"error": f"out of memory: {str(e).splitlines()[0]}"}
            finally:
                del module
                if device.type == "cuda":
                    torch.cuda.empty_cache()
            r["parameters_checkpoint"] = use
            res[key] = r
            what = "eval forward" if stage == "eval" else f"train step, {stage}"
            head = f"step  {model:12s} {what:22s} checkpoint={'on ' if use else 'off'}"
            if "error" in r:
                log(f"{head}  {r['error']}", out)
            else:
                log(f"{head}  {r['seconds']:8.3f} s  peak {gib(r['peak_bytes'])}", out)
        results[model] = res
    return results


def projection(args, steps: dict[str, Any], out: list[str]) -> dict[str, Any]:
    """Seconds of `make paper`'s trainings and evaluations from the measured step times."""
    from omegaconf import OmegaConf

    import dpocc.conf

    pipe = OmegaConf.load(Path(dpocc.conf.__file__).parent / "pipeline" / "paper.yaml")
    cfg = compose(["experiment=paper"])
    epochs = int(cfg.stage.max_epochs)
    batch = int(cfg.data.batch_size)
    train_steps = math.ceil(int(cfg.data.samples_per_epoch) / batch)
    val_batches = math.ceil(int(cfg.data.val_limit) / batch)
    test_batches = math.ceil(PAPER_TEST_WINDOWS / batch)
    total = 0.0
    per: dict[str, Any] = {}
    for model in pipe.models:
        if model not in steps:
            continue
        s = steps[model]
        ckpt = "on" if config_checkpoint(model) else "off"
        one = s.get(f"one_step/checkpoint={ckpt}", {}).get("seconds")
        rec = s.get(f"recursive/checkpoint={ckpt}", {}).get("seconds")
        ev = s.get(f"eval/checkpoint={ckpt}", {}).get("seconds")
        if one is None or rec is None or ev is None:
            per[model] = None
            continue
        # two stages of epochs x (training steps + validation batches), then the test split
        # twice (after each stage's fit) and dpocc.evaluate once (the pipeline's evaluation)
        sec = epochs * train_steps * (one + rec) + 2 * epochs * val_batches * ev
        sec += 3 * test_batches * ev
        per[model] = sec
        total += sec
        log(f"projection  {model:12s} {sec / 3600:7.2f} h", out)
    log(
        f"projection  make paper (trainings + evaluations) {total / 3600:7.2f} h  "
        f"({len(pipe.models)} networks x 2 stages x {epochs} epochs x {train_steps} steps of "
        f"batch {batch}, {val_batches} validation batches per epoch, {test_batches} test "
        f"batches x 3; generation and report not included)",
        out,
    )
    return {"per_model_seconds": per, "total_seconds": total, "epochs": epochs,
            "train_steps_per_epoch": train_steps, "val_batches": val_batches,
            "test_batches": test_batches}  # fmt: skip


def memory_table(args, out: list[str]) -> dict[str, Any]:
    """Saved-tensor bytes and peak live bytes of one bf16 training step on the CPU at batch 1,
    on a ``g x g`` grid for each ``g`` of ``--memory-grids``, scaled to batch 16 at 128 x 128."""
    torch.set_num_threads(1)
    cpu = torch.device("cpu")
    res: dict[str, Any] = {}
    log("memory  model  checkpoint  grid  saved MB (batch 1)  peak MB (batch 1)  "
        "-> batch 16 at 128x128: saved GiB, peak GiB, params+grads+Adam GiB", out)  # fmt: skip
    for model in args.models:
        for ckpt in (False, True):
            for g in args.memory_grids:
                module, _ = build_module(model, "paper", g, 20, "one_step", ckpt)
                batch = random_batch(1, 20, g, cpu)
                module.train()
                with torch.autocast("cpu", dtype=torch.bfloat16):
                    with LiveBytes() as live, saved_tensor_bytes() as saved:
                        loss, _ = module._loss(batch)
                        loss.backward()
                n_params = sum(p.numel() for p in module.parameters())
                if model == "mim":  # per-cell peepholes grow with the grid
                    big, _ = build_module(model, "paper", 128, 20, "one_step", ckpt)
                    n_params = sum(p.numel() for p in big.parameters())
                scale = 16 * (128 * 128) / (g * g)
                state = n_params * 4 * 4  # fp32 weights, gradients, Adam's two moments
                r = {
                    "grid": g,
                    "saved_bytes_b1": saved["bytes"],
                    "peak_bytes_b1": live.peak,
                    "saved_bytes_b16_128": saved["bytes"] * scale,
                    "peak_bytes_b16_128": live.peak * scale,
                    "state_bytes_128": state,
                }
                res[f"{model}/checkpoint={'on' if ckpt else 'off'}/grid={g}"] = r
                big_saved, big_peak = r["saved_bytes_b16_128"], r["peak_bytes_b16_128"]
                log(
                    f"memory  {model:12s} {'on ' if ckpt else 'off'}  {g:3d}  "
                    f"{saved['bytes'] / 1e6:9.1f}  {live.peak / 1e6:9.1f}  ->  "
                    f"{big_saved / 2**30:6.2f}  {big_peak / 2**30:6.2f}  {state / 2**30:5.2f}",
                    out,
                )
    return res


def memory_fit(table: dict[str, Any], out: list[str]) -> dict[str, Any]:
    """Fit ``bytes = fixed + per_cell * H * W`` (batch 1) through the two smallest grids of
    each case and evaluate it at batch 16 on 128 x 128: ``fixed + 16 * per_cell * 128**2``.
    ``fixed`` is what does not grow with the grid (autocast's bf16 copies of the weights)."""
    fits: dict[str, Any] = {}
    cases = sorted({k.rsplit("/grid=", 1)[0] for k in table})
    for case in cases:
        rows = sorted((v for k, v in table.items() if k.startswith(case + "/grid=")),
                      key=lambda r: r["grid"])[:2]  # fmt: skip
        if len(rows) < 2:
            continue
        a, b = rows
        fit = {}
        for what in ("saved", "peak"):
            ya, yb = a[f"{what}_bytes_b1"], b[f"{what}_bytes_b1"]
            per_cell = (yb - ya) / (b["grid"] ** 2 - a["grid"] ** 2)
            fixed = ya - per_cell * a["grid"] ** 2
            fit[what] = fixed + 16 * per_cell * 128**2
        fit["state"] = a["state_bytes_128"]
        fits[case] = fit
        log(
            f"memory-fit  {case:28s} batch 16 at 128x128: saved {fit['saved'] / 2**30:6.2f} GiB"
            f"  peak {fit['peak'] / 2**30:6.2f} GiB  + weights, gradients, Adam "
            f"{fit['state'] / 2**30:5.2f} GiB",
            out,
        )
    return fits


# -------------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default=None, help="cuda or cpu (default: cuda if there is one)")
    p.add_argument("--quick", action="store_true", help="tiny sizes: 16 x 16, batch 2, 8 frames")
    p.add_argument("--out", type=Path, default=Path("outputs/gpu_check"))
    p.add_argument("--data", type=Path, help="a dataset for the training (default: synthetic)")
    p.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    p.add_argument("--train-seconds", type=int, default=None, help="default 120 (quick: 20)")
    p.add_argument("--repeats", type=int, default=2, help="timed steps per case, best kept")
    p.add_argument("--skip", nargs="*", default=[], choices=["tests", "steps", "train", "evaluate"])
    p.add_argument("--memory", action="store_true", help="only the CPU saved-tensor table")
    p.add_argument("--memory-grids", type=int, nargs="+", default=[32, 64])
    args = p.parse_args(argv)
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if device.type == "cuda" and not torch.cuda.is_available():
        p.error("--device cuda: torch sees no CUDA device (torch.cuda.is_available() is False)")
    if args.quick:
        args.grid, args.batch, args.frames, args.size = 16, 2, 8, "tiny"
        args.train_steps_per_epoch, args.train_epochs = 4, 3
        args.repeats = 1
        train_seconds = 20
    else:
        args.grid, args.batch, args.frames, args.size = 128, 16, 20, "paper"
        args.train_steps_per_epoch, args.train_epochs = 16, None
        train_seconds = 120
    args.train_seconds = args.train_seconds or train_seconds
    if device.type == "cpu":
        torch.set_num_threads(1)  # one thread: no stall beside other processes (docs/models.md)
    args.out.mkdir(parents=True, exist_ok=True)
    out: list[str] = []
    record: dict[str, Any] = {
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "quick": args.quick,
        "grid": args.grid, "batch": args.batch, "frames": args.frames, "size": args.size,
    }  # fmt: skip
    t_start = time.perf_counter()
    log(f"gpu-check on {device} ({record['device_name']}), torch {torch.__version__}", out)
    if device.type == "cuda":
        total = torch.cuda.get_device_properties(device).total_memory
        record["device_memory_bytes"] = total
        log(f"device memory {gib(total)}", out)
    if args.memory:
        log("memory lines: one bf16-autocast training step on the CPU at batch 1 x 20 frames; "
            "saved = bytes autograd saves (unique storages), peak = most tensor bytes alive at "
            "once, both scaled by batch and grid area to batch 16 at 128 x 128", out)  # fmt: skip
        record["memory"] = memory_table(args, out)
        record["memory_fit"] = memory_fit(record["memory"], out)
        _write(args.out, record, out)
        return 0
    log(
        "lines: cuda-tests = the CUDA tests' result; step = one training step (forward, loss, "
        f"backward, Adam) of batch {args.batch} x {args.frames} frames x 2 x {args.grid} x "
        f"{args.grid}, bf16 autocast, channels-last, size={args.size}: best seconds of "
        f"{args.repeats}, peak memory of the step; train = dpocc.train of the double prong; "
        "evaluate = dpocc.evaluate on the device against the CPU; projection = make paper's "
        "wall time from the step times",
        out,
    )
    ok = True
    if "tests" not in args.skip:
        if device.type == "cuda":
            record["cuda_tests"] = cuda_tests(out)
            ok &= record["cuda_tests"]["returncode"] == 0
        else:
            log("cuda-tests  SKIP  not on CUDA", out)
    if "steps" not in args.skip:
        record["steps"] = network_steps(args, device, out)
        record["projection"] = projection(args, record["steps"], out)
    if "train" not in args.skip:
        data = args.data
        if data is None:
            data = args.out / "data"
            if not (data / "manifest.json").is_file():
                write_dataset(data, args.grid, 3 * args.frames, 10, args.frames)
        run_dir = args.out / f"train-{time.strftime('%Y%m%d-%H%M%S')}"
        tr = train_run(args, data, run_dir, "gpu" if device.type == "cuda" else "cpu")
        record["train"] = {**tr, "run_dir": str(run_dir)}
        trend = loss_trend(tr["losses"])
        record["train"].update(trend)
        if trend["judged"]:
            ok &= trend["falls"]
            verdict = "PASS (falls)" if trend["falls"] else "FAIL (does not fall)"
        else:
            verdict = f"not judged: fewer than {MIN_JUDGED_STEPS} steps"
        k = trend["k"]
        log(
            f"train  double_prong  {tr['steps']} steps in {tr['seconds']:.1f} s: mean training "
            f"loss of the first {k} steps {trend['first']:.5g}, of the last {k} "
            f"{trend['last']:.5g}  {verdict}",
            out,
        )
        if "evaluate" not in args.skip:
            record["evaluate"] = evaluate_both(run_dir, device, out)
            ok &= all(v["ok"] for v in record["evaluate"]["differences"].values())
    record["seconds"] = time.perf_counter() - t_start
    record["ok"] = bool(ok)
    log(f"gpu-check {'PASS' if ok else 'FAIL'} in {record['seconds']:.0f} s; record: "
        f"{args.out / 'gpu_check.json'}", out)  # fmt: skip
    _write(args.out, record, out)
    return 0 if ok else 1


def evaluate_both(run_dir: Path, device: torch.device, out: list[str]) -> dict[str, Any]:
    """``evaluate_run`` on ``device`` (fp32, TF32 off) and on the CPU; their differences."""
    from dpocc.evaluate import evaluate_run

    acc = "gpu" if device.type == "cuda" else "cpu"
    tf32 = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32)
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    try:
        on_device = evaluate_run(run_dir, checkpoint="last", accelerator=acc, precision="32-true")
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = tf32
    on_cpu = evaluate_run(run_dir, checkpoint="last", accelerator="cpu")
    diffs = compare_evaluations(on_device, on_cpu)
    for name, d in diffs.items():
        log(
            f"evaluate  {name:16s} {device.type} {d['mean_a']:.6g}  cpu {d['mean_b']:.6g}  "
            f"max |diff| {d['max_abs']:.2e}  max rel {d['max_rel']:.2e}  "
            f"{'PASS' if d['ok'] else 'FAIL'} (rtol {RTOL:g} or atol {ATOL:g})",
            out,
        )
    return {"differences": diffs}


def _write(out_dir: Path, record: dict, lines: list[str]) -> None:
    (out_dir / "gpu_check.json").write_text(json.dumps(record, indent=2, default=float))
    (out_dir / "gpu_check.txt").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
