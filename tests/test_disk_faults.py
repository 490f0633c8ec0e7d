"""A full disk or a read-only directory while generating, evaluating or reporting.

Each fault is injected at the lowest write the code uses (the builtin ``open`` of
:mod:`dpocc.shards.writer` or :mod:`dpocc.atomic`, replaced by :class:`toydata.FullDisk`;
``os.mkdir`` for a read-only dataset directory, or a real ``chmod`` when not running as root).
Each test checks the one line the user sees (the path, "no space left" or "read-only", what
survived), that no temporary file is left, that an earlier file is intact, and for generation
that the same call once the space is back finishes the dataset byte for byte as an uninterrupted
run.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from toydata import FullDisk

import dpocc.atomic
import dpocc.shards.writer
from dpocc.atomic import StorageError, atomic_write, storage_errors
from dpocc.eogm import EogmConfig, GridSpec
from dpocc.eogm.toy import ToySource
from dpocc.errors import ErrorExit, one_line_errors
from dpocc.generate import generate_dataset
from dpocc.paired import load_windows
from dpocc.shards import MANIFEST_NAME, SEGMENTS_DIR

REPO = Path(__file__).resolve().parents[1]
GRID = GridSpec(32, 32, 1 / 3)
DATASET = {
    "sequence_length": 5,
    "split": {"seed": 0, "fractions": {"train": 0.4, "val": 0.3, "test": 0.3}},
}
SOURCE = {"num_segments": 3, "frames_per_segment": 12, "beams": 16, "columns": 256}
NAMES = ToySource(**SOURCE).segment_names()
ROOT = os.geteuid() == 0  # chmod does not stop root from writing


def generate(out: Path, **kw):
    return generate_dataset(
        kw.pop("source", None) or ToySource(**SOURCE),
        out,
        grid=GRID,
        eogm=EogmConfig(),
        dataset=DATASET,
        source_settings=SOURCE,
        **kw,
    )


def tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (hidden ones too), relative path -> bytes."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def temporaries(root: Path) -> list[str]:
    """What a writer leaves under a temporary name: the shard writer's ``.tmp-``/``.old-``
    entries and :mod:`dpocc.atomic`'s ``.<name>.<pid>.<random>.tmp`` files."""
    return sorted(
        str(p.relative_to(root))
        for p in root.rglob("*")
        if p.name.startswith((".tmp-", ".old-")) or p.name.endswith(".tmp")
    )


