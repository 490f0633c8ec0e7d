"""Generate an eOGM dataset from a Frame source: ``python -m dpocc.generate`` (Hydra).

Examples::

    python -m dpocc.generate                                  # dpocc/conf/generate.yaml defaults
    python -m dpocc.generate source.num_segments=4 grid=small out_dir=data/sim-small workers=2
    python -m dpocc.generate overwrite=true                   # regenerate everything

Each segment of the source runs through the eOGM pipeline (:mod:`dpocc.eogm`) with one filter
over the whole segment, and is written as shards (:mod:`dpocc.shards`). Finished segments of an
earlier, interrupted run with the same settings are checked and skipped; the manifest (splits,
windows, statistics) is written last. Segments run in parallel in ``workers`` spawned processes
(0: in this process); the output does not depend on the number of workers. Workers end with
the process that started them, even when it is killed (``kill -9``).

A split left without windows (e.g. no run of frames with moving objects long enough for a
training window) is reported with a warning and the numbers; ``dpocc.train`` refuses such a
dataset before any work. A config or data error prints one line on stderr (exit status 1);
``HYDRA_FULL_ERROR=1`` shows the traceback.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import multiprocessing
import os
import sys
import threading
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dpocc.eogm import EogmConfig, GridSpec, process_segment
from dpocc.errors import ConfigError, one_line_errors
from dpocc.shards import (
    FORMAT_VERSION,
    MANIFEST_NAME,
    SEGMENT_RECORD,
    SEGMENTS_DIR,
    SPLITS,
    ShardError,
    build_manifest,
    check_segment,
    config_hash,
    empty_splits,
    read_segment_record,
    remove_stale_temporaries,
    segment_dir_name,
    settings_diff,
    write_manifest,
    write_segment,
)

__all__ = ["DEFAULT_DATASET", "generate", "generate_dataset", "main"]

DEFAULT_DATASET: dict[str, Any] = {
    "sequence_length": 20,
    "split": {"seed": 0, "fractions": {"train": 0.7, "val": 0.1, "test": 0.2}},
    "train": {"stride": 1, "min_run": None},
    "val": {"stride": 1},
    "test": {"stride": None},
}


def _segment_job(
    source: Any,
    name: str,
    grid: dict[str, Any],
    eogm: dict[str, Any],
    out_dir: str,
    segment_hash: str,
    settings: dict[str, Any],
) -> dict[str, Any]:
    """Process and write one segment (runs in a worker process or in-process)."""
    arrays = process_segment(
        source.frames(name), GridSpec.from_config(grid), EogmConfig.from_config(eogm)
    )
    stats = {k: v for k, v in arrays.stats.items() if k != "mask_cells"}
    record = write_segment(
        out_dir,
        name,
        arrays.masses,
        arrays.mask,
        timestamps=arrays.timestamps.tolist(),
        poses=arrays.poses,
        segment_hash=segment_hash,
        settings=settings,
        stats=stats,
    )
    return record


def _init_worker(parent: int) -> None:
    import torch

    torch.set_num_threads(1)
    _die_with_parent(parent)


def _die_with_parent(parent: int, poll_s: float = 0.2) -> None:
    """End this worker process when its parent ``parent`` ends, even on ``kill -9``.

    On Linux the kernel sends SIGKILL at the parent's death (``prctl(PR_SET_PDEATHSIG)``); on
    any system a daemon thread also exits the process once its parent id changes (re-parented).
    A worker killed mid-segment leaves only a temporary directory, removed by the next run.
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    if os.getppid() != parent:  # died before prctl took effect
        os._exit(1)
    threading.Thread(target=watch, name="dpocc-parent-watch", daemon=True).start()


def _check_dataset_settings(dataset: Mapping[str, Any]) -> dict[str, Any]:
    merged = json.loads(json.dumps(DEFAULT_DATASET))
    for key, value in dict(dataset or {}).items():
        if key not in merged:
            raise ConfigError(f"dataset: unknown key {key!r}; expected some of {sorted(merged)}")
        if isinstance(merged[key], dict):
            value = dict(value or {})
            unknown = sorted(set(value) - set(merged[key]))
            if unknown:
                raise ConfigError(
                    f"dataset.{key}: unknown key(s) {unknown}; expected some of "
                    f"{sorted(merged[key])}"
                )
            merged[key].update(value)
        else:
            merged[key] = value
    length = merged["sequence_length"]
    if not isinstance(length, int) or isinstance(length, bool) or length < 1:
        raise ConfigError(f"dataset.sequence_length must be a positive integer, got {length!r}")
    merged["split"]["fractions"] = dict(merged["split"]["fractions"])
    return merged


