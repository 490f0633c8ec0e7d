"""Dataset generation: invariants, resume after interruption, settings checks, Hydra entry."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dpocc.eogm import EogmConfig, GridSpec, ego_footprint_mask
from dpocc.eogm.toy import ToySource
from dpocc.evidential import split_static_dynamic
from dpocc.generate import generate_dataset
from dpocc.shards import MANIFEST_NAME, ShardDataset, ShardError, load_manifest

REPO = Path(__file__).resolve().parents[1]
GRID = GridSpec(32, 32, 1 / 3)
DATASET = {
    "sequence_length": 5,
    "split": {"seed": 0, "fractions": {"train": 0.4, "val": 0.3, "test": 0.3}},
}
SOURCE = {"num_segments": 3, "frames_per_segment": 12, "beams": 16, "columns": 256}


def run(out, source=None, **kw):
    src = source or ToySource(**SOURCE)
    return generate_dataset(
        src,
        out,
        grid=kw.pop("grid", GRID),
        eogm=kw.pop("eogm", EogmConfig()),
        dataset=DATASET,
        source_settings=SOURCE,
        **kw,
    )


def tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    summary = run(out)
    return out, summary


def test_summary_and_invariants(dataset):
    out, summary = dataset
    man = load_manifest(out)
    assert summary["segments"] == 3 and summary["generated"] == 3 and summary["frames"] == 36
    assert summary["windows"] == man["counts"]
    assert man["counts"]["val"] == 8 and man["counts"]["test"] == 2  # 12 frames, length 5
    assert man["counts"]["train"] > 0
    assert man["stats"]["moving_object_frames"]["vehicle"] > 0
    ego = ego_footprint_mask(GRID)
    tol = 1e-3  # float16 storage
    for split in ("train", "val", "test"):
        ds = ShardDataset(out, split)
        for i in range(len(ds)):
            item = ds[i]
            m, mask = item["masses"], item["mask"]
            assert m.shape == (5, 2, 32, 32) and mask.shape == (5, 32, 32)
            assert m.min() >= 0 and m.max() <= 1
            assert (m.sum(1) <= 1 + tol).all()
            assert set(mask.unique().tolist()) <= {0.0, 1.0}
            static, dynamic = split_static_dynamic(m, mask)
            assert ((static != 0) & (dynamic != 0)).sum() == 0
            assert (static + dynamic - m).abs().max() == 0
            assert (m[:, 0][:, ego] == 1).all() and (m[:, 1][:, ego] == 0).all()
            # Mask cells are occupied in the measurement, so clearly occupied in the eOGM.
            if mask.any():
                assert (m[:, 0][mask > 0] > 0.5).all()
            if split == "train":
                assert (mask.flatten(1).sum(1) > 0).all()


def test_shards_hold_the_frames_ego_poses(dataset):
    out, _ = dataset
    src = ToySource(**SOURCE)
    ds = ShardDataset(out, "val")
    seen = set()
    for i in range(len(ds)):
        item = ds[i]
        frames = list(src.frames(item["segment"]))
        want = np.stack([f.world_from_vehicle for f in frames])[item["start"] : item["start"] + 5]
        assert item["poses"].dtype.is_floating_point and item["poses"].shape == (5, 4, 4)
        np.testing.assert_array_equal(item["poses"].numpy(), want)
        seen.add(item["segment"])
    assert seen  # the check ran
    moved = np.linalg.norm(want[-1, :3, 3] - want[0, :3, 3])
    assert moved > 0.1  # the toy ego drives: the poses are not all alike


def test_rerun_skips_and_changes_nothing(dataset, tmp_path):
    out, _ = dataset
    before = tree(out)
    summary = run(out)
    assert summary["generated"] == 0 and summary["skipped"] == 3
    assert tree(out) == before


def test_resume_after_a_failure_is_byte_identical(dataset, tmp_path):
    ref, _ = dataset
    names = ToySource(**SOURCE).segment_names()
    broken = ToySource(**SOURCE, fail_segment=names[1])
    with pytest.raises(RuntimeError, match=f"segment '{names[1]}' failed"):
        run(tmp_path, source=broken)
    assert not (tmp_path / MANIFEST_NAME).exists()
    done = sorted(p.name for p in (tmp_path / "segments").iterdir())
    assert done == [names[0]]  # the finished segment, and no temporary left
    with pytest.raises(ShardError, match=r"no manifest\.json"):
        ShardDataset(tmp_path, "train")
    summary = run(tmp_path)
    assert summary["skipped"] == 1 and summary["generated"] == 2
    assert tree(tmp_path) == tree(ref)


def test_broken_segment_is_regenerated(dataset, tmp_path):
    ref, _ = dataset
    run(tmp_path)
    name = ToySource(**SOURCE).segment_names()[2]
    path = tmp_path / "segments" / name / "masses.npy"
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.warns(UserWarning, match="truncated"):
        summary = run(tmp_path)
    assert summary["generated"] == 1
    assert tree(tmp_path) == tree(ref)


def test_other_settings_are_refused(dataset, tmp_path):
    run(tmp_path)
    with pytest.raises(
        ShardError,
        match=r"manifest\.json: the dataset was made with other "
        r"settings \(grid\.height: 32 -> 24; grid\.width: 32 -> 24\)",
    ):
        run(tmp_path, grid=GridSpec(24, 24, 1 / 3))
    (tmp_path / MANIFEST_NAME).unlink()
    with pytest.raises(
        ShardError,
        match=r"segment\.json: segment .* other settings "
        r"\(eogm\.alpha: 0\.9 -> 0\.8\)",
    ):
        run(tmp_path, eogm=EogmConfig(alpha=0.8))
    summary = run(tmp_path, grid=GridSpec(24, 24, 1 / 3), overwrite=True)
    assert summary["generated"] == 3
    assert load_manifest(tmp_path)["grid"]["height"] == 24


def test_a_split_without_windows_is_warned_with_the_numbers(tmp_path):
    # Every frame of the toy segments has moving objects, so a run of 12 frames is the longest.
    dataset = {**DATASET, "train": {"min_run": 13}}
    with pytest.warns(UserWarning) as caught:
        summary = generate_dataset(
            ToySource(**SOURCE),
            tmp_path,
            grid=GRID,
            eogm=EogmConfig(),
            dataset=dataset,
            source_settings=SOURCE,
        )
    messages = [str(w.message) for w in caught if "no windows" in str(w.message)]
    assert messages == [
        f"{tmp_path}: the train split has no windows (dpocc.train refuses a dataset without it): "
        "its 1 segment (12 frames) has no run of 13 consecutive frames with moving objects (the "
        "longest: 12; a training window needs max(dataset.train.min_run, sequence_length) = 13): "
        "generate more or longer segments, or a larger grid"
    ]
    assert summary["windows"]["train"] == 0 and set(summary["empty_splits"]) == {"train"}
    assert summary["windows"]["val"] > 0  # the other splits are fine and not warned about


def write_toy_source_config(conf: Path, **params) -> None:
    (conf / "source").mkdir(parents=True)
    lines = ["_target_: dpocc.eogm.toy.ToySource"] + [f"{k}: {v}" for k, v in params.items()]
    (conf / "source" / "toy.yaml").write_text("\n".join(lines) + "\n")


def test_hydra_config_composes_and_runs(tmp_path):
    from hydra import compose, initialize_config_dir

    from dpocc.generate import generate

    conf = tmp_path / "conf"
    write_toy_source_config(conf, **{**SOURCE, "num_segments": 2})
    with initialize_config_dir(str(REPO / "dpocc" / "conf"), version_base="1.3"):
        cfg = compose(
            "generate",
            overrides=[
                f"hydra.searchpath=[file://{conf}]",
                "source=toy",
                "grid=tiny",
                f"out_dir={tmp_path / 'out'}",
                "progress=false",
                "dataset.sequence_length=6",
                "dataset.test.stride=3",
            ],
        )
    assert cfg.grid.height == 32 and cfg.eogm.alpha == 0.9 and cfg.eogm.max_height == 3.0
    summary = generate(cfg)
    man = load_manifest(tmp_path / "out")
    assert summary["segments"] == 2 and man["sequence_length"] == 6
    assert man["settings"]["source"]["_target_"] == "dpocc.eogm.toy.ToySource"
    assert man["settings"]["dataset"]["test"]["stride"] == 3
    with pytest.raises(ValueError, match="eogm: unknown key"):
        with initialize_config_dir(str(REPO / "dpocc" / "conf"), version_base="1.3"):
            bad = compose(
                "generate",
                overrides=[
                    f"hydra.searchpath=[file://{conf}]",
                    "source=toy",
                    "+eogm.alpah=1",
                    f"out_dir={tmp_path / 'bad'}",
                    "progress=false",
                ],
            )
        generate(bad)


def _cli(conf: Path, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "dpocc.generate",
        f"hydra.searchpath=[file://{conf}]",
        "source=toy",
        "grid=tiny",
        f"out_dir={out}",
        f"hydra.run.dir={out.parent / 'hydra'}",
        "dataset.sequence_length=5",
        *extra,
    ]


@pytest.mark.slow
def test_cli_killed_midway_then_resumed_is_byte_identical(tmp_path):
    conf = tmp_path / "conf"
    write_toy_source_config(conf, num_segments=5, frames_per_segment=40, beams=16, columns=256)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    ref = tmp_path / "ref"
    subprocess.run(
        _cli(conf, ref, "progress=false"), cwd=REPO, env=env, check=True, capture_output=True
    )
    out = tmp_path / "out"
    proc = subprocess.Popen(
        _cli(conf, out, "progress=false"),
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    seg_dir = out / "segments"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        done = (
            [p for p in seg_dir.iterdir() if not p.name.startswith(".")] if seg_dir.exists() else []
        )
        if done:
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / MANIFEST_NAME).exists(), "the run finished before it was killed"
    finished = [p for p in seg_dir.iterdir() if not p.name.startswith(".")]
    assert 1 <= len(finished) < 5
    result = subprocess.run(
        _cli(conf, out, "progress=false"),
        cwd=REPO,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    assert "already done" in result.stdout
    assert tree(out) == tree(ref)
    assert not [p for p in seg_dir.iterdir() if p.name.startswith(".")]


def _children(pid: int) -> dict[int, str]:
    """``{pid: command line}`` of the live (not zombie) child processes of ``pid``, from /proc."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
            cmdline = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) "
        if fields[0] != "Z" and int(fields[1]) == pid:
            out[int(stat.parent.name)] = cmdline
    return out


