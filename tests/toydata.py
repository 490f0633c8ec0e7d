"""A tiny synthetic eOGM dataset in the shard format (no LiDAR involved), for tests."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from dpocc.shards import build_manifest, write_manifest, write_segment

TOY_GRID = 16
TOY_SEQUENCE = 8
REPO = Path(__file__).resolve().parents[1]


def run_train_cli(args: list[str], cwd: Path, quiet: bool = True) -> subprocess.CompletedProcess:
    """``python -m dpocc.train *args`` in ``cwd``, the checkout and ``tests/`` (test callbacks
    such as ``signal_at``) on the path; ``quiet`` ignores Python warnings, otherwise the
    environment's warning filters are dropped so that a test sees every warning."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")])}
    env.pop("PYTHONWARNINGS", None)
    if quiet:
        env["PYTHONWARNINGS"] = "ignore"
    return subprocess.run(
        [sys.executable, "-m", "dpocc.train", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def toy_pose(segment: int) -> np.ndarray:
    """``(4, 4)`` world_from_vehicle of the standing ego of toy segment ``segment``."""
    yaw = 0.3 * segment
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    pose[:3, 3] = [10.0 * segment, 5.0, 0.5]
    return pose


def make_toy_dataset(
    root: Path,
    *,
    segments: int = 4,
    frames: int = 24,
    grid: int = TOY_GRID,
    sequence_length: int = TOY_SEQUENCE,
    seed: int = 0,
) -> Path:
    """Write eOGM shards of a square moving across a walled, partly unknown area.

    Masses are the measurement values of the eOGM (0.95 occupied / free); the moving square
    is the dynamic mask. Every frame has a moving object, so every segment is trainable. The ego
    stands still (the wall does not move in the grid): every frame of segment ``s`` has the pose
    :func:`toy_pose` ``(s)``.
    """
    rng = np.random.default_rng(seed)
    records = []
    for s in range(segments):
        masses = np.zeros((frames, 2, grid, grid), np.float32)
        mask = np.zeros((frames, grid, grid), np.uint8)
        masses[:, 1] = 0.95  # free
        masses[:, 1, :, : grid // 4] = 0.0  # an unknown strip
        masses[:, 0, 0, :], masses[:, 1, 0, :] = 0.95, 0.0  # a wall
        row = int(rng.integers(3, grid - 4))
        speed = int(rng.integers(1, 3))
        for t in range(frames):
            col = (2 + speed * t) % (grid - 2)
            masses[t, 0, row : row + 2, col : col + 2] = 0.95
            masses[t, 1, row : row + 2, col : col + 2] = 0.0
            mask[t, row : row + 2, col : col + 2] = 1
        name = f"toy-{s:03d}"
        records.append(
            write_segment(
                root,
                name,
                masses.astype(np.float16),
                mask,
                timestamps=[t * 100_000 for t in range(frames)],
                poses=np.broadcast_to(toy_pose(s), (frames, 4, 4)),
                segment_hash="toy",
            )
        )
    manifest = build_manifest(
        records,
        settings={"toy": True, "seed": seed},
        segment_hash="toy",
        grid={"height": grid, "width": grid, "resolution": 1 / 3},
        dataset={
            "sequence_length": sequence_length,
            "split": {"seed": 0, "fractions": {"train": 0.5, "val": 0.25, "test": 0.25}},
            "val": {"stride": 4},
        },
    )
    write_manifest(root, manifest)
    return root


class MarkedToySource:
    """A :class:`dpocc.eogm.toy.ToySource` that creates ``<marker_dir>/<segment>`` when it starts
    giving the frames of a segment: a test sees when generation workers are busy."""

    def __init__(self, marker_dir: str, **toy: object) -> None:
        from dpocc.eogm.toy import ToySource

        self.marker_dir = marker_dir
        self.toy = ToySource(**toy)

    def segment_names(self) -> list[str]:
        return self.toy.segment_names()

    def frames(self, name: str):
        Path(self.marker_dir, name).touch()
        yield from self.toy.frames(name)


class FullDisk:
    """A disk that takes ``budget`` more bytes, for tests of a full or read-only disk.

    Its :meth:`open` stands in for the builtin ``open`` of a module (``monkeypatch.setattr(module,
    "open", disk.open, raising=False)``): a file opened for writing whose path contains
    ``match`` (any, when None) writes until the budget, shared by all such files, is spent, then
    raises ``OSError(ENOSPC)`` with no file name, as a real ``write`` does; with ``error`` set
    (``errno.EROFS``, ``errno.EACCES``) opening such a file raises that error, naming the file,
    as a real ``open`` in a read-only directory does. Other files open as usual.
    """

    def __init__(self, budget: int = 0, match: str | None = None, error: int | None = None):
        self.left = int(budget)
        self.match = match
        self.error = error
        self.opened: list[str] = []

    def open(self, file, mode="r", *args, **kwargs):
        import builtins

        hit = any(c in mode for c in "wax+") and (self.match is None or self.match in str(file))
        if hit:
            self.opened.append(str(file))
            if self.error is not None:
                raise OSError(self.error, os.strerror(self.error), str(file))
        fh = builtins.open(file, mode, *args, **kwargs)
        return _FillingFile(fh, self) if hit else fh


class _FillingFile:
    """A file of a :class:`FullDisk`: ``write`` stops at the disk's budget."""

    def __init__(self, fh, disk: FullDisk) -> None:
        self._fh = fh
        self._disk = disk

    def write(self, data):
        import errno

        n = len(data) if isinstance(data, str) else memoryview(data).nbytes
        if n <= self._disk.left:
            self._disk.left -= n
            return self._fh.write(data)
        part = data[: self._disk.left] if isinstance(data, str) else bytes(data)[: self._disk.left]
        self._fh.write(part)
        self._disk.left = 0
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def __getattr__(self, name):
        return getattr(self._fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self._fh.close()


class DiskFullToySource:
    """A :class:`dpocc.eogm.toy.ToySource` whose segment ``full_segment`` meets a full disk while
    the file ``full_flag`` exists (it holds the bytes left, e.g. ``0``): in the process that
    generates that segment (a generation worker too), the shard writer's files of that segment
    stop at that budget (:class:`FullDisk`). Removing the file frees the space; the source's
    settings stay the same, so that the same command resumes."""

    def __init__(self, full_flag: str, full_segment: str, **toy: object) -> None:
        from dpocc.eogm.toy import ToySource

        self.full_flag = full_flag
        self.full_segment = full_segment
        self.toy = ToySource(**toy)

    def segment_names(self) -> list[str]:
        return self.toy.segment_names()

    def frames(self, name: str):
        flag = Path(self.full_flag)
        if name == self.full_segment and flag.exists():
            import dpocc.shards.writer as writer
            from dpocc.shards import segment_dir_name

            disk = FullDisk(int(flag.read_text() or 0), match=segment_dir_name(name))
            writer.open = disk.open
        yield from self.toy.frames(name)
