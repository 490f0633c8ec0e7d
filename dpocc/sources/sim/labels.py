"""Moving / stationary classification of labelled boxes between consecutive frames.

An object is moving when its box centre moves, in 2-D, more than 0.14 m (vehicles) or 0.08 m
(every other type) between consecutive frames, both centres expressed in the same frame
(``inv(pose_t) @ pose_t+1 @ c_t+1``); docs/decisions.md, "Moving objects". An object absent
from either frame is not moving. (The eOGM pipeline has its own implementation, in which signs
never move; this one serves the simulator's statistics and pictures.)
"""

from __future__ import annotations

import numpy as np

from dpocc.sources.frame import Frame, ObjectType

__all__ = ["MOVING_THRESHOLD_M", "moving_flags"]

MOVING_THRESHOLD_M = {int(ObjectType.VEHICLE): 0.14}
OTHER_THRESHOLD_M = 0.08


def moving_flags(prev: Frame | None, cur: Frame) -> np.ndarray:
    """``(len(cur.boxes),)`` bool: which boxes of ``cur`` moved since ``prev``."""
    n = len(cur.boxes)
    out = np.zeros(n, dtype=bool)
    if prev is None or n == 0 or len(prev.boxes) == 0:
        return out
    rel = np.linalg.inv(prev.world_from_vehicle) @ cur.world_from_vehicle
    c = cur.boxes.center @ rel[:3, :3].T + rel[:3, 3]
    index = {t: i for i, t in enumerate(prev.boxes.track_id)}
    for i, tid in enumerate(cur.boxes.track_id):
        j = index.get(tid)
        if j is None:
            continue
        d = float(np.hypot(*(c[i, :2] - prev.boxes.center[j, :2])))
        thr = MOVING_THRESHOLD_M.get(int(cur.boxes.type[i]), OTHER_THRESHOLD_M)
        out[i] = d > thr
    return out