def _alive(pid: int) -> bool:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return text[text.rindex(")") + 2] != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_kill_9_of_the_parent_ends_the_workers(tmp_path):
    conf = tmp_path / "conf"
    markers = tmp_path / "started"
    markers.mkdir()
    (conf / "source").mkdir(parents=True)
    # Segments of 15 s of CPU or more: the workers are busy when the parent is killed.
    (conf / "source" / "marked.yaml").write_text(
        f"_target_: toydata.MarkedToySource\nmarker_dir: {markers}\nnum_segments: 4\n"
        "frames_per_segment: 200\nbeams: 32\ncolumns: 512\n"
    )
    out = tmp_path / "out"
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")]),
    }
    cmd = [*_cli(conf, out, "progress=false", "workers=2"), "source=marked"]
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    seen: set[int] = set()
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            seen |= set(_children(proc.pid))  # the workers and multiprocessing's helpers
            if len(list(markers.iterdir())) == 2:  # both workers are processing a segment
                break
            time.sleep(0.05)
        assert len(list(markers.iterdir())) == 2, "the workers did not start"
        seen |= set(_children(proc.pid))
        workers = [p for p, c in _children(proc.pid).items() if "spawn_main" in c]
        assert len(workers) == 2 and all(_alive(p) for p in workers)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(p) for p in workers):
            time.sleep(0.05)
        assert not [p for p in workers if _alive(p)], "workers outlived their killed parent"
        seg_dir = out / "segments"
        done = (
            [p for p in seg_dir.iterdir() if not p.name.startswith(".")] if seg_dir.exists() else []
        )
        assert done == []  # no segment was finished after the parent's death
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for p in seen:  # only processes this test saw its command start, if still those
            cmdline = Path(f"/proc/{p}/cmdline")
            if _alive(p) and b"multiprocessing" in cmdline.read_bytes():
                os.kill(p, signal.SIGKILL)


