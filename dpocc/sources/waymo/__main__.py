"""Command line: ``python -m dpocc.sources.waymo {export,info} ...``.

Examples::

    # two simulated 20 s segments at full TOP size, in the v2 layout
    python -m dpocc.sources.waymo export --seed 0 --segments 2 --out data/waymo-sim
    # small ones for a quick look
    python -m dpocc.sources.waymo export --segments 1 --frames 20 --columns 512 --out /tmp/w
    # check a root (real or simulated) and list its segments
    python -m dpocc.sources.waymo info --root data/waymo-sim
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from dpocc.sources.waymo.reader import WaymoSource
from dpocc.sources.waymo.schema import WaymoFormatError


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m dpocc.sources.waymo",
        description="Waymo Open Dataset v2 tools: export simulated segments, inspect a root.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("export", help="write simulated segments in the v2 parquet layout")
    e.add_argument("--out", required=True, help="root directory to write")
    e.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    e.add_argument("--segments", type=_positive, default=2, help="segments (default 2)")
    e.add_argument("--frames", type=_positive, default=200, help="frames per segment (200)")
    e.add_argument("--columns", type=_positive, default=2650, help="range-image width (2650)")
    e.add_argument("--beams", type=_positive, default=64, help="range-image height (64)")
    e.add_argument("--split", default="training", help="split directory (training)")
    e.add_argument("--compression", default="zstd", help="parquet codec (zstd)")
    i = sub.add_parser("info", help="check a v2 root and summarise its segments")
    i.add_argument("--root", required=True, help="root directory")
    i.add_argument("--split", default="training", help="split directory (training)")
    i.add_argument("--return-index", type=int, default=1, choices=(1, 2))
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    args = _parser().parse_args(argv)
    if args.command == "export":
        from dpocc.sources.waymo.writer import export_simulated

        t0 = time.perf_counter()
        names = export_simulated(
            args.out,
            seed=args.seed,
            segments=args.segments,
            frames=args.frames,
            columns=args.columns,
            beams=args.beams,
            split=args.split,
            compression=args.compression,
        )
        dt = time.perf_counter() - t0
        print(
            f"wrote {len(names)} segment(s) x {args.frames} frames "
            f"({args.beams} x {args.columns}) to {args.out}/{args.split} in {dt:.1f} s: "
            f"{', '.join(names)}"
        )
        return 0
    try:
        src = WaymoSource(args.root, split=args.split, return_index=args.return_index)
        names = src.segment_names()
        print(f"{src.split_dir}: {len(names)} segment(s)")
        for name in names:
            info = src.segment_info(name)
            seconds = (info["last_timestamp_micros"] - info["first_timestamp_micros"]) / 1e6
            print(
                f"  {name}: {info['frames']} frames over {seconds:.1f} s, TOP range image "
                f"{info['range_image_shape']}, {info['box_rows']} boxes, lasers "
                f"{info['lidar_laser_names']}"
            )
    except WaymoFormatError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