def one_line(capsys, prog: str, fn, *args, **kwargs) -> str:
    """Run ``fn`` under the entry points' ``one_line_errors(prog)``; the message of the one
    line it printed (stderr is that line alone)."""
    with pytest.raises(ErrorExit) as info, one_line_errors(prog):
        fn(*args, **kwargs)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"{prog}: error: "), err
    assert info.value.code == 1
    return err[len(f"{prog}: error: ") :].rstrip("\n")


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The dataset of an uninterrupted run."""
    out = tmp_path_factory.mktemp("reference")
    generate(out)
    return out


# --------------------------------------------------------------------------- generation


def test_disk_full_during_a_segment_keeps_the_finished_ones_and_resumes(
    reference, tmp_path, monkeypatch, capsys
):
    first = reference / SEGMENTS_DIR / NAMES[0]
    room = sum(p.stat().st_size for p in first.iterdir()) + 1000  # segment 0 fits, not 1
    disk = FullDisk(room)
    monkeypatch.setattr(dpocc.shards.writer, "open", disk.open, raising=False)
    out = tmp_path / "ds"
    msg = one_line(capsys, "dpocc.generate", generate, out)
    assert msg == (
        f"{out}/segments/{NAMES[1]}/masses.npy: no space left on device; 1 of 3 segments "
        "finished and kept (no temporary files left, no manifest written); free space and "
        "rerun the same command to resume"
    )
    assert disk.left == 0
    assert sorted(p.name for p in (out / SEGMENTS_DIR).iterdir()) == [NAMES[0]]
    assert temporaries(out) == [] and not (out / MANIFEST_NAME).exists()
    monkeypatch.undo()  # space freed
    summary = generate(out)
    assert summary["skipped"] == 1 and summary["generated"] == 2
    assert tree(out) == tree(reference)


def test_disk_full_writing_the_manifest_keeps_the_earlier_one(
    reference, tmp_path, monkeypatch, capsys
):
    out = tmp_path / "ds"
    shutil.copytree(reference, out)
    before = tree(out)
    disk = FullDisk(100, match=MANIFEST_NAME)
    monkeypatch.setattr(dpocc.shards.writer, "open", disk.open, raising=False)
    msg = one_line(capsys, "dpocc.generate", generate, out)
    assert msg == (
        f"{out}/manifest.json: no space left on device; 3 of 3 segments finished and kept (no "
        "temporary files left, the earlier manifest kept unchanged); free space and rerun the "
        "same command to resume"
    )
    assert len(disk.opened) == 1  # the manifest's temporary file, which is gone
    assert temporaries(out) == [] and tree(out) == before
    monkeypatch.undo()
    assert generate(out)["generated"] == 0 and tree(out) == tree(reference)


def _partial_copy(reference: Path, out: Path) -> None:
    """``out``: the reference dataset as an interrupted run leaves it (segment 0 only)."""
    shutil.copytree(reference, out)
    (out / MANIFEST_NAME).unlink()
    for name in NAMES[1:]:
        shutil.rmtree(out / SEGMENTS_DIR / name)


def test_a_read_only_dataset_directory_is_one_line_and_resumes(
    reference, tmp_path, monkeypatch, capsys
):
    out = tmp_path / "ds"
    _partial_copy(reference, out)
    before = tree(out)
    seg_root = out / SEGMENTS_DIR
    if ROOT:  # root writes anyway: the directory refuses new entries as a read-only mount does
        real_mkdir = os.mkdir

        def mkdir(path, *args, **kwargs):
            if str(path).startswith(str(seg_root)):
                raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
            return real_mkdir(path, *args, **kwargs)

        monkeypatch.setattr(os, "mkdir", mkdir)
        reason = "the directory is read-only (read-only file system)"
    else:
        seg_root.chmod(0o555)
        reason = "the directory is read-only for this user (permission denied)"
    try:
        msg = one_line(capsys, "dpocc.generate", generate, out)
    finally:
        seg_root.chmod(0o755)
    assert msg == (
        f"{seg_root}: {reason}; 1 of 3 segments finished and kept (no temporary files left, no "
        "manifest written); make the directory writable (or write elsewhere) and rerun the same "
        "command to resume"
    )
    assert temporaries(out) == [] and tree(out) == before
    monkeypatch.undo()
    assert generate(out)["generated"] == 2 and tree(out) == tree(reference)


@pytest.mark.parametrize(
    ("error", "line"),
    [
        (errno.ENOSPC, "no space left on device; nothing is written; free space"),
        (
            errno.EROFS,
            "the directory is read-only (read-only file system); nothing is written; "
            "make the directory writable (or write elsewhere)",
        ),
    ],
    ids=["ENOSPC", "EROFS"],
)
def test_an_out_dir_that_cannot_be_made_is_one_line(tmp_path, monkeypatch, capsys, error, line):
    out = tmp_path / "data" / "ds"

    def mkdir(path, *args, **kwargs):
        raise OSError(error, os.strerror(error), str(path))

    monkeypatch.setattr(os, "mkdir", mkdir)
    msg = one_line(capsys, "dpocc.generate", generate, out)
    assert msg == f"{out}: {line} and rerun the same command"
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path)) == []


def _cli(conf: Path, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "dpocc.generate",
        f"hydra.searchpath=[file://{conf}]",
        "source=full",
        "grid=tiny",
        f"out_dir={out}",
        f"hydra.run.dir={out.parent / 'hydra'}",
        "dataset.sequence_length=5",
        "progress=false",
        *extra,
    ]


def test_disk_full_in_a_worker_is_one_line_and_the_rerun_resumes(tmp_path):
    flag = tmp_path / "disk_full"
    flag.write_text("1000")  # segment 1's files get 1000 bytes, in whichever worker makes it
    conf = tmp_path / "conf"
    (conf / "source").mkdir(parents=True)
    settings = {**SOURCE, "full_flag": str(flag), "full_segment": NAMES[1]}
    (conf / "source" / "full.yaml").write_text(
        "_target_: toydata.DiskFullToySource\n"
        + "".join(f"{k}: {v}\n" for k, v in settings.items())
    )
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")]),
    }
    ref, out = tmp_path / "ref", tmp_path / "out"
    proc = subprocess.run(
        _cli(conf, out, "workers=2"), cwd=REPO, env=env, capture_output=True, text=True
    )
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    kept = sorted(p.name for p in (out / SEGMENTS_DIR).iterdir())
    assert NAMES[1] not in kept  # segments 0 and 2 ran beside it, or 2 was cancelled
    assert lines[0] == (
        f"dpocc.generate: error: {out}/segments/{NAMES[1]}/masses.npy: no space left on device; "
        f"{len(kept)} of 3 segments finished and kept (no temporary files left, no manifest "
        "written); free space and rerun the same command to resume"
    )
    assert temporaries(out) == []
    flag.unlink()  # space freed: the same command resumes
    for where in (out, ref):
        subprocess.run(_cli(conf, where), cwd=REPO, env=env, check=True, capture_output=True)
    assert tree(out) == tree(ref)


# --------------------------------------------------------------------------- the helper


def test_atomic_write_keeps_the_earlier_file_on_any_failure(tmp_path, monkeypatch):
    path = tmp_path / "result.json"
    path.write_text("earlier\n")
    with pytest.raises(ZeroDivisionError), atomic_write(path, "w") as fh:
        fh.write("half")
        raise ZeroDivisionError
    assert path.read_text() == "earlier\n" and temporaries(tmp_path) == []
    monkeypatch.setattr(dpocc.atomic, "open", FullDisk(3).open, raising=False)
    with pytest.raises(StorageError) as info:
        dpocc.atomic.write_text(path, "new contents")
    assert info.value.errno == errno.ENOSPC and info.value.path == str(path)
    assert path.read_text() == "earlier\n" and temporaries(tmp_path) == []
    monkeypatch.undo()
    dpocc.atomic.write_text(path, "new contents")
    assert path.read_text() == "new contents" and sorted(os.listdir(tmp_path)) == ["result.json"]


def test_a_permission_error_is_read_only_only_on_the_way_to_the_output(tmp_path):
    out = tmp_path / "a" / "out"
    denied = [out / "table1.md", tmp_path / "a"]  # the file written, a directory made for it
    for name in denied:
        with pytest.raises(StorageError, match="read-only for this user"), storage_errors(out):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(name))
    with pytest.raises(PermissionError), storage_errors(out):  # an input this user cannot read
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(tmp_path / "in.json"))
    with pytest.raises(StorageError, match="no space left on device"), storage_errors(out):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "tb" / "events"))


# --------------------------------------------------------------------------- evaluation


@pytest.fixture(scope="module")
def baselines(toy_dataset, tmp_path_factory) -> dict[str, Path]:
    """Result directories of two baselines scored on the toy dataset."""
    from dpocc.evaluate import evaluate_baseline

    root = tmp_path_factory.mktemp("baselines")
    for name in ("persistence", "vacuous"):
        evaluate_baseline(name, toy_dataset, root / name)
    return {name: root / name for name in ("persistence", "vacuous")}


EARLIER = b"the earlier version\n"


@pytest.mark.parametrize(
    ("target", "error"),
    [
        ("test_windows.npz", errno.ENOSPC),
        ("test_metrics.json", errno.ENOSPC),
        ("test_metrics.csv", errno.ENOSPC),
        ("test_metrics.json", errno.EROFS),
    ],
)
def test_evaluation_results_on_a_full_or_read_only_disk(
    toy_dataset, baselines, tmp_path, monkeypatch, capsys, target, error
):
    from dpocc.evaluate import main as evaluate_main

    out = tmp_path / "persistence"
    shutil.copytree(baselines["persistence"], out)
    (out / target).write_bytes(EARLIER)
    disk = FullDisk(50, match=target, error=None if error == errno.ENOSPC else error)
    monkeypatch.setattr(dpocc.atomic, "open", disk.open, raising=False)
    args = ["--baseline", "persistence", "--data", str(toy_dataset), "--out", str(out)]
    msg = one_line(capsys, "dpocc.evaluate", evaluate_main, args)
    if error == errno.ENOSPC:
        assert msg == (
            f"{out}/{target}: no space left on device; the earlier {target} is kept unchanged, "
            "no temporary file is left; free space and rerun the same command"
        )
    else:
        assert msg == (
            f"{out}/{target}: the directory is read-only (read-only file system); the earlier "
            f"{target} is kept unchanged, no temporary file is left; make the directory "
            "writable (or write elsewhere) and rerun the same command"
        )
    assert disk.opened and (out / target).read_bytes() == EARLIER
    assert temporaries(out) == []
    monkeypatch.undo()
    evaluate_main(args)
    # the same command again writes a complete new file (the timing in "cost" differs)
    if target.endswith(".npz"):
        assert len(load_windows(out / target).starts) > 0
    elif target.endswith(".json"):
        assert json.loads((out / target).read_text())["model"] == "persistence"
    else:
        assert (out / target).read_text().splitlines()[-1].startswith("mean,")


# --------------------------------------------------------------------------- the report


@pytest.fixture(scope="module")
def report_args(toy_dataset, baselines) -> list[str]:
    return ["--baselines", *map(str, baselines.values()), "--data-root", str(toy_dataset)]


@pytest.mark.parametrize(
    ("target", "error"),
    [
        ("table1.md", errno.ENOSPC),
        ("figure4.png", errno.ENOSPC),
        ("sequence.gif", errno.ENOSPC),
        ("table2.md", errno.EACCES),
    ],
)
def test_report_files_on_a_full_or_read_only_disk(
    report_args, tmp_path, monkeypatch, capsys, target, error
):
    from dpocc.report import main as report_main

    out = tmp_path / "report"
    report_main([*report_args, "--out", str(out)])
    capsys.readouterr()
    written = tree(out)
    (out / target).write_bytes(EARLIER)
    disk = FullDisk(200, match=target, error=None if error == errno.ENOSPC else error)
    monkeypatch.setattr(dpocc.atomic, "open", disk.open, raising=False)
    msg = one_line(capsys, "dpocc.report", report_main, [*report_args, "--out", str(out)])
    if error == errno.ENOSPC:
        assert msg == (
            f"{out}/{target}: no space left on device; the earlier {target} is kept unchanged, "
            "no temporary file is left; free space and rerun the same command"
        )
    else:
        assert msg == (
            f"{out}/{target}: the directory is read-only for this user (permission denied); the "
            f"earlier {target} is kept unchanged, no temporary file is left; make the directory "
            "writable (or write elsewhere) and rerun the same command"
        )
    assert disk.opened and (out / target).read_bytes() == EARLIER
    assert temporaries(out) == []
    monkeypatch.undo()
    report_main([*report_args, "--out", str(out)])
    assert (out / target).read_bytes() != EARLIER
    if target.endswith(".md"):
        assert (out / target).read_bytes() == written[target]