@pytest.mark.slow
def test_worker_processes_give_the_same_bytes(dataset, tmp_path):
    ref, _ = dataset
    summary = run(tmp_path, workers=2)
    assert summary["generated"] == 3
    assert tree(tmp_path) == tree(ref)


SIM = {"num_segments": 1, "frames_per_segment": 12, "lidar": {"columns": 360, "beams": 32}}


def test_simulator_end_to_end(tmp_path):
    sim = pytest.importorskip("dpocc.sources.sim")
    src = sim.SimSource(**SIM)
    grid = GridSpec(48, 48, 1 / 3)
    summary = generate_dataset(
        src,
        tmp_path,
        grid=grid,
        eogm=EogmConfig(),
        source_settings=SIM,
        dataset={
            "sequence_length": 6,
            "split": {"seed": 0, "fractions": {"train": 0.0, "val": 1.0, "test": 0.0}},
        },
    )
    man = load_manifest(tmp_path)
    assert summary["frames"] == 12 and man["counts"]["val"] == 7
    assert man["stats"]["moving_object_frames"]["vehicle"] > 0 and man["stats"]["mask_frames"] > 0
    check_items(ShardDataset(tmp_path, "val"), grid)


def check_items(ds, grid):
    ego = ego_footprint_mask(grid)
    for i in range(len(ds)):
        m, mask = ds[i]["masses"], ds[i]["mask"]
        assert m.min() >= 0 and (m.sum(1) <= 1 + 1e-3).all()
        assert set(mask.unique().tolist()) <= {0.0, 1.0}
        static, dynamic = split_static_dynamic(m, mask)
        assert ((static != 0) & (dynamic != 0)).sum() == 0 and torch_equal(static + dynamic, m)
        assert (m[:, 0][:, ego] == 1).all()
        # Free and occupied cells both present: the pipeline sees the simulated street.
        assert (m[:, 1] > 0.5).float().mean() > 0.2 and (m[:, 0] > 0.5).any()