def _progress(enabled: bool):
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("segments"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        disable=not enabled,
        transient=False,
    )


def generate_dataset(
    source: Any,
    out_dir: str | Path,
    *,
    grid: GridSpec,
    eogm: EogmConfig,
    dataset: Mapping[str, Any] | None = None,
    source_settings: Mapping[str, Any] | None = None,
    workers: int = 0,
    overwrite: bool = False,
    progress: bool = False,
) -> dict[str, Any]:
    """Generate (or complete) a dataset.

    Args:
        source: a Frame source (``segment_names()``, ``frames(name)``); picklable when
            ``workers > 0``.
        out_dir: dataset directory.
        grid: the eOGM grid.
        eogm: pipeline settings.
        dataset: sequence length, split fractions / seed and window strides (see
            :data:`DEFAULT_DATASET`; missing keys take those values).
        source_settings: JSON-ready description of the source (its config), part of the
            settings hash: a dataset is only resumed with the same source settings.
        workers: worker processes (spawned); 0 processes the segments in this process.
        overwrite: regenerate every segment and the manifest.
        progress: show a rich progress bar (on stderr).

    Returns:
        A summary: ``out_dir``, ``manifest`` (path), ``segments``, ``generated``, ``skipped``,
        ``frames``, ``windows`` (per split), ``stats`` (dataset totals).

    Raises:
        ShardError: when the directory holds a manifest or segments made with other settings
            (and ``overwrite`` is false).
        RuntimeError: when a segment fails; the segments finished so far are kept.
    """
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 0:
        raise ConfigError(f"workers must be a non-negative integer, got {workers!r}")
    dataset = _check_dataset_settings(dataset or {})
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(root)
    names = [str(n) for n in source.segment_names()]
    if not names:
        raise ConfigError("the source has no segments (check its config: source.*)")
    if len(set(names)) != len(names):
        raise ValueError("the source lists a segment name twice")
    seg_settings = {
        "format_version": FORMAT_VERSION,
        "grid": grid.to_dict(),
        "eogm": eogm.to_dict(),
        "source": json.loads(json.dumps(dict(source_settings or {}), default=str)),
    }
    segment_hash = config_hash(seg_settings)
    settings = {**seg_settings, "dataset": dataset}
    manifest_path = root / MANIFEST_NAME
    if overwrite:
        manifest_path.unlink(missing_ok=True)
    elif manifest_path.exists():
        try:
            old = json.loads(manifest_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ShardError(
                f"{manifest_path}: unreadable manifest ({exc}); use overwrite=true"
            ) from None
        if old.get("config_hash") != config_hash(settings):
            raise ShardError(
                f"{manifest_path}: the dataset was made with other settings "
                f"({settings_diff(old.get('settings', {}), settings)}); use overwrite=true or "
                f"another out_dir"
            )

    records: dict[str, dict[str, Any]] = {}
    todo: list[str] = []
    for name in names:
        rec = None if overwrite else read_segment_record(root, name)
        if rec is None:
            todo.append(name)
            continue
        if rec.get("segment_hash") != segment_hash:
            path = root / SEGMENTS_DIR / segment_dir_name(name) / SEGMENT_RECORD
            old_settings = rec.get("settings", {})
            raise ShardError(
                f"{path}: segment {name!r} was made with other settings "
                f"({settings_diff(old_settings, seg_settings)}); use overwrite=true or another "
                f"out_dir"
            )
        try:
            check_segment(root, rec)
        except ShardError as exc:
            warnings.warn(f"regenerating a broken segment: {exc}", stacklevel=2)
            todo.append(name)
            continue
        records[name] = rec

    job_args = (grid.to_dict(), eogm.to_dict(), str(root), segment_hash, seg_settings)
    with _progress(progress) as bar:
        task = bar.add_task("eOGMs", total=len(names), completed=len(names) - len(todo))
        if workers == 0:
            for name in todo:
                bar.update(task, description=f"eOGMs {name}")
                try:
                    records[name] = _segment_job(source, name, *job_args)
                except Exception as exc:
                    raise RuntimeError(f"segment {name!r} failed: {exc}") from exc
                bar.advance(task)
        elif todo:
            ctx = multiprocessing.get_context("spawn")
            with cf.ProcessPoolExecutor(
                max_workers=min(workers, len(todo)),
                mp_context=ctx,
                initializer=_init_worker,
                initargs=(os.getpid(),),
            ) as pool:
                futures = {pool.submit(_segment_job, source, n, *job_args): n for n in todo}
                try:
                    for fut in cf.as_completed(futures):
                        name = futures[fut]
                        try:
                            records[name] = fut.result()
                        except Exception as exc:
                            raise RuntimeError(f"segment {name!r} failed: {exc}") from exc
                        bar.advance(task)
                except BaseException:
                    for f in futures:
                        f.cancel()
                    raise
        bar.update(task, description="eOGMs")

    manifest = build_manifest(
        [records[n] for n in names],
        settings=settings,
        segment_hash=segment_hash,
        grid=grid.to_dict(),
        dataset=dataset,
    )
    path = write_manifest(root, manifest)
    empty = empty_splits(manifest)
    for split, reason in empty.items():
        refused = " (dpocc.train refuses a dataset without it)" if split != "test" else ""
        warnings.warn(f"{root}: the {split} split has no windows{refused}: {reason}", stacklevel=2)
    return {
        "out_dir": str(root),
        "manifest": str(path),
        "segments": len(names),
        "generated": len(todo),
        "skipped": len(names) - len(todo),
        "frames": int(sum(r["frames"] for r in records.values())),
        "windows": dict(manifest["counts"]),
        "empty_splits": empty,
        "stats": manifest["stats"],
    }


def print_summary(summary: Mapping[str, Any], file: Any = None) -> None:
    """Print a generation summary as rich tables."""
    from rich.console import Console
    from rich.table import Table

    console = Console(file=file or sys.stdout)
    st = summary["stats"]
    t = Table(title=f"dataset {summary['out_dir']}", show_header=False)
    t.add_row(
        "segments",
        f"{summary['segments']} ({summary['generated']} generated, "
        f"{summary['skipped']} already done)",
    )
    t.add_row("frames", str(summary["frames"]))
    empty = summary.get("empty_splits", {})
    for split in SPLITS:
        n = str(summary["windows"][split])
        t.add_row(f"{split} windows", f"[bold red]{n}: {empty[split]}[/]" if split in empty else n)
    frames = max(int(st.get("frames", 0)), 1)
    t.add_row(
        "frames with moving objects",
        f"{st.get('mask_frames', 0)} ({100.0 * st.get('mask_frames', 0) / frames:.1f} %)",
    )
    t.add_row("distinct moving tracks (sum over segments)", str(st.get("moving_tracks", 0)))
    console.print(t)
    m = Table(title="moving objects (object-frames)")
    m.add_column("type")
    m.add_column("labelled", justify="right")
    m.add_column("moving", justify="right")
    m.add_column("share", justify="right")
    for kind, n in st.get("object_frames", {}).items():
        moving = st.get("moving_object_frames", {}).get(kind, 0)
        share = f"{100.0 * moving / n:.1f} %" if n else "-"
        m.add_row(kind, str(n), str(moving), share)
    console.print(m)
    console.print(f"manifest: {summary['manifest']}")


def generate(cfg: Any) -> dict[str, Any]:
    """Run a generation from a composed config (``dpocc/conf/generate.yaml``)."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    container = OmegaConf.to_container(cfg, resolve=True)
    for key in ("source", "grid", "eogm", "out_dir"):
        if container.get(key) is None:
            raise ConfigError(f"generate: the config has no {key!r} (see dpocc/conf/generate.yaml)")
    try:
        grid = GridSpec.from_config(container["grid"])
        eogm = EogmConfig.from_config(container["eogm"])
    except ValueError as exc:  # a bad value of grid.* or eogm.*
        raise ConfigError(str(exc)) from exc
    source = instantiate(cfg.source, _convert_="all")
    summary = generate_dataset(
        source,
        container["out_dir"],
        grid=grid,
        eogm=eogm,
        dataset=container.get("dataset"),
        source_settings=container["source"],
        workers=int(container.get("workers", 0)),
        overwrite=bool(container.get("overwrite", False)),
        progress=bool(container.get("progress", True)),
    )
    print_summary(summary)
    return summary


def main() -> None:
    """Console entry point (``dpocc-generate`` / ``python -m dpocc.generate``)."""
    _hydra_main()


def _hydra_entry(cfg: Any) -> None:
    with one_line_errors("dpocc.generate"):
        generate(cfg)


def _hydra_main() -> None:
    import hydra

    from dpocc.cli import CONF_PATH

    hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="generate")(_hydra_entry)()


if __name__ == "__main__":
    main()
