"""Generate an eOGM dataset from a Frame source: ``python -m dpocc.generate`` (Hydra).

Examples::

    python -m dpocc.generate                                  # the defaults (dpocc.schema)
    python -m dpocc.generate source.num_segments=4 grid=small out_dir=data/sim-small workers=2
    python -m dpocc.generate overwrite=true                   # regenerate everything
    python -m dpocc.generate source.num_segments=100 shard=0/4   # job 0 of 4 (also 1/4, 2/4, 3/4)
    python -m dpocc.generate source.num_segments=100 merge=true  # then: the manifest

Each segment of the source runs through the eOGM pipeline (:mod:`dpocc.eogm`) with one filter
over the whole segment, and is written as shards (:mod:`dpocc.shards`). Finished segments of an
earlier, interrupted run with the same settings are checked and skipped; the manifest (splits,
windows, statistics) is written last. Segments run in parallel in ``workers`` spawned processes
(0: in this process); the output does not depend on the number of workers. Workers end with
the process that started them, even when it is killed (``kill -9``).

One generation can be split across jobs (a SLURM array, a multirun; docs/cluster.md,
"Generating a dataset on many machines") that share ``out_dir``: ``shard=i/n`` makes this job
the ``i``-th of ``n`` (0-based); it takes the segments whose index in the source's order is ``i``
modulo ``n``, resumes as above, writes those segments only (no manifest) and prints the command
that finishes the dataset: the same overrides without ``shard``, with ``merge=true``. That merge
generates nothing: it checks that every segment of the configuration is there, sound and made with
the same settings (the segment settings hash of ``segment.json``), refuses in one line naming the
missing, mismatching or broken segments, and writes the manifest, byte for byte the one a single
run writes. A manifest is only ever written by a run that holds every segment (an unsplit run or
the merge), atomically.

A full disk or a read-only ``out_dir`` (in this process or in a worker) ends the run with one
line on stderr naming the path that failed, how many segments are finished and kept, and that the
same command resumes once space is freed (or the directory is writable); the failed segment
leaves no temporary files (:mod:`dpocc.atomic`, :func:`dpocc.shards.write_segment`).

A split left without windows (e.g. no run of frames with moving objects long enough for a
training window) is reported with a warning and the numbers; ``dpocc.train`` refuses such a
dataset before any work. A config or data error prints one line on stderr (exit status 1);
``HYDRA_FULL_ERROR=1`` shows the traceback.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
import multiprocessing
import os
import re
import shlex
import sys
import threading
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dpocc.atomic import StorageError, storage_advice, storage_errors
from dpocc.eogm import EogmConfig, GridSpec, process_segment
from dpocc.errors import ConfigError, one_line_errors
from dpocc.schema import DatasetConfig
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

__all__ = [
    "DEFAULT_DATASET",
    "generate",
    "generate_dataset",
    "main",
    "merge_command",
    "parse_shard",
    "shard_segments",
]

DEFAULT_DATASET: dict[str, Any] = dataclasses.asdict(DatasetConfig())
"""The dataset settings a call of :func:`generate_dataset` leaves out (:class:`DatasetConfig`)."""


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


def parse_shard(value: Any) -> tuple[int, int] | None:
    """The ``shard`` setting ``"i/n"`` (job ``i`` of ``n``, 0-based) as ``(i, n)``.

    None (or ``(i, n)`` already) is accepted as is.

    Raises:
        ConfigError: naming the field and the value, for anything but ``0 <= i < n``.
    """
    if value is None:
        return None
    text = "/".join(map(str, value)) if isinstance(value, tuple | list) else str(value)
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if m is None or not int(m.group(1)) < int(m.group(2)):
        raise ConfigError(
            f"shard must be 'i/n', job i of n jobs with 0 <= i < n (e.g. shard=0/4), got {text!r}"
        )
    return int(m.group(1)), int(m.group(2))


def shard_segments(names: Sequence[str], shard: tuple[int, int] | None) -> list[str]:
    """The segments job ``shard = (i, n)`` generates: those whose index in ``names`` (the source's
    order) is ``i`` modulo ``n``; all of them for None."""
    if shard is None:
        return list(names)
    i, n = shard
    return [name for k, name in enumerate(names) if k % n == i]


def _listed(names: Sequence[str], limit: int = 8) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" ... and {len(names) - limit} more" if len(names) > limit else "")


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
    shard: tuple[int, int] | str | None = None,
    merge: bool = False,
) -> dict[str, Any]:
    """Generate (or complete) a dataset, or this job's part of it, or merge the parts.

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
        overwrite: regenerate every segment and the manifest (with ``shard``: this job's
            segments, and the manifest is removed).
        progress: show a rich progress bar (on stderr).
        shard: ``(i, n)`` or ``"i/n"``: generate only the segments of job ``i`` of ``n``
            (:func:`shard_segments`) and write no manifest.
        merge: generate nothing; check that every segment is there, sound and made with these
            settings, and write the manifest.

    Returns:
        A summary: ``out_dir``, ``manifest`` (path; None for a shard), ``segments`` (this run's:
        all of them, or the shard's), ``total_segments``, ``generated``, ``skipped``,
        ``frames``, ``shard``; without a shard also ``windows`` (per split), ``empty_splits``,
        ``stats`` (dataset totals).

    Raises:
        ConfigError: a bad ``workers``, ``shard`` or dataset setting, or ``merge`` with ``shard``
            or ``overwrite``.
        ShardError: when the directory holds a manifest or segments made with other settings
            (and ``overwrite`` is false); for ``merge``, when a segment is missing, broken or
            made with other settings (all of them named in one line).
        StorageError: the disk is full or ``out_dir`` read-only (:mod:`dpocc.atomic`): one
            line naming the path that failed and how many segments are finished and kept,
            raised once the running segments have ended and no temporary file of the failed
            one is left; the same call again resumes after the finished segments.
        RuntimeError: when a segment fails otherwise; the segments finished so far are kept.
    """
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 0:
        raise ConfigError(f"workers must be a non-negative integer, got {workers!r}")
    shard = parse_shard(shard)
    if merge and shard is not None:
        raise ConfigError(
            f"merge=true writes the manifest of the whole dataset: give it without "
            f"shard={shard[0]}/{shard[1]} (the same overrides as the jobs otherwise)"
        )
    if merge and overwrite:
        raise ConfigError("merge=true generates nothing: it cannot be given with overwrite=true")
    dataset = _check_dataset_settings(dataset or {})
    root = Path(out_dir)
    with storage_errors(root, "nothing is written"):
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
        with storage_errors(manifest_path, "nothing is removed"):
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

    mine = shard_segments(names, shard)
    records: dict[str, dict[str, Any]] = {}
    todo: list[str] = []
    other: dict[str, str] = {}  # merge: segments made with other settings, and how
    broken: dict[str, str] = {}  # merge: broken segments, and what is wrong
    for name in mine:
        rec = None if overwrite else read_segment_record(root, name)
        if rec is None:
            todo.append(name)
            continue
        if rec.get("segment_hash") != segment_hash:
            path = root / SEGMENTS_DIR / segment_dir_name(name) / SEGMENT_RECORD
            diff = settings_diff(rec.get("settings", {}), seg_settings)
            if merge:
                other[name] = diff
                continue
            raise ShardError(
                f"{path}: segment {name!r} was made with other settings ({diff}); use "
                f"overwrite=true or another out_dir"
            )
        try:
            check_segment(root, rec)
        except ShardError as exc:
            if merge:
                broken[name] = str(exc)
                continue
            warnings.warn(f"regenerating a broken segment: {exc}", stacklevel=2)
            todo.append(name)
            continue
        records[name] = rec
    if merge and (todo or other or broken):
        _refuse_merge(root, names, todo, other, broken)

    job_args = (grid.to_dict(), eogm.to_dict(), str(root), segment_hash, seg_settings)
    try:
        _run_segments(source, todo, mine, records, job_args, workers, progress)
    except StorageError as exc:  # raised after the pool's running segments ended
        raise _storage_fault(exc, root, mine, segment_hash, manifest=shard is None) from exc
    summary: dict[str, Any] = {
        "out_dir": str(root),
        "manifest": None,
        "segments": len(mine),
        "total_segments": len(names),
        "generated": len(todo),
        "skipped": len(mine) - len(todo),
        "frames": int(sum(r["frames"] for r in records.values())),
        "shard": shard,
    }
    if shard is not None:  # a part of the dataset: the merge writes the manifest
        return summary
    manifest = build_manifest(
        [records[n] for n in names],
        settings=settings,
        segment_hash=segment_hash,
        grid=grid.to_dict(),
        dataset=dataset,
    )
    try:
        path = write_manifest(root, manifest)
    except StorageError as exc:
        raise _storage_fault(exc, root, mine, segment_hash, manifest=True) from exc
    empty = empty_splits(manifest)
    for split, reason in empty.items():
        refused = " (dpocc.train refuses a dataset without it)" if split != "test" else ""
        warnings.warn(f"{root}: the {split} split has no windows{refused}: {reason}", stacklevel=2)
    return {
        **summary,
        "manifest": str(path),
        "windows": dict(manifest["counts"]),
        "empty_splits": empty,
        "stats": manifest["stats"],
    }


def _run_segments(
    source: Any,
    todo: Sequence[str],
    mine: Sequence[str],
    records: dict[str, dict[str, Any]],
    job_args: tuple[Any, ...],
    workers: int,
    progress: bool,
) -> None:
    """Generate the segments ``todo`` (of this run's ``mine``) into ``records``, in this process
    or in ``workers`` processes. A :class:`StorageError` is raised as it is, once the pool's
    running segments have ended; any other failure as a RuntimeError naming the segment."""
    with _progress(progress) as bar:
        task = bar.add_task("eOGMs", total=len(mine), completed=len(mine) - len(todo))
        if workers == 0:
            for name in todo:
                bar.update(task, description=f"eOGMs {name}")
                try:
                    records[name] = _segment_job(source, name, *job_args)
                except StorageError:
                    raise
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
                        except StorageError:
                            raise
                        except Exception as exc:
                            raise RuntimeError(f"segment {name!r} failed: {exc}") from exc
                        bar.advance(task)
                except BaseException:
                    for f in futures:
                        f.cancel()
                    raise
        bar.update(task, description="eOGMs")


def _storage_fault(
    exc: StorageError, root: Path, mine: Sequence[str], segment_hash: str, manifest: bool
) -> StorageError:
    """The one line of a full or read-only disk during generation: the path that failed, how
    many of this run's segments are finished and kept (checked on disk, after the workers
    ended), and how to resume. Temporary files of this machine's ended writers are removed
    first, so that none of the failed segment is left."""
    try:
        left: list[Path] | None = [p for p in remove_stale_temporaries(root) if p.exists()]
    except OSError:
        left = None  # not known
    done = 0
    for name in mine:
        try:
            rec = read_segment_record(root, name)
        except ShardError:
            continue
        if rec is not None and rec.get("segment_hash") == segment_hash:
            done += 1
    notes = []
    if left is not None:
        notes.append(f"{len(left)} temporary files left" if left else "no temporary files left")
    if manifest:
        exists = (root / MANIFEST_NAME).exists()
        notes.append("the earlier manifest kept unchanged" if exists else "no manifest written")
    kept = f"{done} of {len(mine)} segments finished and kept"
    kept += f" ({', '.join(notes)})" if notes else ""
    return StorageError(
        exc.path, exc.reason, f"{kept}; {storage_advice(exc.errno)} to resume", exc.errno
    )


def _refuse_merge(
    root: Path,
    names: Sequence[str],
    missing: Sequence[str],
    other: Mapping[str, str],
    broken: Mapping[str, str],
) -> None:
    """Raise the one-line ShardError of a merge that finds segments missing, made with other
    settings, or broken (named in the source's order)."""
    parts = []
    if missing:
        parts.append(
            f"{len(missing)} missing (their jobs have not finished, or failed: run them again): "
            f"{_listed(missing)}"
        )
    if other:
        first = next(iter(other))
        parts.append(
            f"{len(other)} made with other settings (the jobs' overrides differ from these; "
            f"{first}: {other[first]}): {_listed(list(other))}"
        )
    if broken:
        first = next(iter(broken))
        parts.append(
            f"{len(broken)} broken (run their jobs again: they regenerate them; {broken[first]}): "
            f"{_listed(list(broken))}"
        )
    raise ShardError(
        f"{root}: merge=true refused, no manifest written: of the {len(names)} segments, "
        + "; ".join(parts)
    )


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


_NOT_IN_MERGE = ("shard", "merge", "overwrite")


def merge_command(overrides: Sequence[str] | None = None) -> str:
    """The command that finishes a dataset generated by ``shard=i/n`` jobs.

    Args:
        overrides: a job's command-line overrides (Hydra's task overrides, and
            ``hydra.searchpath``); None: those of the running Hydra job, if any.

    Returns:
        ``python -m dpocc.generate <the overrides without shard / overwrite> merge=true``.
    """
    if overrides is None:
        try:
            from hydra.core.hydra_config import HydraConfig

            hc = HydraConfig.get()
            overrides = [o for o in hc.overrides.hydra if o.startswith("hydra.searchpath=")]
            overrides += list(hc.overrides.task)
        except (ImportError, ValueError):  # not inside a Hydra job (a composed config)
            return "python -m dpocc.generate <this job's overrides without shard=...> merge=true"
    kept = [o for o in overrides if o.lstrip("+~").split("=", 1)[0] not in _NOT_IN_MERGE]
    return shlex.join(["python", "-m", "dpocc.generate", *kept, "merge=true"])


def print_shard_summary(summary: Mapping[str, Any], command: str, file: Any = None) -> None:
    """What a ``shard=i/n`` job did, and the command that finishes the dataset."""
    i, n = summary["shard"]
    out = file or sys.stdout
    print(
        f"shard {i}/{n}: {summary['segments']} of the {summary['total_segments']} segments "
        f"(those with index % {n} == {i}): {summary['generated']} generated, "
        f"{summary['skipped']} already done, {summary['frames']} frames, in {summary['out_dir']}",
        file=out,
    )
    print(
        "No manifest written (this job wrote its segments only). Once every job has finished, "
        "write it with:",
        file=out,
    )
    print(f"  {command}", file=out, flush=True)


def generate(cfg: Any) -> dict[str, Any]:
    """Run a generation from a composed config (``dpocc/conf/generate.yaml``: every field of
    :class:`dpocc.schema.GenerateConfig`)."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    for key in ("source", "grid", "eogm", "out_dir"):
        if key not in cfg or OmegaConf.is_missing(cfg, key) or cfg[key] is None:
            raise ConfigError(f"generate: the config has no {key!r} (see dpocc/conf/generate.yaml)")
    container = OmegaConf.to_container(cfg, resolve=True)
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
        dataset=container["dataset"],
        source_settings=container["source"],
        workers=container["workers"],
        overwrite=container["overwrite"],
        progress=container["progress"],
        shard=container["shard"],
        merge=container["merge"],
    )
    if summary["shard"] is not None:
        print_shard_summary(summary, merge_command())
    else:
        print_summary(summary)
    return summary


def main() -> None:
    """Console entry point (``dpocc-generate`` / ``python -m dpocc.generate``)."""
    _hydra_main()


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that the running segments' cleanup runs."""


def _on_sigterm(signum: int, frame: Any) -> None:
    raise _Terminated


STOPPED = (
    "dpocc.generate: stopped by {how}; the finished segments are kept, and the same command "
    "again resumes after them"
)


def _hydra_entry(cfg: Any) -> None:
    import signal

    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        with one_line_errors("dpocc.generate"):
            generate(cfg)
    except KeyboardInterrupt:
        print(STOPPED.format(how="Ctrl-C"), file=sys.stderr, flush=True)
        raise SystemExit(130) from None
    except _Terminated:
        print(STOPPED.format(how="SIGTERM"), file=sys.stderr, flush=True)
        raise SystemExit(143) from None
    finally:
        signal.signal(signal.SIGTERM, previous)


def _hydra_main() -> None:
    import hydra

    from dpocc.conf import CONF_PATH

    hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="generate")(_hydra_entry)()


if __name__ == "__main__":
    from dpocc.overrides import refuse_unknown_overrides

    refuse_unknown_overrides("generate", "dpocc.generate")
    main()