@pytest.mark.slow
def test_simulator_cli_with_workers(tmp_path):
    pytest.importorskip("dpocc.sources.sim")
    if not (REPO / "dpocc" / "conf" / "source" / "sim.yaml").exists():
        pytest.skip("dpocc/conf/source/sim.yaml is not there yet")
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "dpocc.generate",
        "source=sim",
        "grid=small",
        f"out_dir={out}",
        f"hydra.run.dir={tmp_path / 'hydra'}",
        "source.num_segments=3",
        "source.frames_per_segment=25",
        "source.lidar.columns=512",
        "source.lidar.beams=32",
        "workers=2",
        "progress=false",
        "dataset.sequence_length=10",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    man = load_manifest(out)
    assert len(man["segments"]) == 3 and sum(man["counts"].values()) > 0
    assert "moving objects" in result.stdout
    for split in ("train", "val", "test"):
        check_items(ShardDataset(out, split), GridSpec(64, 64, 1 / 3))


def torch_equal(a, b) -> bool:
    return bool((a - b).abs().max() == 0)


def test_simulator_moving_objects_agree_with_true_speeds():
    sim = pytest.importorskip("dpocc.sources.sim")
    from dpocc.eogm.moving import moving_boxes, parse_thresholds

    src = sim.SimSource(**{**SIM, "num_segments": 1})
    seg = src.segment(src.segment_names()[0])
    th = parse_thresholds(None)
    checked = 0
    prev = seg.frame(0, return_truth=True)
    for k in range(1, 8):
        cur = seg.frame(k, return_truth=True)
        f0, t0, _ = prev
        f1, _, _ = cur
        moving = moving_boxes(f0.boxes, f0.world_from_vehicle, f1.boxes, f1.world_from_vehicle, th)
        in_next = np.isin(f0.boxes.track_id, f1.boxes.track_id)
        veh = f0.boxes.type == 1
        # Clearly fast vehicles are moving, clearly stopped ones are not (threshold 1.4 m/s).
        fast = veh & in_next & (t0.speed > 2.5)
        slow = veh & (t0.speed < 0.5)
        assert moving[fast].all() and not moving[slow].any()
        checked += int(fast.sum() + slow.sum())
        prev = cur
    assert checked > 5


@pytest.mark.parametrize("workers", [1, 2])
def test_a_terminated_generate_says_how_to_resume(tmp_path, workers):
    conf = tmp_path / "conf"
    write_toy_source_config(conf, num_segments=5, frames_per_segment=40, beams=16, columns=256)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = tmp_path / "out"
    proc = subprocess.Popen(
        _cli(conf, out, "progress=false", f"workers={workers}"),
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    seg_dir = out / "segments"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (seg_dir.exists() and any(seg_dir.iterdir())):
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143
    assert "stopped by SIGTERM" in err and "same command again resumes" in err
    assert "Traceback" not in err and "leaked semaphore" not in err
