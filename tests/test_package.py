"""Installable, with its configs: the wheel ships every YAML of ``dpocc/conf/``; installed into
a fresh virtual environment, its entry points find them from any directory
(``pkg://dpocc.conf``); a user's own config folder joins with ``hydra.searchpath``."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from omegaconf import OmegaConf

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "dpocc" / "conf"
# What the wheel is made of (pyproject.toml: its packages and readme), copied out of the checkout
# so that the build's build/ and *.egg-info land elsewhere and no stale build/lib/ enters it.
SOURCES = ["pyproject.toml", "README.md", "dpocc", "hydra_plugins"]


def _pip(*args: str, python: str | Path = sys.executable) -> None:
    res = subprocess.run(
        [python, "-m", "pip", "--disable-pip-version-check", "-q", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("setuptools", reason="--no-build-isolation builds with this setuptools")
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        if (REPO / name).is_dir():
            ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
            shutil.copytree(REPO / name, src / name, ignore=ignore)
        else:
            shutil.copy2(REPO / name, src / name)
    out = tmp_path_factory.mktemp("wheel")
    _pip("wheel", str(src), "--no-deps", "--no-build-isolation", "-w", str(out))
    (whl,) = out.glob("dpocc-*.whl")
    return whl


@pytest.fixture(scope="module")
def venv(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh virtual environment with the wheel installed by its own pip (console scripts in
    bin/). The dependencies (torch, Lightning, Hydra, ...) are this environment's, joined by a
    ``.pth`` file rather than downloaded again; the checkout and this environment's editable
    dpocc are not on its path (a ``.pth`` line adds a folder, not the ``.pth`` files in it)."""
    env = tmp_path_factory.mktemp("venv") / "env"
    res = subprocess.run(
        [sys.executable, "-m", "venv", str(env)], capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, res.stderr[-3000:]
    python = env / "bin" / "python"
    purelib = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        timeout=60,
    ).stdout.strip()
    deps = [p for p in sys.path if p.endswith("site-packages")]
    Path(purelib, "dependencies.pth").write_text("\n".join(deps) + "\n")
    _pip("install", "--no-deps", str(wheel), python=python)
    return env


def _run_installed(venv: Path, cwd: Path, *cmd: str) -> subprocess.CompletedProcess:
    """``cmd`` from ``cwd`` (outside the checkout) in the fresh environment: its bin/ first on
    PATH, no PYTHONPATH."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PATH"] = os.pathsep.join([str(venv / "bin"), os.environ["PATH"]])
    env["PYTHONWARNINGS"] = "ignore"
    if cmd[0] == "python":
        cmd = (str(venv / "bin" / "python"), *cmd[1:])
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_the_wheel_holds_every_config(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    configs = sorted(p.relative_to(REPO).as_posix() for p in CONF.rglob("*.yaml"))
    assert "dpocc/conf/model_size/demo/double_prong.yaml" in configs  # nested folders too
    assert "dpocc/conf/hydra/launcher/slurm.yaml" in configs
    assert [c for c in configs if c not in names] == []
    assert "dpocc/conf/__init__.py" in names  # Hydra reads pkg://dpocc.conf only with it
    assert any(n.startswith("hydra_plugins/dpocc_optuna_sweeper/") for n in names)
    assert "hydra_plugins/dpocc_schemas/__init__.py" in names  # the structured configs


def test_dpocc_comes_from_the_installed_wheel(venv, tmp_path):
    code = "import dpocc, torch; print(dpocc.__file__)"
    res = _run_installed(venv, tmp_path, "python", "-c", code)
    assert res.returncode == 0, res.stderr[-2000:]
    assert Path(res.stdout.strip()).resolve().is_relative_to(venv.resolve()), res.stdout


@pytest.mark.parametrize(
    ("cmd", "expected"),
    [
        (["dpocc-train", "--cfg", "job"], "model._target_: dpocc.models.DoubleProng"),
        (["dpocc-train", "--help"], "model: double_prong, mim, prednet, predrnnpp, simvp, tau"),
        (["dpocc-generate", "--help"], "grid: cpu, demo, paper, small, tiny"),
        (["python", "-m", "dpocc.generate", "--cfg", "job"], "grid.height: 128"),
        (["dpocc-pipeline", "demo", "--help"], "converged, cpu_study, demo, paper"),
        (["dpocc-viz", "--help"], "Draw one eOGM window of a dataset"),
    ],
    ids=["train-cfg", "train-help", "generate-help", "generate-cfg", "pipeline-help", "viz-help"],
)
def test_installed_entry_points_find_their_configs(venv, tmp_path, cmd, expected):
    res = _run_installed(venv, tmp_path, *cmd)
    assert res.returncode == 0, res.stderr[-3000:]
    if "--cfg" in cmd:
        key, value = expected.split(": ")
        assert str(OmegaConf.select(OmegaConf.create(res.stdout), key)) == value, res.stdout[-3000:]
    else:
        assert expected in " ".join(res.stdout.split()), res.stdout[-3000:]


def _user_confs(root: Path) -> Path:
    """A config folder of the user's own with one model, ``my_net``, laid out like dpocc/conf/."""
    confs = root / "my_confs"
    (confs / "model").mkdir(parents=True)
    (confs / "model" / "my_net.yaml").write_text(
        "_target_: dpocc.models.PredNet\nstack_sizes: [2, 12, 24]\n"
    )
    (confs / "model_size" / "paper").mkdir(parents=True)  # size=paper: the widths as they are
    (confs / "model_size" / "paper" / "my_net.yaml").write_text("# @package model\n")
    return confs


def test_a_user_config_folder_adds_an_option(tmp_path):
    """``hydra.searchpath`` adds the folder to the package's configs (README, "Training")."""
    from hydra import compose, initialize_config_module
    from hydra.errors import MissingConfigException

    from dpocc.cli import CONF_MODULE

    confs = _user_confs(tmp_path)
    with initialize_config_module(CONF_MODULE, version_base="1.3"):
        cfg = compose("train", ["model=my_net", f"hydra.searchpath=[file://{confs}]"])
        with pytest.raises(MissingConfigException, match="my_net"):
            compose("train", ["model=my_net"])  # not an option without the folder
    assert cfg.model._target_ == "dpocc.models.PredNet"
    assert list(cfg.model.stack_sizes) == [2, 12, 24]
    assert cfg.data._target_ == "dpocc.data.OccupancyDataModule"  # the shipped configs still


@pytest.mark.slow  # imports torch and Lightning: about 10 s on a busy 2-core machine
def test_a_user_config_folder_with_the_installed_wheel(venv, tmp_path):
    """The README's command, ``dpocc-train model=my_net hydra.searchpath=[file://...]``, with
    dpocc installed from the wheel."""
    confs = _user_confs(tmp_path)
    args = ["model=my_net", f"hydra.searchpath=[file://{confs}]", "--cfg", "job"]
    res = _run_installed(venv, tmp_path, "dpocc-train", *args)
    assert res.returncode == 0, res.stderr[-3000:]
    cfg = OmegaConf.create(res.stdout)  # what --cfg job printed
    assert cfg.model._target_ == "dpocc.models.PredNet"
    assert list(cfg.model.stack_sizes) == [2, 12, 24]
