"""Bird's-eye view of one simulated frame.

``python -m dpocc.sources.sim.bev --seed 0 --frame 50 --out bev.png`` draws the points in the
vehicle frame coloured by height, the labelled boxes coloured by class (solid and filled when
moving, dashed when stationary, by the thresholds of docs/decisions.md, "Moving objects") and
the ego's footprint.
"""

from __future__ import annotations

import argparse

import numpy as np

from dpocc.eogm.grid import EGO_FOOTPRINT
from dpocc.sources.frame import ObjectType

__all__ = ["draw_bev", "main"]

CLASS_COLORS = {
    int(ObjectType.VEHICLE): "tab:blue",
    int(ObjectType.PEDESTRIAN): "tab:red",
    int(ObjectType.CYCLIST): "tab:green",
    int(ObjectType.SIGN): "tab:orange",
    int(ObjectType.UNKNOWN): "tab:gray",
}


def draw_bev(frame, moving: np.ndarray, out: str, extent: float = 50.0, title: str = "") -> None:
    """Write a PNG of ``frame`` (points from :meth:`Frame.points_vehicle`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    from dpocc.sources.sim.geometry import rect_corners

    pts = frame.points_vehicle()
    m = (np.abs(pts[:, 0]) < extent) & (np.abs(pts[:, 1]) < extent)
    pts = pts[m]
    fig, ax = plt.subplots(figsize=(10, 10), dpi=110)
    ax.set_facecolor("black")
    sc = ax.scatter(
        pts[:, 0],
        pts[:, 1],
        c=np.clip(pts[:, 2], -0.5, 4.0),
        s=0.8,
        cmap="viridis",
        linewidths=0,
        rasterized=True,
    )
    fig.colorbar(sc, ax=ax, fraction=0.03, pad=0.01, label="height z (m, vehicle frame)")
    b = frame.boxes
    corners = rect_corners(b.center[:, 0], b.center[:, 1], b.heading, b.size[:, 0], b.size[:, 1])
    for i in range(len(b)):
        col = CLASS_COLORS.get(int(b.type[i]), "white")
        if moving[i]:
            ax.add_patch(Polygon(corners[i], closed=True, fc=col, ec="white", lw=1.2, alpha=0.45))
        else:
            ax.add_patch(Polygon(corners[i], closed=True, fill=False, ec=col, lw=1.0, ls="--"))
    x0, x1, y0, y1 = EGO_FOOTPRINT
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fc="magenta", ec="white", lw=1.5))
    ax.arrow(x1, 0, 2.0, 0, width=0.3, color="magenta")
    handles = [Rectangle((0, 0), 1, 1, fc=c, ec="white") for c in CLASS_COLORS.values()]
    labels = [ObjectType(k).name.lower() for k in CLASS_COLORS]
    handles.append(Rectangle((0, 0), 1, 1, fill=False, ec="white", ls="--"))
    labels.append("stationary (dashed)")
    handles.append(Rectangle((0, 0), 1, 1, fc="magenta"))
    labels.append("ego")
    ax.legend(handles, labels, loc="upper right", fontsize=8, facecolor="lightgray")
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    ax.set_title(title or f"{frame.segment}  t={frame.timestamp_micros}  {len(pts)} points")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main(argv=None) -> None:
    from dpocc.sources.sim.labels import moving_flags
    from dpocc.sources.sim.source import SimSource

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--segment", type=int, default=0, help="segment index")
    ap.add_argument("--frame", type=int, default=50)
    ap.add_argument("--columns", type=int, default=2650)
    ap.add_argument("--extent", type=float, default=50.0, help="half width of the view, m")
    ap.add_argument("--out", default="bev.png")
    args = ap.parse_args(argv)
    src = SimSource(
        num_segments=args.segment + 1,
        seed=args.seed,
        frames_per_segment=max(args.frame + 1, 2),
        lidar={"columns": args.columns},
    )
    seg = src.segment(src.segment_names()[args.segment])
    frame = seg.frame(args.frame)
    prev = seg.frame(args.frame - 1) if args.frame > 0 else None
    mov = moving_flags(prev, frame)
    speed = float(
        np.hypot(
            *np.diff(
                seg.ego_state(np.array([args.frame * 0.1 - 0.05, args.frame * 0.1 + 0.05]))[:, 3:5],
                axis=0,
            )[0]
        )
        / 0.1
    )
    title = (
        f"{frame.segment} frame {args.frame}: {int((frame.range_image[..., 0] > 0).sum())}"
        f" points, {len(frame.boxes)} boxes ({int(mov.sum())} moving), ego {speed:.1f} m/s"
    )
    draw_bev(frame, mov, args.out, args.extent, title)
    print(f"wrote {args.out}: {title}")


if __name__ == "__main__":
    main()
