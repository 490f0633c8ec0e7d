"""One generation split across jobs (``shard=i/n``) and merged (``merge=true``): the same bytes as
an unsplit run; the merge refuses an incomplete or mixed dataset; bad shard values are refused."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_generate import SOURCE, run, tree

from dpocc.eogm import EogmConfig
from dpocc.eogm.toy import ToySource
from dpocc.errors import ConfigError
from dpocc.generate import merge_command, parse_shard, shard_segments
from dpocc.shards import MANIFEST_NAME, ShardError, load_manifest

# tests/test_generate.py's tiny settings: 3 segments of 12 frames, one per split, each split with
# windows (train > 0, val 8, test 2).
REPO = Path(__file__).resolve().parents[1]
NAMES = ToySource(**SOURCE).segment_names()


def segments(root: Path) -> list[str]:
    return sorted(p.name for p in (root / "segments").iterdir())


@pytest.fixture(scope="module")
def split_and_reference(tmp_path_factory):
    """An unsplit run, and the same dataset from jobs 0/2 and 1/2 into one directory, unmerged."""
    ref = tmp_path_factory.mktemp("unsplit")
    run(ref)
    out = tmp_path_factory.mktemp("split")
    first = run(out, shard="0/2")
    assert not (out / MANIFEST_NAME).exists()
    assert segments(out) == [NAMES[0], NAMES[2]]  # index % 2 == 0
    second = run(out, shard=(1, 2))
    assert not (out / MANIFEST_NAME).exists()
    return ref, out, first, second


def test_two_jobs_then_merge_give_the_bytes_of_an_unsplit_run(split_and_reference, tmp_path):
    ref, parts, first, second = split_and_reference
    assert first["manifest"] is None and first["shard"] == (0, 2)
    assert (first["segments"], first["generated"], first["total_segments"]) == (2, 2, 3)
    assert (second["segments"], second["generated"], second["frames"]) == (1, 1, 12)
    out = tmp_path / "merged"
    shutil.copytree(parts, out)
    summary = run(out, merge=True)
    assert summary["generated"] == 0 and summary["skipped"] == 3
    assert summary["manifest"] == str(out / MANIFEST_NAME)
    assert tree(out) == tree(ref)  # every segment file and manifest.json, byte for byte
    man = load_manifest(out)
    assert all(man["counts"][s] > 0 for s in ("train", "val", "test"))
    # A job run again finds its segments done and changes nothing, the manifest included.
    again = run(out, shard="1/2")
    assert again["generated"] == 0 and again["skipped"] == 1
    assert tree(out) == tree(ref)


def test_merge_refuses_a_missing_segment(split_and_reference, tmp_path):
    _, parts, _, _ = split_and_reference
    out = tmp_path / "parts"
    shutil.copytree(parts, out)
    shutil.rmtree(out / "segments" / NAMES[1])
    with pytest.raises(ShardError) as info:
        run(out, merge=True)
    assert str(info.value) == (
        f"{out}: merge=true refused, no manifest written: of the 3 segments, 1 missing (their "
        f"jobs have not finished, or failed: run them again): {NAMES[1]}"
    )
    assert not (out / MANIFEST_NAME).exists()


def test_merge_refuses_a_segment_made_with_other_settings(split_and_reference, tmp_path):
    _, parts, _, _ = split_and_reference
    out = tmp_path / "parts"
    shutil.copytree(parts, out)
    run(out, shard="1/2", eogm=EogmConfig(alpha=0.8), overwrite=True)  # job 1 of 2, other alpha
    with pytest.raises(ShardError) as info:
        run(out, merge=True)
    assert str(info.value) == (
        f"{out}: merge=true refused, no manifest written: of the 3 segments, 1 made with other "
        f"settings (the jobs' overrides differ from these; {NAMES[1]}: eogm.alpha: 0.8 -> 0.9): "
        f"{NAMES[1]}"
    )
    assert "\n" not in str(info.value) and not (out / MANIFEST_NAME).exists()
    # With a segment missing too, both are named.
    shutil.rmtree(out / "segments" / NAMES[0])
    with pytest.raises(ShardError, match=rf"1 missing .*: {NAMES[0]}; 1 made with other settings"):
        run(out, merge=True)


def test_merge_refuses_a_broken_segment(split_and_reference, tmp_path):
    _, parts, _, _ = split_and_reference
    out = tmp_path / "parts"
    shutil.copytree(parts, out)
    path = out / "segments" / NAMES[2] / "masses.npy"
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(
        ShardError, match=rf"1 broken \(run their jobs again.*truncated.*{NAMES[2]}$"
    ):
        run(out, merge=True)
    assert not (out / MANIFEST_NAME).exists()


@pytest.mark.parametrize("value", ["3/2", "a/b", "-1/2", "2/2", "0/0", "1", "0/2/4", True])
def test_bad_shard_values_are_refused(tmp_path, value):
    with pytest.raises(ConfigError) as info:
        run(tmp_path, shard=value)
    assert str(info.value) == (
        f"shard must be 'i/n', job i of n jobs with 0 <= i < n (e.g. shard=0/4), got {str(value)!r}"
    )
    assert not (tmp_path / "segments").exists()


def test_shard_segments_and_merge_options(tmp_path):
    assert (
        parse_shard(None) is None and parse_shard("1/3") == (1, 3) and parse_shard(" 0/1") == (0, 1)
    )
    names = [f"s{k}" for k in range(7)]
    parts = [shard_segments(names, (i, 3)) for i in range(3)]
    assert parts == [["s0", "s3", "s6"], ["s1", "s4"], ["s2", "s5"]]
    assert shard_segments(names[:2], (4, 8)) == []  # more jobs than segments: nothing to do
    with pytest.raises(
        ConfigError, match=r"^merge=true writes the manifest of the whole dataset: "
    ):
        run(tmp_path / "unused", shard="0/2", merge=True)
    with pytest.raises(ConfigError, match=r"^merge=true generates nothing: .*overwrite=true"):
        run(tmp_path / "unused", merge=True, overwrite=True)
    assert not (tmp_path / "unused").exists()


def test_a_job_with_no_segment_writes_nothing(tmp_path):
    summary = run(tmp_path, shard="5/8")
    assert (summary["segments"], summary["generated"], summary["total_segments"]) == (0, 0, 3)
    assert not (tmp_path / "segments").exists() and not (tmp_path / MANIFEST_NAME).exists()


def test_merge_command_drops_shard_and_overwrite():
    cmd = merge_command(
        ["hydra.searchpath=[file:///c d]", "source=toy", "shard=1/4", "overwrite=true", "workers=2"]
    )
    assert cmd == (
        "python -m dpocc.generate 'hydra.searchpath=[file:///c d]' source=toy workers=2 merge=true"
    )
    assert (
        merge_command(["+shard=0/2", "out_dir=x"])
        == "python -m dpocc.generate out_dir=x merge=true"
    )


@pytest.mark.slow  # two generate processes and a merge: ~16 s on a quiet 2-core machine
def test_multirun_of_shards_then_the_printed_merge_command(tmp_path):
    """``-m shard=0/2,1/2`` (Hydra's basic launcher: the jobs one after the other), then the
    command the jobs print, as printed."""
    conf = tmp_path / "conf"
    (conf / "source").mkdir(parents=True)
    lines = ["_target_: dpocc.eogm.toy.ToySource"] + [f"{k}: {v}" for k, v in SOURCE.items()]
    (conf / "source" / "toy.yaml").write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    common = [f"hydra.searchpath=[file://{conf}]", "source=toy", "grid=tiny", f"out_dir={out}"]
    common += ["dataset.sequence_length=5", "progress=false"]
    sweep = f"hydra.sweep.dir={tmp_path / 'sweep'}"
    jobs = subprocess.run(
        [sys.executable, "-m", "dpocc.generate", "-m", *common, "shard=0/2,1/2", sweep],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
    )
    assert jobs.returncode == 0, jobs.stderr[-3000:]
    assert not (out / MANIFEST_NAME).exists()
    assert segments(out) == NAMES
    said = [line.strip() for line in jobs.stdout.splitlines()]
    assert any(
        line.startswith("shard 0/2: 2 of the 3 segments (those with index % 2 == 0)")
        for line in said
    )
    assert any(
        line.startswith("shard 1/2: 1 of the 3 segments (those with index % 2 == 1)")
        for line in said
    )
    commands = {line for line in said if line.startswith("python -m dpocc.generate")}
    assert len(commands) == 1  # both jobs print the same command
    argv = shlex.split(commands.pop())
    assert "merge=true" in argv and not any(a.startswith("shard=") for a in argv)
    merge = subprocess.run(
        [sys.executable, *argv[1:], f"hydra.run.dir={tmp_path / 'merge'}"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
    )
    assert merge.returncode == 0, merge.stderr[-3000:]
    assert "(0 generated, 3 already done)" in merge.stdout
    man = load_manifest(out)
    assert all(man["counts"][s] > 0 for s in ("train", "val", "test"))
