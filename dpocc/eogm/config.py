"""Settings of the eOGM pipeline: :class:`EogmConfig` with :class:`GroundConfig` and
:class:`MeasurementConfig`, the one home of every default.

Hydra reads them as the structured config of the ``eogm`` node (``dpocc.schema``): a setting
that is not a field (``eogm.alpah=1``) is refused with its name, and ``dpocc/conf/eogm/*.yaml``
hold only what differs from these defaults. Each default's source is in docs/decisions.md,
under the heading quoted with it: the paper, the authors' released code ([code]) or our
decision ([dpocc]).

This module loads neither torch nor the pipeline, so that composing a config (``--help``, Tab
completion) stays fast.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from dpocc.eogm.grid import EGO_FOOTPRINT
from dpocc.eogm.moving import DEFAULT_THRESHOLDS, parse_thresholds

__all__ = ["INTERPOLATIONS", "EogmConfig", "GroundConfig", "MeasurementConfig"]

INTERPOLATIONS = ("bilinear", "nearest")
"""How the previous posterior is resampled into the current grid (docs/decisions.md, "Temporal
fusion")."""


@dataclass(frozen=True)
class GroundConfig:
    """Settings of :class:`dpocc.eogm.ground.GroundSegmenter` (docs/decisions.md, "Ground
    segmentation", "Kerb step").

    Attributes:
        cell: cell edge of the ground grid, metres (1/3 m [code]).
        flatness: the threshold ``s``, metres (0.12 m [code]): a ground cell's points span
            less than this.
        max_step: a ground cell's max z lies within this of its reference height, metres;
            None (default) uses ``flatness``, the released code's single ``s``. Raise it to let
            the growth climb kerbs higher than ``s``: ``dpocc/conf/eogm/paper.yaml`` sets
            0.2 m [dpocc] ("Kerb step"; docs/eogm.md).
        seed_z: reference ground height (vehicle frame, metres) of the sensor's cell: the real
            ground under the sensor, z = 0, since the vehicle origin lies on the ground [dpocc]
            ("Vehicle frame and cell indexing").
    """

    cell: float = 1.0 / 3.0
    flatness: float = 0.12
    max_step: float | None = None
    seed_z: float = 0.0

    @property
    def step(self) -> float:
        """The height-difference threshold in use, metres."""
        return float(self.flatness if self.max_step is None else self.max_step)

    def __post_init__(self) -> None:
        for name in ("cell", "flatness", "max_step"):
            value = getattr(self, name)
            if name == "max_step" and value is None:
                continue
            if not isinstance(value, int | float) or not value > 0 or not math.isfinite(value):
                raise ValueError(f"eogm.ground.{name} must be a positive number, got {value!r}")
        if not isinstance(self.seed_z, int | float) or not math.isfinite(self.seed_z):
            raise ValueError(f"eogm.ground.seed_z must be a finite number, got {self.seed_z!r}")


@dataclass(frozen=True)
class MeasurementConfig:
    """Measurement masses and ray settings.

    The defaults and their sources: docs/decisions.md, "Measurement masses" (the masses:
    0.95 occupied, 0.95 free, vacuous unknown), "Ego footprint" (``ego_mass``) and "Free space"
    (the rays).

    Attributes:
        occupied_mass: m(O) of an occupied cell (0.95 [code]).
        free_mass: m(F) of a free cell (0.95 [code]).
        ego_mass: m(O) of the ego footprint cells (1.0 [code]).
        azimuth_bins: rays are grouped in this many azimuth bins; None uses the range image's
            column count, one bin per column (or 2048 for frames given as points).
        miss_range: 2-D length (metres) of a beam without a return; None: to the grid border.
    """

    occupied_mass: float = 0.95
    free_mass: float = 0.95
    ego_mass: float = 1.0
    azimuth_bins: int | None = None
    miss_range: float | None = None

    def __post_init__(self) -> None:
        for name in ("occupied_mass", "free_mass", "ego_mass"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
                raise ValueError(f"eogm.measurement.{name} must lie in [0, 1], got {v!r}")
        b = self.azimuth_bins
        if b is not None and (not isinstance(b, int) or isinstance(b, bool) or b < 8):
            raise ValueError(f"eogm.measurement.azimuth_bins must be an integer >= 8, got {b!r}")
        r = self.miss_range
        if r is not None and (not isinstance(r, int | float) or not r > 0):
            raise ValueError(f"eogm.measurement.miss_range must be positive or null, got {r!r}")


@dataclass(frozen=True)
class EogmConfig:
    """Settings of the per-frame pipeline (:class:`dpocc.eogm.pipeline.EogmPipeline`).

    The source of each default is in docs/decisions.md, under the heading quoted with it.

    Attributes:
        max_height: height filter: points at or above this z (metres, vehicle frame) are
            dropped from marking cells, ground segmentation and the mask (3.0 m [code],
            "Height filter").
        moving_thresholds: per-type centre displacement per frame (metres, 2-D, both centres
            in the same frame) above which an object is moving; keys vehicle, pedestrian,
            cyclist, unknown, sign; None: never (signs). 1.4 m/s for vehicles and 0.8 m/s for
            pedestrians and cyclists at 10 Hz [paper], the latter also for the unknown type
            [code] (:data:`dpocc.eogm.moving.DEFAULT_THRESHOLDS`, "Moving objects").
        box_enlarge: metres added to a moving box's length and to its width, not its height,
            for the dynamic points and mask (0.4 m [code], "Dynamic points and mask").
        ego_footprint: ``(x_min, x_max, y_min, y_max)`` metres, vehicle frame: its cells get
            m(O) = 1 in the output (the released code's rectangle,
            :data:`dpocc.eogm.grid.EGO_FOOTPRINT`, "Ego footprint").
        ground: :class:`GroundConfig`, the region-growing ground segmentation.
        measurement: :class:`MeasurementConfig`, the measurement masses and the rays.
        alpha: information aging: the previous posterior is discounted, ``m -> alpha m``,
            before it is combined with the new measurement (0.9 [code], "Information aging").
        interpolation: backward resampling of the previous posterior into the current grid,
            ``bilinear`` or ``nearest`` (bilinear [dpocc], "Temporal fusion").
    """

    max_height: float = 3.0
    moving_thresholds: dict[str, float | None] = field(
        default_factory=lambda: dict(DEFAULT_THRESHOLDS)
    )
    box_enlarge: float = 0.4
    ego_footprint: tuple[float, float, float, float] = EGO_FOOTPRINT
    ground: GroundConfig = field(default_factory=GroundConfig)
    measurement: MeasurementConfig = field(default_factory=MeasurementConfig)
    alpha: float = 0.9
    interpolation: str = "bilinear"

    def __post_init__(self) -> None:
        if not isinstance(self.max_height, int | float) or not math.isfinite(self.max_height):
            raise ValueError(f"eogm.max_height must be a finite number, got {self.max_height!r}")
        if not isinstance(self.box_enlarge, int | float) or not self.box_enlarge >= 0:
            raise ValueError(f"eogm.box_enlarge must be >= 0 metres, got {self.box_enlarge!r}")
        fp = tuple(float(v) for v in self.ego_footprint)
        if len(fp) != 4 or not (fp[0] < fp[1] and fp[2] < fp[3]):
            raise ValueError(
                f"eogm.ego_footprint must be [x_min, x_max, y_min, y_max], got "
                f"{list(self.ego_footprint)}"
            )
        object.__setattr__(self, "ego_footprint", fp)
        thresholds = dict(DEFAULT_THRESHOLDS)
        thresholds.update({str(k).lower(): v for k, v in dict(self.moving_thresholds).items()})
        parse_thresholds(thresholds)  # validates
        object.__setattr__(self, "moving_thresholds", thresholds)
        if not isinstance(self.alpha, int | float) or not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"eogm.alpha must lie in [0, 1], got {self.alpha!r}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(
                f"eogm.interpolation must be one of {INTERPOLATIONS}, got {self.interpolation!r}"
            )

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> EogmConfig:
        """Build from a plain mapping (e.g. the ``eogm`` node of the Hydra config).

        Raises:
            ValueError: on an unknown key (named, with its section) or a bad value.
        """
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ValueError(f"eogm: unknown key(s) {unknown}; expected some of {sorted(known)}")
        sub = {"ground": GroundConfig, "measurement": MeasurementConfig}
        for name, kind in sub.items():
            if name in cfg and not isinstance(cfg[name], kind):
                node = dict(cfg[name] or {})
                allowed = {f.name for f in fields(kind)}
                bad = sorted(set(node) - allowed)
                if bad:
                    raise ValueError(
                        f"eogm.{name}: unknown key(s) {bad}; expected some of {sorted(allowed)}"
                    )
                cfg[name] = kind(**node)
        if "ego_footprint" in cfg:
            cfg["ego_footprint"] = tuple(cfg["ego_footprint"])
        return cls(**cfg)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (used in the manifest and the config hash)."""
        d = asdict(self)
        d["ego_footprint"] = list(self.ego_footprint)
        d["moving_thresholds"] = dict(sorted(self.moving_thresholds.items()))
        return d
