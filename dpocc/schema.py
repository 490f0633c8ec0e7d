"""The structured configs (Hydra schemas) behind ``dpocc/conf/generate.yaml``.

Every setting of ``python -m dpocc.generate`` has one home, a dataclass field with its default
and its documentation: the generation itself and its dataset (:class:`GenerateConfig`,
:class:`DatasetConfig`, here), the simulator (:class:`dpocc.sources.sim.config.SimConfig`) and
the eOGM pipeline (:class:`dpocc.eogm.config.EogmConfig`). :func:`register` stores them in
Hydra's ConfigStore, under ``schema/``:

- ``schema/generate``: :class:`GenerateConfig`, the first entry of ``generate.yaml``'s defaults
  list;
- ``schema/source/sim``: :class:`SimConfig`, the only entry of ``source/sim.yaml``'s;
- ``schema/source/waymo``: :class:`WaymoConfig`, the only entry of ``source/waymo.yaml``'s.

The YAML files keep what is not a default (the groups chosen, Hydra's own settings, a preset's
departures such as ``eogm/paper.yaml``'s ``ground.max_step``), so no value is written twice
(``tests/test_schema.py``). A structured config is closed: an override of a key that is not a
field fails with its name and the dataclass (``source.lidr.columns=1``: "Key 'lidr' not in
'SimConfig'"), and a value of the wrong type fails with the key (``workers=two``).

Hydra finds the schemas wherever the configs are read from (``pkg://dpocc.conf``, a folder, the
compose API): ``hydra_plugins/dpocc_schemas`` calls :func:`register` when Hydra starts.
Importing this module loads neither torch nor the pipeline.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf

from dpocc.eogm.config import EogmConfig
from dpocc.sources.sim.config import SimConfig

__all__ = [
    "DatasetConfig",
    "GenerateConfig",
    "SplitConfig",
    "SplitFractions",
    "TestWindows",
    "TrainWindows",
    "ValWindows",
    "WaymoConfig",
    "register",
    "structured",
]


@dataclass
class SplitFractions:
    """The share of the segments in each split (docs/decisions.md, "Split by segment").

    Attributes:
        train: training segments.
        val: validation segments.
        test: test segments.
    """

    train: float = 0.7
    val: float = 0.1
    test: float = 0.2


@dataclass
class SplitConfig:
    """Splits are made by segment [code]: a seeded shuffle of the segments, then these fractions.

    Attributes:
        seed: seed of the shuffle.
        fractions: :class:`SplitFractions`; they sum to 1.
    """

    seed: int = 0
    fractions: SplitFractions = field(default_factory=SplitFractions)


@dataclass
class TrainWindows:
    """Training windows (docs/decisions.md, "Training windows").

    Attributes:
        stride: frames between the starts of consecutive windows.
        min_run: windows lie in runs of at least this many consecutive frames with a non-empty
            dynamic mask and never cross a run [code]; None: ``sequence_length``.
    """

    stride: int = 1
    min_run: int | None = None


@dataclass
class ValWindows:
    """Validation windows overlap [code] (docs/decisions.md, "Validation and test windows"; the
    paper uses the first 780, see ``dpocc/conf/data/shards.yaml``).

    Attributes:
        stride: frames between the starts of consecutive windows.
    """

    stride: int = 1


@dataclass
class TestWindows:
    """Test windows do not overlap [code] (docs/decisions.md, "Validation and test windows").

    Attributes:
        stride: frames between the starts of consecutive windows; None: ``sequence_length``.
    """

    __test__ = False  # a class attribute, not a field: tells pytest this is not a test

    stride: int | None = None


@dataclass
class DatasetConfig:
    """Sequences and splits of a generated dataset (docs/decisions.md, "Sequences and splits").

    Attributes:
        sequence_length: frames per window: 20 consecutive frames (2 s at 10 Hz), 5 inputs and
            15 predicted [paper] ("Window length").
        split: :class:`SplitConfig`, which segments go to which split.
        train: :class:`TrainWindows`.
        val: :class:`ValWindows`.
        test: :class:`TestWindows`.
    """

    sequence_length: int = 20
    split: SplitConfig = field(default_factory=SplitConfig)
    train: TrainWindows = field(default_factory=TrainWindows)
    val: ValWindows = field(default_factory=ValWindows)
    test: TestWindows = field(default_factory=TestWindows)


@dataclass
class GenerateConfig:
    """The config of ``python -m dpocc.generate`` (``dpocc/conf/generate.yaml``).

    Attributes:
        out_dir: dataset directory (``manifest.json`` and ``segments/``); by default
            ``data/<source>`` (``dpocc/conf/data/shards.yaml`` reads ``data/sim``).
        overwrite: regenerate every segment and the manifest; otherwise finished segments are
            kept and a run with other settings is refused.
        workers: worker processes across segments (spawned); 0 runs in this process.
        progress: a rich progress bar on stderr.
        shard: one generation split across jobs sharing ``out_dir`` (a SLURM array, a
            multirun; docs/cluster.md, "Generating a dataset on many machines"). ``i/n``: this
            job is job ``i`` of ``n`` (0-based) and generates the segments whose index in the
            source's order is ``i`` modulo ``n``; it writes no manifest and prints the command
            that finishes the dataset. None: every segment, then the manifest.
        merge: generate nothing; check that every segment is there, sound and made with these
            settings (the jobs' overrides, without ``shard``), then write the manifest, the
            same as an unsplit run's.
        dataset: :class:`DatasetConfig`, the windows and the splits.
        source: where the Frames come from, the ``source`` group: ``sim``
            (:class:`dpocc.sources.sim.config.SimConfig`) or ``waymo``.
        grid: the eOGM grid, the ``grid`` group (:class:`dpocc.eogm.grid.GridSpec`).
        eogm: :class:`dpocc.eogm.config.EogmConfig`, the pipeline settings; the ``eogm`` group
            sets some of them (``paper``).
    """

    out_dir: str = "data/${hydra:runtime.choices.source}"
    overwrite: bool = False
    workers: int = 0
    progress: bool = True
    shard: str | None = None
    merge: bool = False
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    source: Any = MISSING
    grid: Any = MISSING
    eogm: EogmConfig = field(default_factory=EogmConfig)


@dataclass
class WaymoConfig:
    """The ``waymo`` source (``source=waymo``): :class:`dpocc.sources.waymo.WaymoSource`'s
    arguments, whose defaults are these (docs/waymo.md; docs/decisions.md, "Waymo Open
    Dataset"). Here rather than beside the reader so that composing a config loads no pyarrow.

    Attributes:
        _target_: the class ``hydra.utils.instantiate(cfg.source)`` builds.
        root: directory holding ``{split}/{component}/{segment_context_name}.parquet`` for the
            components lidar, lidar_calibration, lidar_pose, lidar_box, vehicle_pose.
            Mandatory.
        split: sub-directory of ``root``: ``training``, ``validation`` or ``testing``. dpocc's
            own train/val/test split is made by segment (``dataset.split``; docs/decisions.md,
            "Split by segment").
        segments: None: every segment of the split (sorted); or a list of segment context
            names, in order.
        return_index: 1 = first return (the paper's input is the TOP LiDAR's first return),
            2 = second return (the same per-pixel pose).
    """

    _target_: str = "dpocc.sources.waymo.WaymoSource"
    root: str = MISSING
    split: str = "training"
    segments: Any = None  # checked by WaymoSource: a list of names, one-line errors
    return_index: int = 1


def structured(cls: type) -> DictConfig:
    """The structured config of ``cls`` with overrides allowed everywhere: OmegaConf makes the
    node of a frozen dataclass (:class:`EogmConfig` and its sections) read-only, which would
    refuse every ``eogm.*`` override. The types and the closed key sets stay."""
    node = OmegaConf.structured(cls)

    def open_(cfg: DictConfig | ListConfig) -> None:
        OmegaConf.set_readonly(cfg, None)
        keys = range(len(cfg)) if isinstance(cfg, ListConfig) else list(cfg.keys())
        for key in keys:
            child = cfg._get_node(key)
            if isinstance(child, DictConfig | ListConfig):
                open_(child)

    open_(node)
    return node


def register() -> None:
    """Store the schemas in Hydra's ConfigStore (``schema/generate``, ``schema/source/sim``,
    ``schema/source/waymo``)."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    store.store(group="schema", name="generate", node=structured(GenerateConfig))
    store.store(group="schema/source", name="sim", node=structured(SimConfig))
    store.store(group="schema/source", name="waymo", node=structured(WaymoConfig))
