"""Configuration of the synthetic driving world: scene, agents and LiDAR.

:class:`SimConfig` and its sections are the one home of every setting of the simulator, with its
default and its documentation: Hydra reads them as the structured config of ``source=sim``
(``dpocc/conf/source/sim.yaml``, registered by :func:`dpocc.schema.register`), so a key that is
not a field (``source.lidr.columns=1``) is refused with its name.

Every nested section may be given as a dataclass, a plain mapping or an OmegaConf ``DictConfig``
(what ``hydra.utils.instantiate`` passes); :func:`coerce` turns any of them into the dataclass
and rejects unknown keys and out-of-range values with an error naming the field and the value.
Ranges are ``(low, high)`` pairs from which one value is drawn per segment, street or agent.
Lengths are metres, speeds m/s, accelerations m/s^2, angles degrees unless a name says ``rad``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

__all__ = [
    "AgentsConfig",
    "ConfigError",
    "CyclistConfig",
    "EgoConfig",
    "LidarConfig",
    "PedestrianConfig",
    "SceneConfig",
    "SimConfig",
    "VehicleConfig",
    "coerce",
]


class ConfigError(ValueError):
    """A simulator setting is unknown or out of range."""


def _range(path: str, value: Any, *, lo: float | None = None, hi: float | None = None):
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path} must be a (low, high) pair of numbers, got {value!r}") from exc
    if a > b:
        raise ConfigError(f"{path} must have low <= high, got {value!r}")
    if lo is not None and a < lo:
        raise ConfigError(f"{path} must be >= {lo}, got {value!r}")
    if hi is not None and b > hi:
        raise ConfigError(f"{path} must be <= {hi}, got {value!r}")
    return (a, b)


def _num(
    path: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    strict_lo: bool = False,
) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path} must be a number, got {value!r}") from exc
    if lo is not None and (v < lo or (strict_lo and v == lo)):
        raise ConfigError(f"{path} must be {'>' if strict_lo else '>='} {lo}, got {value!r}")
    if hi is not None and v > hi:
        raise ConfigError(f"{path} must be <= {hi}, got {value!r}")
    return v


def _weights(path: str, value: Any, n: int | None = None) -> tuple[float, ...]:
    try:
        w = tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path} must be a list of numbers, got {value!r}") from exc
    if (n is not None and len(w) != n) or any(x < 0 for x in w) or sum(w) <= 0:
        need = f"{n} " if n is not None else ""
        raise ConfigError(
            f"{path} must be {need}non-negative weights with a positive sum, got {value!r}"
        )
    return w


@dataclass
class SceneConfig:
    """Procedural city: a grid of straight streets meeting at four-way signalised intersections.

    Attributes:
        block_length_m: distance between the curbs of consecutive cross streets.
        lane_count_weights: relative frequency of 1, 2 and 3 lanes per direction.
        lane_width_m: lane width of a street.
        parking_prob: probability that a street has a parking lane on both sides.
        parking_width_m: width of a parking lane.
        parking_occupancy: fraction of parking slots holding a parked (labelled) car (per
            street).
        sidewalk_width_m: sidewalk width (>= 3.6: two walking lanes, a furniture strip and a
            standing strip must fit).
        curb_height_m: height of sidewalks and lots above the carriageway.
        ground_slope_max: largest ground slope (rise over run) of the analytic ground plane.
        ground_undulation_m: amplitude of the smooth ground undulation (a few sinusoids).
        block_style_weights: relative frequency of block styles ``downtown``, ``residential``,
            ``industrial``, ``park``.
        left_turn_prob: probability that an intersection has protected left-turn phases.
        ped_crossing_prob: probability that an intersection has signalled crosswalks.
        green_s: green time of the straight-through phases.
        turn_green_s: green time of the turning phases.
        clearance_s: all-red time after each phase.
        decoration_radius_m: static scenery is built within this distance of the ego's path
            (the LiDAR sees 75 m).
    """

    block_length_m: tuple[float, float] = (60.0, 130.0)
    lane_count_weights: tuple[float, float, float] = (0.35, 0.45, 0.2)
    lane_width_m: tuple[float, float] = (3.2, 3.7)
    parking_prob: float = 0.6
    parking_width_m: float = 2.4
    parking_occupancy: tuple[float, float] = (0.3, 0.9)
    sidewalk_width_m: tuple[float, float] = (3.6, 6.0)
    curb_height_m: float = 0.15
    ground_slope_max: float = 0.02
    ground_undulation_m: float = 0.04
    block_style_weights: dict[str, float] = field(
        default_factory=lambda: {
            "downtown": 0.35,
            "residential": 0.35,
            "industrial": 0.15,
            "park": 0.15,
        }
    )
    left_turn_prob: float = 0.6
    ped_crossing_prob: float = 0.7
    green_s: tuple[float, float] = (12.0, 20.0)
    turn_green_s: tuple[float, float] = (4.0, 6.0)
    clearance_s: tuple[float, float] = (2.0, 3.0)
    decoration_radius_m: float = 100.0

    def validate(self, path: str = "scene") -> None:
        self.block_length_m = _range(f"{path}.block_length_m", self.block_length_m, lo=30.0)
        self.lane_count_weights = _weights(f"{path}.lane_count_weights", self.lane_count_weights, 3)
        self.lane_width_m = _range(f"{path}.lane_width_m", self.lane_width_m, lo=3.2, hi=4.5)
        self.parking_prob = _num(f"{path}.parking_prob", self.parking_prob, lo=0, hi=1)
        self.parking_width_m = _num(f"{path}.parking_width_m", self.parking_width_m, lo=2.2)
        self.parking_occupancy = _range(
            f"{path}.parking_occupancy", self.parking_occupancy, lo=0, hi=1
        )
        self.sidewalk_width_m = _range(f"{path}.sidewalk_width_m", self.sidewalk_width_m, lo=3.6)
        self.curb_height_m = _num(f"{path}.curb_height_m", self.curb_height_m, lo=0, hi=0.5)
        self.ground_slope_max = _num(
            f"{path}.ground_slope_max", self.ground_slope_max, lo=0, hi=0.1
        )
        self.ground_undulation_m = _num(
            f"{path}.ground_undulation_m", self.ground_undulation_m, lo=0, hi=0.5
        )
        styles = ("downtown", "residential", "industrial", "park")
        if not isinstance(self.block_style_weights, Mapping):
            raise ConfigError(
                f"{path}.block_style_weights must be a mapping of {styles}, "
                f"got {self.block_style_weights!r}"
            )
        bad = set(self.block_style_weights) - set(styles)
        if bad:
            raise ConfigError(
                f"{path}.block_style_weights has unknown style(s) {sorted(bad)}; "
                f"known: {list(styles)}"
            )
        w = _weights(
            f"{path}.block_style_weights", [self.block_style_weights.get(s, 0.0) for s in styles]
        )
        self.block_style_weights = dict(zip(styles, w, strict=True))
        self.left_turn_prob = _num(f"{path}.left_turn_prob", self.left_turn_prob, lo=0, hi=1)
        self.ped_crossing_prob = _num(
            f"{path}.ped_crossing_prob", self.ped_crossing_prob, lo=0, hi=1
        )
        self.green_s = _range(f"{path}.green_s", self.green_s, lo=1.0)
        self.turn_green_s = _range(f"{path}.turn_green_s", self.turn_green_s, lo=1.0)
        self.clearance_s = _range(f"{path}.clearance_s", self.clearance_s, lo=0.0)
        self.decoration_radius_m = _num(
            f"{path}.decoration_radius_m", self.decoration_radius_m, lo=0
        )


@dataclass
class VehicleConfig:
    """Cars, vans, trucks and buses (lane following with the intelligent driver model).

    Attributes:
        speed_factor: desired speed as a fraction of the street's speed limit (per vehicle;
            the limits are 8.5 to 16.5 m/s).
        max_speed: hard upper bound on speed.
        max_accel: largest acceleration.
        comfortable_decel: deceleration used to plan stops.
        max_decel: largest deceleration ever applied (bound checked by the tests).
        max_yaw_rate: largest yaw rate, rad/s; turns are driven slowly enough to respect it.
        max_lateral_accel: largest lateral acceleration in turns.
        time_headway_s: desired time gap to the vehicle ahead.
        min_gap: standstill gap to the vehicle ahead.
        long_vehicle_fraction: fraction of trucks and buses (they never turn).
    """

    speed_factor: tuple[float, float] = (0.7, 1.2)
    max_speed: float = 20.0
    max_accel: float = 2.5
    comfortable_decel: float = 2.5
    max_decel: float = 6.0
    max_yaw_rate: float = 0.8
    max_lateral_accel: float = 3.0
    time_headway_s: tuple[float, float] = (1.0, 1.8)
    min_gap: float = 2.0
    long_vehicle_fraction: float = 0.07

    def validate(self, path: str) -> None:
        _kin_validate(self, path)
        self.speed_factor = _range(f"{path}.speed_factor", self.speed_factor, lo=0.1, hi=2.0)
        self.long_vehicle_fraction = _num(
            f"{path}.long_vehicle_fraction", self.long_vehicle_fraction, lo=0, hi=1
        )


@dataclass
class PedestrianConfig:
    """Pedestrians walking on sidewalk lanes, crossing at signalled crosswalks, pausing.

    Attributes:
        speed: desired walking speed.
        max_speed / max_accel / comfortable_decel / max_decel / max_yaw_rate /
        max_lateral_accel / time_headway_s / min_gap: as for vehicles.
        pause_rate_per_s: rate of spontaneous stops while walking.
        pause_s: duration of such a stop.
        standing_fraction: fraction of pedestrians standing still for the whole segment.
    """

    speed: tuple[float, float] = (0.9, 1.6)
    max_speed: float = 2.5
    max_accel: float = 1.0
    comfortable_decel: float = 1.5
    max_decel: float = 3.0
    max_yaw_rate: float = 3.0
    max_lateral_accel: float = 3.0
    time_headway_s: tuple[float, float] = (0.6, 1.0)
    min_gap: float = 0.4
    pause_rate_per_s: float = 0.03
    pause_s: tuple[float, float] = (2.0, 10.0)
    standing_fraction: float = 0.3

    def validate(self, path: str) -> None:
        _kin_validate(self, path)
        self.speed = _range(f"{path}.speed", self.speed, lo=0.1, hi=self.max_speed)
        self.pause_rate_per_s = _num(f"{path}.pause_rate_per_s", self.pause_rate_per_s, lo=0)
        self.pause_s = _range(f"{path}.pause_s", self.pause_s, lo=0)
        self.standing_fraction = _num(
            f"{path}.standing_fraction", self.standing_fraction, lo=0, hi=1
        )


@dataclass
class CyclistConfig:
    """Cyclists riding in the rightmost lane like slow vehicles (straight on or turning right).

    Attributes:
        speed: desired riding speed.
        max_speed / max_accel / comfortable_decel / max_decel / max_yaw_rate /
        max_lateral_accel / time_headway_s / min_gap: as for vehicles.
    """

    speed: tuple[float, float] = (3.5, 7.0)
    max_speed: float = 9.0
    max_accel: float = 1.2
    comfortable_decel: float = 2.0
    max_decel: float = 4.0
    max_yaw_rate: float = 1.2
    max_lateral_accel: float = 2.5
    time_headway_s: tuple[float, float] = (1.0, 1.5)
    min_gap: float = 1.5

    def validate(self, path: str) -> None:
        _kin_validate(self, path)
        self.speed = _range(f"{path}.speed", self.speed, lo=0.1, hi=self.max_speed)


@dataclass
class EgoConfig:
    """The ego vehicle: a lane-following vehicle with a varied speed profile.

    Attributes:
        speed_factor: desired speed as a fraction of the street limit, redrawn every
            ``speed_change_s``.
        speed_change_s: interval between changes of the desired speed.
        stop_prob: probability, at each change, of a stop (desired speed 0) of ``stop_s``.
        stop_s: duration of such a stop.
        turn_weights: relative frequency of straight, right and left at intersections.
        stationary_prob: probability that the ego stays parked for the whole segment.
        max_accel / comfortable_decel / max_decel / time_headway_s / min_gap: as for vehicles
            (speed, yaw rate and lateral bounds are the vehicles').
    """

    speed_factor: tuple[float, float] = (0.4, 1.1)
    speed_change_s: tuple[float, float] = (3.0, 8.0)
    stop_prob: float = 0.1
    stop_s: tuple[float, float] = (2.0, 5.0)
    turn_weights: tuple[float, float, float] = (0.6, 0.25, 0.15)
    stationary_prob: float = 0.05
    max_accel: float = 2.0
    comfortable_decel: float = 2.5
    max_decel: float = 6.0
    time_headway_s: tuple[float, float] = (1.2, 1.8)
    min_gap: float = 2.5

    def validate(self, path: str) -> None:
        self.speed_factor = _range(f"{path}.speed_factor", self.speed_factor, lo=0, hi=2.0)
        self.speed_change_s = _range(f"{path}.speed_change_s", self.speed_change_s, lo=0.5)
        self.stop_prob = _num(f"{path}.stop_prob", self.stop_prob, lo=0, hi=1)
        self.stop_s = _range(f"{path}.stop_s", self.stop_s, lo=0)
        self.turn_weights = _weights(f"{path}.turn_weights", self.turn_weights, 3)
        self.stationary_prob = _num(f"{path}.stationary_prob", self.stationary_prob, lo=0, hi=1)
        for name in ("max_accel", "comfortable_decel", "max_decel", "min_gap"):
            setattr(self, name, _num(f"{path}.{name}", getattr(self, name), lo=0, strict_lo=True))
        if self.comfortable_decel > self.max_decel:
            raise ConfigError(
                f"{path}.comfortable_decel ({self.comfortable_decel}) must not "
                f"exceed {path}.max_decel ({self.max_decel})"
            )
        self.time_headway_s = _range(f"{path}.time_headway_s", self.time_headway_s, lo=0.1)


def _kin_validate(cfg: Any, path: str) -> None:
    for name in (
        "max_speed",
        "max_accel",
        "comfortable_decel",
        "max_decel",
        "max_yaw_rate",
        "max_lateral_accel",
        "min_gap",
    ):
        setattr(cfg, name, _num(f"{path}.{name}", getattr(cfg, name), lo=0, strict_lo=True))
    if cfg.comfortable_decel > cfg.max_decel:
        raise ConfigError(
            f"{path}.comfortable_decel ({cfg.comfortable_decel}) must not exceed "
            f"{path}.max_decel ({cfg.max_decel})"
        )
    cfg.time_headway_s = _range(f"{path}.time_headway_s", cfg.time_headway_s, lo=0.1)


@dataclass
class AgentsConfig:
    """Traffic: densities, the simulated neighbourhood, and per-class kinematics.

    Attributes:
        vehicle_density_per_km: moving-traffic vehicles per km of lane (drawn per segment).
        pedestrian_density_per_km: pedestrians per km of sidewalk (drawn per segment).
        cyclist_density_per_km: cyclists per km of street (drawn per segment).
        active_radius_m: agents are simulated within this distance of the ego; they appear
            at ``spawn_min_radius_m`` or farther and vanish beyond ``active_radius_m + 5``,
            i.e. never inside the LiDAR's range.
        spawn_min_radius_m: see ``active_radius_m``.
        warmup_s: traffic runs this long before the first frame so queues can form.
        vehicle: :class:`VehicleConfig`, cars, vans, trucks and buses.
        pedestrian: :class:`PedestrianConfig`.
        cyclist: :class:`CyclistConfig`.
        ego: :class:`EgoConfig`, the ego vehicle.
    """

    vehicle_density_per_km: tuple[float, float] = (10.0, 35.0)
    pedestrian_density_per_km: tuple[float, float] = (10.0, 70.0)
    cyclist_density_per_km: tuple[float, float] = (0.0, 4.0)
    active_radius_m: float = 110.0
    spawn_min_radius_m: float = 85.0
    warmup_s: float = 5.0
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    pedestrian: PedestrianConfig = field(default_factory=PedestrianConfig)
    cyclist: CyclistConfig = field(default_factory=CyclistConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)

    def validate(self, path: str = "agents") -> None:
        self.vehicle_density_per_km = _range(
            f"{path}.vehicle_density_per_km", self.vehicle_density_per_km, lo=0, hi=150
        )
        self.pedestrian_density_per_km = _range(
            f"{path}.pedestrian_density_per_km", self.pedestrian_density_per_km, lo=0, hi=400
        )
        self.cyclist_density_per_km = _range(
            f"{path}.cyclist_density_per_km", self.cyclist_density_per_km, lo=0, hi=50
        )
        self.active_radius_m = _num(f"{path}.active_radius_m", self.active_radius_m, lo=20)
        self.spawn_min_radius_m = _num(
            f"{path}.spawn_min_radius_m", self.spawn_min_radius_m, lo=0, hi=self.active_radius_m - 5
        )
        self.warmup_s = _num(f"{path}.warmup_s", self.warmup_s, lo=0, hi=120)


@dataclass
class LidarConfig:
    """A spinning 64-beam LiDAR like the Waymo TOP: its beams and mounting (docs/decisions.md,
    "TOP LiDAR calibration" and "Simulator").

    Attributes:
        beams: number of beams (range-image rows; Waymo TOP: 64).
        columns: range-image columns per spin (the Waymo TOP range image's width: 2650).
        inclination_min_deg / inclination_max_deg: lowest and highest beam; the beams are
            spread uniformly between them (ascending, Waymo order). -17.6 and +2.4 deg; the
            real TOP reaches about +2.5.
        mount_xyz: sensor position in the vehicle frame, m (Waymo TOP: 1.43, 0, 2.184).
        mount_yaw_deg: sensor yaw in the vehicle frame (Waymo TOP: about 148).
        max_range_m: returns farther than this are dropped (Waymo TOP: 75 m).
        range_noise_m: standard deviation of the Gaussian range noise.
        dropout_prob: probability that any return is lost.
        far_dropout_prob: extra loss probability at ``max_range_m``, growing as range^4.
        rolling_shutter: when true the ego (and each object) moves during the 0.1 s spin and
            every column has its own pose; when false the whole spin uses the frame pose.
        label_range_m: objects farther than this from the vehicle origin are not labelled.
        label_min_points: objects with fewer LiDAR returns than this are not labelled (1:
            objects without LiDAR returns are not labelled).
    """

    beams: int = 64
    columns: int = 2650
    inclination_min_deg: float = -17.6
    inclination_max_deg: float = 2.4
    mount_xyz: tuple[float, float, float] = (1.43, 0.0, 2.184)
    mount_yaw_deg: float = 148.0
    max_range_m: float = 75.0
    range_noise_m: float = 0.02
    dropout_prob: float = 0.02
    far_dropout_prob: float = 0.15
    rolling_shutter: bool = True
    label_range_m: float = 75.0
    label_min_points: int = 1

    def validate(self, path: str = "lidar") -> None:
        for name in ("beams", "columns"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 2:
                raise ConfigError(f"{path}.{name} must be an integer >= 2, got {v!r}")
        self.inclination_min_deg = _num(
            f"{path}.inclination_min_deg", self.inclination_min_deg, lo=-89, hi=89
        )
        self.inclination_max_deg = _num(
            f"{path}.inclination_max_deg", self.inclination_max_deg, lo=-89, hi=89
        )
        if self.inclination_max_deg <= self.inclination_min_deg:
            raise ConfigError(
                f"{path}.inclination_max_deg ({self.inclination_max_deg}) must "
                f"exceed {path}.inclination_min_deg ({self.inclination_min_deg})"
            )
        try:
            xyz = tuple(float(v) for v in self.mount_xyz)
        except (TypeError, ValueError) as exc:
            raise ConfigError(
                f"{path}.mount_xyz must be 3 numbers, got {self.mount_xyz!r}"
            ) from exc
        if len(xyz) != 3 or xyz[2] <= 0:
            raise ConfigError(
                f"{path}.mount_xyz must be 3 numbers with z > 0, got {self.mount_xyz!r}"
            )
        self.mount_xyz = xyz
        self.mount_yaw_deg = _num(f"{path}.mount_yaw_deg", self.mount_yaw_deg, lo=-360, hi=360)
        self.max_range_m = _num(f"{path}.max_range_m", self.max_range_m, lo=1)
        self.range_noise_m = _num(f"{path}.range_noise_m", self.range_noise_m, lo=0, hi=1)
        self.dropout_prob = _num(f"{path}.dropout_prob", self.dropout_prob, lo=0, hi=1)
        self.far_dropout_prob = _num(f"{path}.far_dropout_prob", self.far_dropout_prob, lo=0, hi=1)
        if not isinstance(self.rolling_shutter, bool):
            raise ConfigError(
                f"{path}.rolling_shutter must be true or false, got {self.rolling_shutter!r}"
            )
        self.label_range_m = _num(f"{path}.label_range_m", self.label_range_m, lo=0)
        if (
            isinstance(self.label_min_points, bool)
            or not isinstance(self.label_min_points, int)
            or self.label_min_points < 0
        ):
            raise ConfigError(
                f"{path}.label_min_points must be an integer >= 0, got {self.label_min_points!r}"
            )


@dataclass
class SimConfig:
    """Settings of :class:`dpocc.sources.sim.SimSource`: the structured config of ``source=sim``.

    ``hydra.utils.instantiate(cfg.source)`` builds the source (docs/simulator.md).

    Attributes:
        _target_: the class that ``hydra.utils.instantiate`` builds.
        num_segments: how many segments the source lists.
        seed: master seed; segment ``i`` is named ``sim-{seed}-{i:04d}``.
        frames_per_segment: frames per segment: 200 is 20 s at 10 Hz, like a Waymo segment
            [paper, IV-A].
        scene: :class:`SceneConfig`, the procedural city.
        agents: :class:`AgentsConfig`, the traffic.
        lidar: :class:`LidarConfig`, the sensor.
    """

    _target_: str = "dpocc.sources.sim.SimSource"
    num_segments: int = 10
    seed: int = 0
    frames_per_segment: int = 200
    scene: SceneConfig = field(default_factory=SceneConfig)
    agents: AgentsConfig = field(default_factory=AgentsConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)


T = TypeVar("T")


def _plain(value: Any) -> Any:
    """DictConfig/ListConfig -> plain containers (without importing omegaconf eagerly)."""
    mod = type(value).__module__
    if mod.startswith("omegaconf"):
        from omegaconf import OmegaConf

        return OmegaConf.to_container(value, resolve=True)
    return value


def coerce(cls: type[T], value: Any, path: str) -> T:
    """Build and validate a config dataclass from a dataclass, a mapping, a DictConfig or None.

    Raises:
        ConfigError: unknown key or bad value; the message names ``path.key`` and the value.
    """
    if value is None:
        obj = cls()
    elif isinstance(value, cls):
        obj = dataclasses.replace(value)
    else:
        value = _plain(value)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            value = dataclasses.asdict(value)
        if not isinstance(value, Mapping):
            raise ConfigError(
                f"{path} must be a mapping or {cls.__name__}, got {type(value).__name__}: {value!r}"
            )
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(value) - set(fields))
        if unknown:
            raise ConfigError(f"{path}: unknown key(s) {unknown}; known keys: {sorted(fields)}")
        kwargs = {}
        for key, v in value.items():
            sub = (
                fields[key].default_factory
                if fields[key].default_factory is not dataclasses.MISSING
                else None
            )
            if sub is not None and dataclasses.is_dataclass(sub):
                kwargs[key] = coerce(sub, v, f"{path}.{key}")
            elif isinstance(v, list):
                kwargs[key] = tuple(v)
            else:
                kwargs[key] = v
        obj = cls(**kwargs)
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            setattr(obj, f.name, coerce(type(v), v, f"{path}.{f.name}"))
    obj.validate(path)  # type: ignore[attr-defined]
    return obj
