"""Shard format: atomic segments, manifest, windows, memory-mapped reader and its errors."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch

from dpocc.shards import (
    MANIFEST_NAME,
    ShardDataset,
    ShardError,
    assign_splits,
    build_manifest,
    eval_windows,
    load_manifest,
    train_windows,
    verify_dataset,
    write_manifest,
    write_segment,
)

H, W = 6, 5
DATASET = {
    "sequence_length": 4,
    "split": {"seed": 0, "fractions": {"train": 0.5, "val": 0.25, "test": 0.25}},
    "train": {"stride": 1, "min_run": None},
    "val": {"stride": 2},
    "test": {"stride": None},
}


def segment_arrays(seed, frames, dynamic_frames):
    rng = np.random.default_rng(seed)
    o = rng.uniform(0, 1, (frames, H, W))
    f = rng.uniform(0, 1, (frames, H, W)) * (1 - o)
    masses = np.stack([o, f], 1).astype(np.float16)
    mask = np.zeros((frames, H, W), np.uint8)
    for t in dynamic_frames:
        mask[t, t % H, 1] = 1
    return masses, mask


def segment_poses(seed, frames):
    """``(frames, 4, 4)`` poses driving along x with a turning yaw, distinct per segment."""
    poses = np.tile(np.eye(4), (frames, 1, 1))
    t = np.arange(frames)
    yaw = 0.05 * t + seed
    poses[:, 0, 0], poses[:, 0, 1] = np.cos(yaw), -np.sin(yaw)
    poses[:, 1, 0], poses[:, 1, 1] = np.sin(yaw), np.cos(yaw)
    poses[:, 0, 3], poses[:, 1, 3], poses[:, 2, 3] = 1.5 * t + 100 * seed, 0.1 * t, 0.25
    return poses


def make_dataset(root, n=4, frames=12):
    records = []
    arrays = {}
    for i in range(n):
        name = f"seg/{i}"  # a name that needs sanitizing
        dyn = range(frames) if i % 2 == 0 else [0, 1, 2, 5, 6, 7, 8, 9]
        masses, mask = segment_arrays(i, frames, dyn)
        poses = segment_poses(i, frames)
        arrays[name] = (masses, mask, poses)
        records.append(
            write_segment(
                root,
                name,
                masses,
                mask,
                timestamps=list(range(frames)),
                poses=poses,
                segment_hash="h",
                settings={"x": 1},
                stats={"frames": frames},
            )
        )
    man = build_manifest(
        records,
        settings={"x": 1},
        segment_hash="h",
        grid={"height": H, "width": W, "resolution": 0.5},
        dataset=DATASET,
    )
    write_manifest(root, man)
    return man, arrays


def test_windows_by_hand():
    # Runs of dynamic frames: [0, 3) (too short for 4), [5, 10) (length 5), [11, 16).
    cells = [1, 1, 1, 0, 0, 1, 1, 1, 1, 1, 0, 2, 2, 2, 2, 2]
    assert train_windows(cells, length=4, stride=1, min_run=4) == [5, 6, 11, 12]
    assert train_windows(cells, length=4, stride=2, min_run=4) == [5, 11]
    assert train_windows(cells, length=4, stride=1, min_run=6) == []
    assert train_windows([1] * 20, length=20, stride=1, min_run=20) == [0]
    assert eval_windows(20, 4, 4) == [0, 4, 8, 12, 16]
    assert eval_windows(199, 20, 20) == list(range(0, 180, 20))  # 9 windows, like the authors' code
    assert eval_windows(10, 4, 1) == list(range(7))
    assert eval_windows(3, 4, 1) == []


def test_assign_splits():
    names = [f"s{i:02d}" for i in range(20)]
    fr = {"train": 0.7, "val": 0.1, "test": 0.2}
    a = assign_splits(names, fr, seed=3)
    assert [len(a[k]) for k in ("train", "val", "test")] == [14, 2, 4]
    assert sorted(a["train"] + a["val"] + a["test"]) == names
    rev = assign_splits(list(reversed(names)), fr, seed=3)  # membership ignores source order
    assert all(set(rev[k]) == set(a[k]) for k in a)
    assert a == assign_splits(names, fr, seed=3)
    assert a != assign_splits(names, fr, seed=4)
    assert all(a[k] == sorted(a[k]) for k in a)  # source order kept within a split
    small = assign_splits(["a", "b", "c"], fr, seed=0)
    assert [len(small[k]) for k in ("train", "val", "test")] == [1, 1, 1]
    with pytest.raises(ShardError, match="sum to 1"):
        assign_splits(names, {"train": 0.5, "val": 0.1, "test": 0.1}, 0)
    with pytest.raises(ShardError, match="exactly the keys"):
        assign_splits(names, {"train": 1.0}, 0)


def test_roundtrip(tmp_path):
    man, arrays = make_dataset(tmp_path)
    loaded = load_manifest(tmp_path)
    assert loaded == json.loads(json.dumps(man))
    assert loaded["grid"] == {"height": H, "width": W, "resolution": 0.5}
    assert loaded["sequence_length"] == 4
    assert sum(loaded["counts"].values()) > 0
    for split in ("train", "val", "test"):
        ds = ShardDataset(tmp_path, split=split)
        assert len(ds) == loaded["counts"][split]
        for i in range(len(ds)):
            item = ds[i]
            masses, mask, poses = arrays[item["segment"]]
            s = item["start"]
            assert item["masses"].dtype == torch.float32 and item["masses"].shape == (4, 2, H, W)
            assert item["mask"].dtype == torch.float32 and item["mask"].shape == (4, H, W)
            assert item["poses"].dtype == torch.float64 and item["poses"].shape == (4, 4, 4)
            np.testing.assert_array_equal(item["masses"].numpy(), masses[s : s + 4])
            np.testing.assert_array_equal(item["mask"].numpy(), mask[s : s + 4])
            np.testing.assert_array_equal(item["poses"].numpy(), poses[s : s + 4])  # bit-exact
            if split == "train":
                assert item["mask"].flatten(1).sum(1).min() > 0
    # Train windows of the odd segments stay inside the run [5, 10).
    ds = ShardDataset(tmp_path, split="train")
    for seg, start in ds.windows:
        if seg in ("seg/1", "seg/3"):
            assert 5 <= start <= 6
    # Test windows do not overlap, validation windows use stride 2.
    assert [s for _, s in ShardDataset(tmp_path, "test").windows][:3] == [0, 4, 8]
    assert [s for _, s in ShardDataset(tmp_path, "val").windows][:5] == [0, 2, 4, 6, 8]
    # Picklable for DataLoader workers (the memory maps are not carried along).
    ds = ShardDataset(tmp_path, split="val")
    ds[0]
    clone = pickle.loads(pickle.dumps(ds))
    np.testing.assert_array_equal(clone[0]["masses"], ds[0]["masses"])
    assert isinstance(
        np.load(tmp_path / man["segments"]["seg/0"]["dir"] / "masses.npy", mmap_mode="r"), np.memmap
    )


def test_no_manifest_or_no_directory(tmp_path):
    with pytest.raises(ShardError, match=str(tmp_path)):
        ShardDataset(tmp_path, split="train")
    with pytest.raises(ShardError, match="no such dataset directory"):
        load_manifest(tmp_path / "missing")
    (tmp_path / MANIFEST_NAME).write_text("{not json")
    with pytest.raises(ShardError, match="unreadable manifest"):
        load_manifest(tmp_path)


def _first(man, split):
    return man["splits"][split]["windows"][0][0]


def test_corrupted_and_truncated_shards(tmp_path):
    man, _ = make_dataset(tmp_path)
    seg_dir = tmp_path / man["segments"]["seg/0"]["dir"]
    # Flip one byte in the data of seg/0's masses.
    path = seg_dir / "masses.npy"
    data = bytearray(path.read_bytes())
    data[-7] ^= 0xFF
    path.write_bytes(bytes(data))
    # Truncate seg/1's mask.
    path1 = tmp_path / man["segments"]["seg/1"]["dir"] / "mask.npy"
    path1.write_bytes(path1.read_bytes()[:-10])
    problems = verify_dataset(tmp_path)
    assert set(problems) == {"seg/0", "seg/1"}
    assert "corrupted" in problems["seg/0"] and str(path) in problems["seg/0"]
    assert "truncated" in problems["seg/1"] and str(path1) in problems["seg/1"]
    for split in ("train", "val", "test"):
        ds = ShardDataset(tmp_path, split)
        for i, (seg, _) in enumerate(ds.windows):
            if seg == "seg/0":
                with pytest.raises(ShardError, match=r"masses\.npy: corrupted"):
                    ds[i]
            elif seg == "seg/1":
                with pytest.raises(ShardError, match=r"mask\.npy: truncated"):
                    ds[i]
            else:  # the other segments stay readable
                assert ds[i]["masses"].shape == (4, 2, H, W)
    # skip_invalid leaves the broken segments out.
    all_windows = sum(load_manifest(tmp_path)["counts"].values())
    kept = 0
    for split in ("train", "val", "test"):
        ds = ShardDataset(tmp_path, split, skip_invalid=True)
        assert not {s for s, _ in ds.windows} & {"seg/0", "seg/1"}
        kept += len(ds)
        for i in range(len(ds)):
            ds[i]
    assert 0 < kept < all_windows


def test_bad_header_and_mismatching_manifest(tmp_path):
    man, _ = make_dataset(tmp_path)
    path = tmp_path / man["segments"]["seg/2"]["dir"] / "masses.npy"
    raw = bytearray(path.read_bytes())
    raw[:6] = b"XXXXXX"  # same size, broken header
    path.write_bytes(bytes(raw))
    with pytest.raises(ShardError, match=r"masses\.npy: not a readable \.npy"):
        ShardDataset(tmp_path, "train", verify="size")._open("seg/2")
    # A manifest whose recorded shape does not match the file.
    m = json.loads((tmp_path / MANIFEST_NAME).read_text())
    m["segments"]["seg/3"]["files"]["mask"]["shape"] = [12, H, W + 1]
    (tmp_path / MANIFEST_NAME).write_text(json.dumps(m))
    with pytest.raises(ShardError, match=r"mask\.npy: holds uint8 \[12, 6, 5\]"):
        ShardDataset(tmp_path, "train", verify="size")._open("seg/3")
    # Expected settings.
    with pytest.raises(ShardError, match="sequence_length is 4, expected 20"):
        ShardDataset(tmp_path, "val", expect={"sequence_length": 20})
    assert len(ShardDataset(tmp_path, "val", expect={"grid.height": H})) > 0
    # A window that does not fit its segment.
    m["splits"]["test"]["windows"].append(["seg/0", 11])
    (tmp_path / MANIFEST_NAME).write_text(json.dumps(m))
    with pytest.raises(ShardError, match=r"test window .* does not fit"):
        load_manifest(tmp_path)
    m["splits"]["test"]["windows"][-1] = ["nope", 0]
    m["format_version"] = 99
    (tmp_path / MANIFEST_NAME).write_text(json.dumps(m))
    with pytest.raises(ShardError, match="format_version 99 is not supported"):
        load_manifest(tmp_path)


def test_a_version_1_dataset_is_refused_with_the_command_to_regenerate_it(tmp_path):
    make_dataset(tmp_path)
    m = json.loads((tmp_path / MANIFEST_NAME).read_text())
    m["format_version"] = 1  # what the datasets without poses.npy say
    (tmp_path / MANIFEST_NAME).write_text(json.dumps(m))
    for opener in (load_manifest, ShardDataset):
        with pytest.raises(ShardError) as info:
            opener(tmp_path)
        msg = str(info.value)
        assert "\n" not in msg  # one line
        assert msg.startswith(f"{tmp_path / MANIFEST_NAME}: format_version 1 is not supported")
        assert f"python -m dpocc.generate out_dir={tmp_path} overwrite=true" in msg


def test_corrupted_poses_are_reported(tmp_path):
    man, _ = make_dataset(tmp_path)
    path = tmp_path / man["segments"]["seg/2"]["dir"] / "poses.npy"
    data = bytearray(path.read_bytes())
    data[-3] ^= 0x01
    path.write_bytes(bytes(data))
    assert set(verify_dataset(tmp_path)) == {"seg/2"}
    with pytest.raises(ShardError, match=r"poses\.npy: corrupted"):
        ShardDataset(tmp_path, "train")._open("seg/2")


def test_manifest_without_segments(tmp_path):
    man = build_manifest(
        [],
        settings={},
        segment_hash="h",
        grid={"height": H, "width": W, "resolution": 0.5},
        dataset=DATASET,
    )
    write_manifest(tmp_path, man)
    with pytest.raises(ShardError, match=rf"{tmp_path}: the manifest lists no segments"):
        ShardDataset(tmp_path, "train")


def test_write_segment_is_atomic_and_validates(tmp_path):
    masses, mask = segment_arrays(0, 3, [0])
    kw = {"timestamps": [0, 1, 2], "poses": segment_poses(0, 3), "segment_hash": "h"}
    with pytest.raises(ShardError, match="float16"):
        write_segment(tmp_path, "a", masses.astype(np.float32), mask, **kw)
    with pytest.raises(ShardError, match="3 timestamps for 2 frames"):
        write_segment(tmp_path, "a", masses[:2], mask[:2], **{**kw, "poses": kw["poses"][:2]})
    with pytest.raises(ShardError, match=r"poses must be \(3, 4, 4\)"):
        write_segment(tmp_path, "a", masses, mask, **{**kw, "poses": kw["poses"][:2]})
    rec = write_segment(tmp_path, "a", masses, mask, **kw)
    again = write_segment(tmp_path, "a", masses, mask, **kw)
    assert rec == again
    assert rec["files"]["poses"]["shape"] == [3, 4, 4]
    assert rec["files"]["poses"]["dtype"] == "float64"
    # Nothing but the finished segment directory is left behind.
    assert sorted(p.name for p in (tmp_path / "segments").iterdir()) == ["a"]
    assert sorted(p.name for p in (tmp_path / "segments" / "a").iterdir()) == [
        "mask.npy",
        "masses.npy",
        "poses.npy",
        "segment.json",
    ]


def test_stale_temporaries_of_dead_writers_are_removed(tmp_path):
    import subprocess
    import sys

    from dpocc.shards import remove_stale_temporaries

    seg = tmp_path / "segments"
    seg.mkdir()
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    dead_pid = int(dead.stdout)
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        (seg / f".tmp-{dead_pid}-abcd1234-a").mkdir()
        (seg / f".tmp-{alive.pid}-abcd1234-b").mkdir()
        (tmp_path / f".tmp-{dead_pid}-abcd1234-manifest.json").write_text("{}")
        (seg / "c").mkdir()
        removed = remove_stale_temporaries(tmp_path)
        assert sorted(p.name for p in removed) == [
            f".tmp-{dead_pid}-abcd1234-a",
            f".tmp-{dead_pid}-abcd1234-manifest.json",
        ]
        assert sorted(p.name for p in seg.iterdir()) == [f".tmp-{alive.pid}-abcd1234-b", "c"]
    finally:
        alive.kill()
        alive.wait()


def test_temporaries_of_another_machine_are_kept_until_stale(tmp_path):
    """A directory shared by jobs on several machines: a writer's process id means nothing on
    another machine, so its temporaries are left alone until FOREIGN_STALE_S old."""
    import os
    import time

    from dpocc.shards import FOREIGN_STALE_S, remove_stale_temporaries
    from dpocc.shards.writer import _TMP_RE, _host_tag, _temporary_name

    seg = tmp_path / "segments"
    seg.mkdir()
    other = "0123abcd" if _host_tag() != "0123abcd" else "4567cdef"
    dead_pid = 2**22 + 12345  # above Linux's pid_max: no such process here
    fresh = seg / f".tmp-{dead_pid}@{other}-abcd1234-a"
    stale = seg / f".tmp-{dead_pid}@{other}-abcd1234-b"
    mine = seg / f".tmp-{dead_pid}@{_host_tag()}-abcd1234-c"
    for p in (fresh, stale, mine):
        p.mkdir()
    old = time.time() - FOREIGN_STALE_S - 10
    os.utime(stale, (old, old))
    removed = remove_stale_temporaries(tmp_path)
    assert sorted(p.name for p in removed) == sorted([mine.name, stale.name])
    assert [p.name for p in seg.iterdir()] == [fresh.name]
    # This process names its temporaries with its pid and machine.
    m = _TMP_RE.match(_temporary_name(".tmp-", "e"))
    assert m and int(m.group(1)) == os.getpid() and m.group(2) == _host_tag()


def _rewrite_shard(root, segment, key, array):
    """Replace a shard file by ``array`` and record its size and checksum in the manifest, as a
    faulty writer would: the checksum is valid, only the values are bad."""
    from dpocc.shards.writer import _write_npy

    m = json.loads((root / MANIFEST_NAME).read_text())
    rec = m["segments"][segment]
    path = root / rec["dir"] / f"{key}.npy"
    rec["files"][key] = _write_npy(path, array)
    (root / MANIFEST_NAME).write_text(json.dumps(m))
    return path


@pytest.mark.parametrize(
    ("frame", "row", "col", "o", "f", "shown"),
    [
        (3, 2, 1, np.nan, 0.0, "m(O)=nan, m(F)=0"),
        (7, 0, 4, 0.75, 0.5, "m(O)=0.75, m(F)=0.5"),  # sum 1.25
        (0, 5, 0, 0.25, -0.125, "m(O)=0.25, m(F)=-0.125"),
        (11, 1, 1, np.inf, 0.0, "m(O)=inf"),
    ],
)
def test_invalid_masses_with_a_valid_checksum_name_file_and_frame(
    tmp_path, frame, row, col, o, f, shown
):
    _, arrays = make_dataset(tmp_path)
    masses = arrays["seg/2"][0].copy()
    masses[frame, :, row, col] = [o, f]
    path = _rewrite_shard(tmp_path, "seg/2", "masses", masses)
    man = load_manifest(tmp_path)
    split = next(s for s in ("train", "val", "test") if "seg/2" in man["splits"][s]["segments"])
    ds = ShardDataset(tmp_path, split)
    i = next(k for k, (seg, _) in enumerate(ds.windows) if seg == "seg/2")
    with pytest.raises(ShardError) as info:  # the checksum is right, the values are not
        ds[i]
    msg = str(info.value)
    assert msg.startswith(f"{path}: frame {frame}: invalid masses at row {row}, col {col}: ")
    assert shown in msg and "1 invalid cells in 1 of 12 frames" in msg and "\n" not in msg
    # The other segments stay readable, and verify="size" checks the values too.
    assert ds[next(k for k, (seg, _) in enumerate(ds.windows) if seg != "seg/2")]["masses"].shape
    with pytest.raises(ShardError, match=f"frame {frame}: invalid masses"):
        ShardDataset(tmp_path, split, verify="size")._open("seg/2")
    assert verify_dataset(tmp_path).keys() == {"seg/2"}


def test_mass_tolerance_accepts_float16_rounding_only(tmp_path):
    from dpocc.shards import MASS_TOLERANCE, check_values

    m = np.zeros((2, 2, 3, 3), np.float16)
    m[0, 0], m[0, 1] = np.float16(0.7), np.float16(0.3)  # rounds to a sum just above 1
    m[1, 0], m[1, 1] = np.float16(1.0), np.float16(MASS_TOLERANCE)  # 1 + 2^-10: the limit
    assert float(m[0, 0].astype(np.float32)[0, 0] + m[0, 1].astype(np.float32)[0, 0]) > 1
    check_values("masses", m, "ok")
    m[1, 1, 2, 2] = np.float16(2 * MASS_TOLERANCE)
    with pytest.raises(ShardError, match=r"bad: frame 1: invalid masses at row 2, col 2"):
        check_values("masses", m, "bad")


def test_bad_mask_values_and_non_finite_poses_are_reported(tmp_path):
    _, arrays = make_dataset(tmp_path)
    mask = arrays["seg/1"][1].copy()
    mask[6, 3, 2] = 255
    path = _rewrite_shard(tmp_path, "seg/1", "mask", mask)
    poses = arrays["seg/3"][2].copy()
    poses[9, 0, 3] = np.nan
    path3 = _rewrite_shard(tmp_path, "seg/3", "poses", poses)
    problems = verify_dataset(tmp_path)
    assert problems.keys() == {"seg/1", "seg/3"}
    assert problems["seg/1"].startswith(f"{path}: frame 6: dynamic mask value 255 at row 3, col 2")
    assert problems["seg/3"].startswith(f"{path3}: frame 9: the ego pose is not finite")


def test_write_segment_refuses_invalid_values(tmp_path):
    masses, mask = segment_arrays(0, 5, [0])
    kw = {"timestamps": list(range(5)), "poses": segment_poses(0, 5), "segment_hash": "h"}
    bad = masses.copy()
    bad[4, 1, 0, 0] = np.nan
    with pytest.raises(ShardError, match=r"segment 'a': frame 4: invalid masses at row 0, col 0"):
        write_segment(tmp_path, "a", bad, mask, **kw)
    bad_mask = mask.copy()
    bad_mask[2] = 2
    with pytest.raises(ShardError, match=r"segment 'a': frame 2: dynamic mask value 2"):
        write_segment(tmp_path, "a", masses, bad_mask, **kw)
    assert not (tmp_path / "segments").exists() or not list((tmp_path / "segments").iterdir())


def test_verify_command_lists_the_broken_shards(tmp_path):
    import subprocess
    import sys

    man, _ = make_dataset(tmp_path)
    cmd = [sys.executable, "-m", "dpocc.shards", "verify", str(tmp_path)]
    good = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert good.returncode == 0, good.stderr
    assert good.stdout.strip().splitlines()[-1].startswith(f"{tmp_path}: 4 segments, 48 frames")
    assert "all sound" in good.stdout and "BROKEN" not in good.stdout
    path = tmp_path / man["segments"]["seg/1"]["dir"] / "masses.npy"
    data = bytearray(path.read_bytes())
    data[-11] ^= 0x40
    path.write_bytes(bytes(data))
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 1
    lines = res.stdout.strip().splitlines()
    assert lines[0] == "BROKEN seg/1"
    assert lines[1].strip().startswith(f"{path}: corrupted: CRC-32")
    assert "1 broken" in lines[-1] and not [ln for ln in lines if "seg/0" in ln]
    missing = subprocess.run(
        [*cmd[:-1], str(tmp_path / "nope")], capture_output=True, text=True, timeout=120
    )
    assert missing.returncode == 1
    assert missing.stderr.strip() == (
        f"dpocc.shards verify: error: {tmp_path / 'nope'}: no such dataset directory"
    )


def test_the_writer_and_the_manifest_do_not_import_torch():
    """Only ``dpocc.shards.dataset`` imports torch: writing shards and reading or checking a
    manifest do without it, and ``ShardDataset`` is imported from the package on first use."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import dpocc.shards.manifest, dpocc.shards.writer, dpocc.shards.splits\n"
        "import dpocc.shards.verify\n"
        "from dpocc.shards import build_manifest, load_manifest, write_segment\n"
        "print('torch' in sys.modules)\n"
        "from dpocc.shards import ShardDataset\n"
        "print('torch' in sys.modules, ShardDataset.__module__)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    ).stdout.split("\n")
    assert out[:2] == ["False", "True dpocc.shards.dataset"]


def test_the_shards_modules_import_one_way():
    """format <- writer, splits <- manifest <- verify, dataset: no module of the package imports
    one after it in this order (or the package itself)."""
    import ast
    from pathlib import Path

    import dpocc.shards

    order = ["format", "writer", "splits", "manifest", "verify", "dataset"]
    package = Path(dpocc.shards.__file__).parent
    assert sorted(p.stem for p in package.glob("*.py")) == sorted([*order, "__init__", "__main__"])
    for k, name in enumerate(order):
        tree = ast.parse((package / f"{name}.py").read_text())
        imported = {
            node.module
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("dpocc.shards")
        }
        allowed = {f"dpocc.shards.{m}" for m in order[:k]}
        assert imported <= allowed, (name, imported - allowed)
    assert set(dpocc.shards.__all__) <= set(dir(dpocc.shards))
