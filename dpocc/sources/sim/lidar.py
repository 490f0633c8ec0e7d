"""A spinning 64-beam LiDAR (Waymo TOP-like) cast against analytic ground and primitives.

Geometry follows :func:`dpocc.sources.frame.range_image_to_points` exactly:
row 0 is the highest beam, column ``c`` looks at sensor azimuth
``((W - c - 0.5) / W * 2 - 1) * pi - atan2(E[1, 0], E[0, 0])``, and a pixel's ray starts at
the sensor origin of the vehicle pose of that column's firing time.

Timing convention: the sensor spins once per 0.1 s frame, clockwise seen from above (column
order = firing order); column ``c`` fires at ``t_frame + ((c + 0.5) / W - 0.5) * 0.1`` s, so
the column looking straight ahead fires at the frame timestamp, which is also the time of the
frame's ``world_from_vehicle`` pose.

Casting is vectorised over rays and primitives: each primitive is tested only against the
contiguous block of columns and rows it can subtend (slab test for oriented boxes, quadratics
for cylinders and ellipsoids), the pixels of all blocks in large chunks, and per pixel the
nearest surface wins, so occlusion and shadows are exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dpocc.sources.frame import (
    LidarCalibration,
    beam_inclinations_rows,
    column_azimuths,
    euler_to_rotation,
)
from dpocc.sources.sim.config import LidarConfig, coerce
from dpocc.sources.sim.primitives import (
    BOX,
    CYLINDER,
    ELLIPSOID,
    REFLECTIVITY,
    Primitives,
    mat,
)
from dpocc.sources.sim.world import Ground

__all__ = ["FRAME_PERIOD_S", "HIT_GROUND", "HIT_NONE", "HIT_OBJECT", "LidarModel", "Scan"]

FRAME_PERIOD_S = 0.1
HIT_NONE, HIT_GROUND, HIT_OBJECT = 0, 1, 2
_ASPHALT, _CONCRETE = mat("asphalt"), mat("concrete")
_BLOCK = 32  # columns per block of the ground-occlusion table
_CHUNK = 65536  # pixels tested at once (fastest of 2k-1M here: 256 kB per float32 array)


@dataclass
class Scan:
    """Result of one spin.

    Attributes:
        range_image: ``(beams, columns, 4)`` float32 range (m, -1 = no return), intensity,
            elongation, no-label-zone (always 0).
        pixel_pose: ``(beams, columns, 6)`` float32 vehicle -> world pose per pixel (roll,
            pitch, yaw rad; x, y, z m).
        hit_kind: ``(beams, columns)`` int8: 0 no return, 1 ground, 2 primitive.
        hit_obj: ``(beams, columns)`` int32 labelled-object index of the return, -1 otherwise.
        true_range: ``(beams, columns)`` float32 noise-free range of the nearest surface (inf
            where the ray hits nothing), before dropout and the range limit.
    """

    range_image: np.ndarray
    pixel_pose: np.ndarray
    hit_kind: np.ndarray
    hit_obj: np.ndarray
    true_range: np.ndarray


def pose_matrix(roll, pitch, yaw, x, y, z) -> np.ndarray:
    """``(4, 4)`` vehicle -> world transform from Euler angles (``Rz Ry Rx``) and position."""
    m = np.eye(4)
    m[:3, :3] = euler_to_rotation(np.float64(roll), np.float64(pitch), np.float64(yaw))
    m[:3, 3] = (x, y, z)
    return m


class LidarModel:
    """The sensor: calibration, beam directions, and :meth:`scan`."""

    def __init__(self, cfg: LidarConfig | dict | None = None):
        self.cfg = coerce(LidarConfig, cfg, "lidar")
        c = self.cfg
        yaw = math.radians(c.mount_yaw_deg)
        e = np.eye(4)
        e[:3, :3] = euler_to_rotation(np.float64(0.0), np.float64(0.0), np.float64(yaw))
        e[:3, 3] = c.mount_xyz
        inc = np.radians(np.linspace(c.inclination_min_deg, c.inclination_max_deg, c.beams))
        self.calibration = LidarCalibration(e, inc)
        self.beams, self.columns = c.beams, c.columns
        self.row_inc = beam_inclinations_rows(self.calibration, c.beams)  # descending
        az = column_azimuths(e, c.columns)
        u = np.stack(
            [
                np.cos(az)[None, :] * np.cos(self.row_inc)[:, None],
                np.sin(az)[None, :] * np.cos(self.row_inc)[:, None],
                np.broadcast_to(np.sin(self.row_inc)[:, None], (c.beams, c.columns)),
            ],
            axis=-1,
        )
        self.dir_vehicle = u @ e[:3, :3].T  # (B, W, 3) unit rays in the vehicle frame
        self._dir32 = tuple(
            np.ascontiguousarray(self.dir_vehicle[..., k], dtype=np.float32) for k in range(3)
        )
        w = c.columns
        self.col_offset_s = (
            ((np.arange(w) + 0.5) / w - 0.5) * FRAME_PERIOD_S if c.rolling_shutter else np.zeros(w)
        )

    # ---------------------------------------------------------------- helpers
    def column_of(self, psi: np.ndarray, dyaw: np.ndarray | None = None) -> np.ndarray:
        """Continuous column coordinate of vehicle-frame azimuth ``psi`` (frame-time yaw).

        ``dyaw`` is ``(W,)`` yaw of each column's pose minus the frame yaw (rolling shutter);
        the result can leave ``[0, W)`` and is meant to be taken modulo ``W``.
        """
        w = self.columns
        c = w / 2.0 - 0.5 - w * np.asarray(psi) / (2 * np.pi)
        if dyaw is not None:
            ci = np.clip(np.round(c).astype(np.int64) % w, 0, w - 1)
            c = c - w * dyaw[ci] / (2 * np.pi)
        return c

    # ---------------------------------------------------------------- main entry
    def scan(
        self,
        prims: Primitives,
        ground: Ground,
        col_pose: np.ndarray,
        frame_pose: np.ndarray,
        rng: np.random.Generator,
    ) -> Scan:
        """Cast one spin.

        Args:
            prims: primitives in the world frame.
            ground: the world ground.
            col_pose: ``(W, 6)`` vehicle -> world pose at each column's firing time (roll,
                pitch, yaw, x, y, z); with ``rolling_shutter=False`` pass the frame pose
                repeated.
            frame_pose: ``(4, 4)`` the frame's ``world_from_vehicle``.
            rng: noise, dropout and porosity draws.
        """
        cfg = self.cfg
        nb, w = self.beams, self.columns
        col_pose = np.asarray(col_pose, dtype=np.float64)
        if col_pose.shape != (w, 6):
            raise ValueError(f"col_pose must be ({w}, 6), got {col_pose.shape}")
        shift = np.asarray(frame_pose, dtype=np.float64)[:2, 3].copy()
        rot = euler_to_rotation(col_pose[:, 0], col_pose[:, 1], col_pose[:, 2])  # (W, 3, 3)
        trans = col_pose[:, 3:6].copy()
        trans[:, :2] -= shift
        sensor = self.calibration.extrinsic[:3, 3]
        origin = np.einsum("wij,j->wi", rot, sensor) + trans  # (W, 3) shifted world
        vx, vy, vz = self._dir32
        r32 = rot.astype(np.float32)
        dx, dy, dz = (
            r32[None, :, i, 0] * vx + r32[None, :, i, 1] * vy + r32[None, :, i, 2] * vz
            for i in range(3)
        )
        ox, oy, oz = (origin[:, k].astype(np.float32) for k in range(3))
        g = ground.shifted(shift, center=shift, radius=cfg.max_range_m + 10.0)

        t, surf_mat = self._cast_ground(g, ox, oy, oz, dx, dy, dz)
        kind = np.where(np.isfinite(t), HIT_GROUND, HIT_NONE).astype(np.int8)
        obj = np.full((nb, w), -1, dtype=np.int32)
        material = surf_mat

        frame_yaw = math.atan2(frame_pose[1, 0], frame_pose[0, 0])
        dyaw = (col_pose[:, 2] - frame_yaw + np.pi) % (2 * np.pi) - np.pi
        tilt = float(np.max(np.abs(col_pose[:, :2]))) + math.radians(1.0)
        if len(prims):
            self._cast_primitives(
                prims,
                shift,
                t,
                kind,
                obj,
                material,
                ox,
                oy,
                oz,
                dx,
                dy,
                dz,
                frame_yaw,
                dyaw,
                tilt,
                rng,
            )

        true_range = t.astype(np.float32)
        valid = np.isfinite(t) & (t <= cfg.max_range_m)
        r = t.astype(np.float32)
        if cfg.range_noise_m > 0:
            r = r + rng.normal(0.0, cfg.range_noise_m, size=r.shape).astype(np.float32)
        p_drop = (
            cfg.dropout_prob
            + cfg.far_dropout_prob * np.clip(np.where(valid, r, 0) / cfg.max_range_m, 0, 1) ** 4
        )
        valid &= rng.random(r.shape) >= p_drop
        valid &= r > 0
        refl = REFLECTIVITY[material]
        intensity = refl * (0.85 + 0.3 * rng.random(r.shape, dtype=np.float32))
        elong = 0.02 + 0.08 * rng.random(r.shape, dtype=np.float32)
        ri = np.zeros((nb, w, 4), dtype=np.float32)
        ri[..., 0] = np.where(valid, r, -1.0)
        ri[..., 1] = np.where(valid, intensity, 0.0)
        ri[..., 2] = np.where(valid, elong, 0.0)
        kind = np.where(valid, kind, HIT_NONE).astype(np.int8)
        obj = np.where(valid, obj, -1).astype(np.int32)
        pp = np.empty((nb, w, 6), dtype=np.float32)
        pp[:] = col_pose[None, :, :].astype(np.float32)
        return Scan(ri, pp, kind, obj, true_range)

    # ---------------------------------------------------------------- ground
    def _cast_ground(self, g: Ground, ox, oy, oz, dx, dy, dz):
        """Nearest ground hit per ray (carriageway, sidewalk top or curb face): ``(beams, W)``
        float32 range (m, inf: none) and int16 material. Only the beams with a ray that points
        down the ground plane are cast (the others hit nothing: inf, asphalt)."""
        a32, b32 = np.float32(g.slope[0]), np.float32(g.slope[1])
        down = np.flatnonzero(((dz - a32 * dx - b32 * dy) < -1e-6).any(axis=1))
        t = np.full(dx.shape, np.inf, dtype=np.float32)
        surf = np.full(dx.shape, _ASPHALT, dtype=np.int16)
        if len(down):
            rows = slice(down[0], down[-1] + 1)
            t[rows], surf[rows] = self._ground_hits(g, ox, oy, oz, dx[rows], dy[rows], dz[rows])
        return t, surf

    def _ground_hits(self, g: Ground, ox, oy, oz, dx, dy, dz):
        """:meth:`_cast_ground` of some beams: ``ox, oy, oz`` ``(W,)`` float32 ray origins,
        ``dx, dy, dz`` ``(rows, W)`` float32 unit directions (shifted world, m)."""
        a, b = g.slope
        tmax = self.cfg.max_range_m + 5.0
        raised_h = g.curb_height if (g.streets is not None and g.curb_height > 0) else 0.0

        # carriageway: the plane part exactly, then Newton steps on the undulation
        c0 = np.float32(a * g.offset[0] + b * g.offset[1])
        a32, b32 = np.float32(a), np.float32(b)
        den = dz - a32 * dx - b32 * dy
        with np.errstate(divide="ignore", invalid="ignore"):
            t_road = (c0 + a32 * ox + b32 * oy - oz) / den
        ok = (den < -1e-6) & (t_road > 0) & (t_road < tmax)
        t_road = np.where(ok, t_road, np.float32(tmax))
        fp = den
        if g.waves:
            for _ in range(2):
                px, py = ox + t_road * dx, oy + t_road * dy
                z, gx, gy = g.height_gradient(px, py)
                f = oz + t_road * dz - z
                fp = dz - gx * dx - gy * dy
                t_road = t_road - f / np.minimum(fp, np.float32(-1e-6))
        ok &= (t_road > 0) & (fp < -1e-6)
        surf = np.full(dx.shape, _ASPHALT, dtype=np.int16)
        if raised_h == 0.0:
            return np.where(ok, t_road, np.inf).astype(np.float32), surf
        # sidewalk level: one Newton step from the carriageway solution (exact for planes)
        t_top = t_road + np.float32(raised_h) / np.minimum(fp, np.float32(-1e-6))
        top_ok = ok & (t_top > 0)
        t_top = np.where(top_ok, t_top, np.inf).astype(np.float32)
        t_road = np.where(ok, t_road, np.inf).astype(np.float32)

        def raised(tt):
            fin = np.isfinite(tt)
            px = ox + np.where(fin, tt, 0) * dx
            py = oy + np.where(fin, tt, 0) * dy
            return ~g.is_road(px, py)

        top_raised = raised(t_top) & np.isfinite(t_top)
        road_raised = raised(t_road) & np.isfinite(t_road)
        t = np.where(top_raised, t_top, np.where(~road_raised, t_road, np.nan))
        face = np.isnan(t)  # entered a raised area between the two planes: the curb face
        if np.any(face):
            lo = np.where(np.isfinite(t_top), t_top, 0.0)[face]
            hi = t_road[face]
            hi = np.where(np.isfinite(hi), hi, lo + 1.0)
            oxf = np.broadcast_to(ox, dx.shape)[face]
            oyf = np.broadcast_to(oy, dx.shape)[face]
            dxf, dyf = dx[face], dy[face]
            for _ in range(10):
                mid = 0.5 * (lo + hi)
                r = ~g.is_road(oxf + mid * dxf, oyf + mid * dyf)
                hi = np.where(r, mid, hi)
                lo = np.where(r, lo, mid)
            t[face] = hi
        t = np.where(np.isnan(t), np.inf, t).astype(np.float32)
        surf = np.where(top_raised | face, _CONCRETE, _ASPHALT).astype(np.int16)
        return t, surf

    # ---------------------------------------------------------------- primitives
    def _cast_primitives(
        self,
        prims,
        shift,
        t,
        kind,
        obj,
        material,
        ox,
        oy,
        oz,
        dx,
        dy,
        dz,
        frame_yaw,
        dyaw,
        tilt,
        rng,
    ):
        cfg = self.cfg
        nb, w = self.beams, self.columns
        mid = w // 2
        cx = prims.cx - shift[0]
        cy = prims.cy - shift[1]
        rb = prims.bound_radius
        # distance from the sensor at mid-spin; cull beyond range
        dist = np.hypot(cx - ox[mid], cy - oy[mid])
        keep = dist - rb < cfg.max_range_m + 0.5
        idx = np.nonzero(keep)[0]
        if len(idx) == 0:
            return
        # iterate the centre column once with the origin at that column's firing time
        psi = np.arctan2(cy[idx] - oy[mid], cx[idx] - ox[mid]) - frame_yaw
        psi = (psi + np.pi) % (2 * np.pi) - np.pi
        cmid = np.round(self.column_of(psi, dyaw)).astype(np.int64) % w
        pox, poy, poz = ox[cmid].astype(np.float64), oy[cmid].astype(np.float64), oz[cmid]
        pcx, pcy = cx[idx], cy[idx]
        d = np.hypot(pcx - pox, pcy - poy)
        psi_c = np.arctan2(pcy - poy, pcx - pox) - frame_yaw
        psi_c = (psi_c + np.pi) % (2 * np.pi) - np.pi
        rbi = rb[idx]
        is_box = prims.kind[idx] == BOX
        # angular half span: boxes from their corners, round things from their radius
        half = np.where(d > rbi, np.arcsin(np.clip(rbi / np.maximum(d, 1e-9), 0, 1)), np.pi)
        if np.any(is_box):
            bi = np.nonzero(is_box)[0]
            j = idx[bi]
            c_, s_ = np.cos(prims.yaw[j]), np.sin(prims.yaw[j])
            hx, hy = prims.hx[j], prims.hy[j]
            lx = np.stack([hx, -hx, -hx, hx], 1)
            ly = np.stack([hy, hy, -hy, -hy], 1)
            qx = (pcx[bi])[:, None] + c_[:, None] * lx - s_[:, None] * ly - pox[bi][:, None]
            qy = (pcy[bi])[:, None] + s_[:, None] * lx + c_[:, None] * ly - poy[bi][:, None]
            rel = np.arctan2(qy, qx) - frame_yaw - psi_c[bi][:, None]
            rel = (rel + np.pi) % (2 * np.pi) - np.pi
            span_lo, span_hi = rel.min(1), rel.max(1)
            # sensor inside the footprint (in the box frame) -> all columns
            lpx = c_ * (pox[bi] - pcx[bi]) + s_ * (poy[bi] - pcy[bi])
            lpy = -s_ * (pox[bi] - pcx[bi]) + c_ * (poy[bi] - pcy[bi])
            inside = (np.abs(lpx) < hx + 0.3) & (np.abs(lpy) < hy + 0.3)
            lo_b = np.where(inside, -np.pi, span_lo)
            hi_b = np.where(inside, np.pi, span_hi)
            half_lo = -half.copy()
            half_hi = half.copy()
            half_lo[bi] = lo_b
            half_hi[bi] = hi_b
        else:
            half_lo, half_hi = -half, half
        # ego translation during the spin shifts near objects' azimuths: pad columns
        travel = float(np.hypot(ox[-1] - ox[0], oy[-1] - oy[0]))
        d_near = np.maximum(d - rbi, 0.05)
        pad = 2 + np.ceil(travel / d_near * w / (2 * np.pi)).astype(np.int64)
        c_a = self.column_of(psi_c + half_hi, dyaw)  # larger azimuth -> smaller column
        c_b = self.column_of(psi_c + half_lo, dyaw)
        col_lo = np.floor(c_a).astype(np.int64) - pad
        col_hi = np.ceil(c_b).astype(np.int64) + pad + 1  # exclusive
        full = (col_hi - col_lo >= w) | (half_hi - half_lo >= 2 * np.pi - 1e-6)
        # rows from the elevation bounds
        z0 = prims.z0[idx]
        z1 = prims.z1[idx]
        d_far = d + rbi
        el_hi = np.where(z1 > poz, np.arctan2(z1 - poz, d_near), np.arctan2(z1 - poz, d_far))
        el_lo = np.where(z0 < poz, np.arctan2(z0 - poz, d_near), np.arctan2(z0 - poz, d_far))
        inc_asc = self.row_inc[::-1]
        step = float(np.max(np.abs(np.diff(inc_asc)))) if nb > 1 else 0.0
        # rows are descending in inclination: row r = nb - 1 - ascending index
        a_lo = np.searchsorted(inc_asc, el_lo - tilt - step, side="left")
        a_hi = np.searchsorted(inc_asc, el_hi + tilt + step, side="right")  # exclusive
        row_lo = nb - a_hi
        row_hi = nb - a_lo  # exclusive
        # ground occlusion: rows whose ground hits are all nearer than the object are hidden
        nblk = (w + _BLOCK - 1) // _BLOCK
        tpad = np.full((nb, nblk * _BLOCK), np.inf, dtype=np.float32)
        tpad[:, :w] = t
        blk_max = tpad.reshape(nb, nblk, _BLOCK).max(axis=2)
        order = np.argsort(d_near)
        blocks = self._visible_blocks(order, row_lo, row_hi, col_lo, col_hi, full, blk_max, d_near)
        if len(blocks) == 0:
            return
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # float32 per-pixel terms every primitive's test shares, computed once: 1 / dz
            # (slabs), |d_xy|^2 and twice it (quadrics)
            dxy2 = dx * dx + dy * dy
            shared = (np.float32(1.0) / dz, dxy2, np.float32(2.0) * dxy2)
            self._hit_blocks(
                blocks,
                prims.take(idx),
                pcx,
                pcy,
                (ox, oy, oz, dx, dy, dz),
                shared,
                t,
                kind,
                obj,
                material,
                rng,
            )

    def _visible_blocks(self, order, row_lo, row_hi, col_lo, col_hi, full, blk_max, d_near):
        """The blocks of pixels each primitive is tested against, nearest primitive first.

        Args:
            order: ``(P,)`` the primitives in test order.
            row_lo, row_hi: ``(P,)`` rows ``[row_lo, row_hi)`` a primitive can subtend.
            col_lo, col_hi: ``(P,)`` columns ``[col_lo, col_hi)``, to be taken modulo ``W``.
            full: ``(P,)`` bool, the primitive spans every column.
            blk_max: ``(beams, ceil(W / _BLOCK))`` float32 farthest ground hit per row and
                block of ``_BLOCK`` columns, m.
            d_near: ``(P,)`` nearest horizontal distance of a primitive from the sensor, m.

        Returns:
            ``(B, 5)`` int64 blocks (primitive, r0, r1, c0, c1): each primitive's column range
            (two where it wraps around column 0), cut to the rows where some ground hit of the
            range is farther than the primitive; ranges without such a row are left out.
        """
        nb, w = self.beams, self.columns
        n = order[row_hi[order] > row_lo[order]]
        s0 = np.where(full[n], 0, col_lo[n] % w)
        e0 = np.where(full[n], w, s0 + (col_hi[n] - col_lo[n]))
        parts = 1 + (e0 > w)  # a range that wraps around column 0 is two
        n, s0, e0 = (np.repeat(v, parts) for v in (n, s0, e0))
        second = np.zeros(len(n), dtype=bool)
        second[np.cumsum(parts)[parts == 2] - 1] = True
        c0 = np.where(second, 0, s0)
        c1 = np.where(second, e0 - w, np.minimum(e0, w))
        # the maximum of blk_max over each range's blocks [b0, b1), per row: two overlapping
        # power-of-two windows of a sparse table
        b0, b1 = c0 // _BLOCK, (c1 - 1) // _BLOCK + 1
        levels = [blk_max]
        while 2 ** len(levels) <= blk_max.shape[1]:
            prev, half = levels[-1], 2 ** (len(levels) - 1)
            levels.append(np.maximum(prev[:, :-half], prev[:, half:]))
        table = np.full((len(levels), *blk_max.shape), -np.inf, dtype=np.float32)
        for k, lv in enumerate(levels):
            table[k, :, : lv.shape[1]] = lv
        lvl = np.frexp(b1 - b0)[1] - 1  # floor(log2(b1 - b0))
        rows = np.arange(nb)
        far = np.maximum(
            table[lvl[:, None], rows[None, :], b0[:, None]],
            table[lvl[:, None], rows[None, :], (b1 - 2**lvl)[:, None]],
        )
        lo, hi = row_lo[n][:, None], row_hi[n][:, None]
        vis = (rows >= lo) & (rows < hi) & (far > d_near[n][:, None])
        keep = vis.any(axis=1)
        vis = vis[keep]
        r0 = np.argmax(vis, axis=1)
        r1 = nb - np.argmax(vis[:, ::-1], axis=1)
        return np.stack([n[keep], r0, r1, c0[keep], c1[keep]], axis=1).astype(np.int64)

    def _hit_blocks(self, blocks, prims, pcx, pcy, rays, shared, t, kind, obj, material, rng):
        """Test every primitive against its blocks of pixels; the nearest hit of each pixel
        wins (``t``, ``kind``, ``obj``, ``material`` are updated in place). Call it with
        floating-point errors ignored.

        Args:
            blocks: ``(B, 5)`` int: primitive (index into ``prims``), rows ``[r0, r1)``,
                columns ``[c0, c1)``; in test order (nearest primitive first).
            prims: the primitives; ``pcx, pcy`` ``(P,)`` their centres in the shifted world, m.
            rays: ``ox, oy, oz`` ``(W,)`` float32 ray origins per column and ``dx, dy, dz``
                ``(beams, W)`` float32 unit directions, shifted world, m.
            shared: ``(beams, W)`` float32 ``1 / dz``, ``dx^2 + dy^2`` and twice it.
            t: ``(beams, W)`` float32 nearest range so far (the ground), m.

        The result equals testing the blocks one by one in order against a per-pixel
        nearest-hit buffer (strictly nearer wins, so on a tie the ground and then the earlier
        block win), with the same float32 operations per pixel; each porous primitive draws
        one ``rng.random`` float32 per pixel of its blocks, row-major, in block order. The
        pixels are tested in chunks of about :data:`_CHUNK`, kind by kind, so that the
        arrays stay in the cache.
        """
        pn, r0, r1, c0, c1 = blocks.T
        ncol = c1 - c0
        count = (r1 - r0) * ncol
        porous = prims.hit_prob[pn] < 1.0
        # one draw for all porous pixels, in block order: what one draw per block gives
        u = rng.random(int(count[porous].sum()), dtype=np.float32)
        u_first = np.cumsum(np.where(porous, count, 0)) - np.where(porous, count, 0)
        # one segment per block row; along a segment the pixels are consecutive
        nrow = r1 - r0
        seg_blk = np.repeat(np.arange(len(blocks)), nrow)
        seg_row = r0[seg_blk] + np.arange(len(seg_blk)) - np.repeat(np.cumsum(nrow) - nrow, nrow)
        seg_kind = prims.kind[pn[seg_blk]]
        t0 = t.reshape(-1)
        found = []
        for k in (BOX, CYLINDER, ELLIPSOID):
            segs = np.flatnonzero(seg_kind == k)
            if len(segs) == 0:
                continue
            chunk = np.cumsum(ncol[seg_blk[segs]]) // _CHUNK
            cuts = np.flatnonzero(np.diff(chunk)) + 1
            for part in np.split(segs, cuts):
                blk, row = seg_blk[part], seg_row[part]
                # u index of each segment's first pixel (row-major within its block)
                u_seg = np.where(porous[blk], u_first[blk] + (row - r0[blk]) * ncol[blk], -1)
                found.append(
                    self._hit_segments(
                        k, blk, row, pn, c0, ncol, prims, pcx, pcy, rays, shared, t0, u, u_seg
                    )
                )
        pix, tn, blk = (np.concatenate(v) for v in zip(*found, strict=True))
        if len(pix) == 0:
            return
        # per pixel the nearest hit and, of equally near ones, the earliest block
        best = t0.copy()
        np.minimum.at(best, pix, tn)
        near = tn == best[pix]
        pix, blk = pix[near], blk[near]
        first = np.full(len(t0), len(blocks), dtype=np.int64)
        np.minimum.at(first, pix, blk)
        win = blk == first[pix]
        pix, j = pix[win], pn[blk[win]]
        t0[pix] = best[pix]
        kind.reshape(-1)[pix] = HIT_OBJECT
        obj.reshape(-1)[pix] = prims.obj[j]
        material.reshape(-1)[pix] = prims.material[j]

    @staticmethod
    def _hit_segments(k, blk, row, pn, c0, ncol, prims, pcx, pcy, rays, shared, t0, u, u_seg):
        """The hits of primitives of kind ``k`` on row segments of their blocks that are nearer
        than ``t0`` and (porous primitives) pass their draw: ``(pixel, range, block)``
        arrays. Segment ``i`` is row ``row[i]`` of block ``blk[i]``; ``u_seg[i]`` is the
        index in ``u`` of its first pixel's draw (-1: not porous)."""
        ox, oy, oz, dx, dy, dz = rays
        inv_dz, dxy2, two_dxy2 = shared
        w = dx.shape[1]
        length = ncol[blk]
        start = np.cumsum(length) - length
        along = np.arange(int(length.sum()))

        def each(v):  # a per-segment value for each of its pixels
            return np.repeat(v, length)

        def running(first):  # first + 0, 1, 2, ... along each segment
            return each(first - start) + along

        cc = running(c0[blk])
        pix = running(row * w + c0[blk])
        j = pn[blk]
        sx, sy, sz = dx.reshape(-1)[pix], dy.reshape(-1)[pix], dz.reshape(-1)[pix]
        rox = ox[cc] - each(pcx[j].astype(np.float32))
        roy = oy[cc] - each(pcy[j].astype(np.float32))
        roz = oz[cc]
        z0 = each(prims.z0[j].astype(np.float32))
        z1 = each(prims.z1[j].astype(np.float32))
        if k == BOX:
            yaw = prims.yaw[j].tolist()
            c = each(np.array([math.cos(a) for a in yaw], dtype=np.float32))
            s = each(np.array([math.sin(a) for a in yaw], dtype=np.float32))
            hx = each(prims.hx[j].astype(np.float32))
            hy = each(prims.hy[j].astype(np.float32))
            lox = c * rox + s * roy
            loy = c * roy - s * rox
            ldx = c * sx + s * sy
            ldy = c * sy - s * sx
            inv = 1.0 / ldx
            t1 = (-hx - lox) * inv
            t2 = (hx - lox) * inv
            tn = np.minimum(t1, t2)
            tf = np.maximum(t1, t2)
            inv = 1.0 / ldy
            t1 = (-hy - loy) * inv
            t2 = (hy - loy) * inv
            tn = np.maximum(tn, np.minimum(t1, t2))
            tf = np.minimum(tf, np.maximum(t1, t2))
            inv = inv_dz.reshape(-1)[pix]
            t1 = (z0 - roz) * inv
            t2 = (z1 - roz) * inv
            tn = np.maximum(tn, np.minimum(t1, t2))
            tf = np.minimum(tf, np.maximum(t1, t2))
            hit = (tn <= tf) & (tn > 0)
        elif k == CYLINDER:
            r2 = each((prims.hx[j] * prims.hx[j]).astype(np.float32))
            a = dxy2.reshape(-1)[pix]
            b = 2.0 * (rox * sx + roy * sy)
            cq = rox * rox + roy * roy - r2
            disc = b * b - 4.0 * a * cq
            sq = np.sqrt(np.maximum(disc, 0))
            two_a = two_dxy2.reshape(-1)[pix]
            tn = (-b - sq) / two_a
            tf = (-b + sq) / two_a
            inv = inv_dz.reshape(-1)[pix]
            t1 = (z0 - roz) * inv
            t2 = (z1 - roz) * inv
            tn = np.maximum(tn, np.minimum(t1, t2))
            tf = np.minimum(tf, np.maximum(t1, t2))
            hit = (disc >= 0) & (tn <= tf) & (tn > 0)
        else:  # ellipsoid
            h0, h1, hr = prims.z0[j], prims.z1[j], prims.hx[j]
            cz = each((0.5 * (h0 + h1)).astype(np.float32))
            kz = each((hr / np.maximum(0.5 * (h1 - h0), 1e-6)).astype(np.float32))
            r2 = each((hr * hr).astype(np.float32))
            qz = (roz - cz) * kz
            dzk = sz * kz
            a = dxy2.reshape(-1)[pix] + dzk * dzk
            b = 2.0 * (rox * sx + roy * sy + qz * dzk)
            cq = rox * rox + roy * roy + qz * qz - r2
            disc = b * b - 4.0 * a * cq
            tn = (-b - np.sqrt(np.maximum(disc, 0))) / (2.0 * a)
            hit = (disc >= 0) & (tn > 0)
        keep = hit & (tn < t0[pix])
        if (u_seg >= 0).any():
            por = each(u_seg >= 0)
            ui = np.where(por, running(u_seg), 0)
            keep &= ~por | (u[ui] < each(prims.hit_prob[j]))
        keep = np.flatnonzero(keep)
        return pix[keep], tn[keep], each(blk)[keep]
