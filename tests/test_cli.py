"""Entry points on the command line: each ``--help`` lists its own config groups, and Tab
completion of the console scripts works from any directory (issue 13)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from dpocc.cli import config_groups
from dpocc.pipeline import main as pipeline_main

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "dpocc" / "conf"
TRAIN_GROUPS = ["data", "model", "size", "module", "stage", "loss", "trainer", "logger"]
TRAIN_GROUPS += ["callbacks"]
TRAIN_GROUPS += ["experiment", "debug"]
GENERATE_GROUPS = ["source", "grid", "eogm"]


def _env() -> dict[str, str]:
    path = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path, "PYTHONWARNINGS": "ignore"}


def _groups_section(text: str) -> dict[str, list[str]]:
    """``group: a, b (default: a)`` lines of the help's "Configuration groups" section."""
    lines = text.split("== Configuration groups ==")[1].split("== Config ==")[0].splitlines()
    groups = {}
    for line in lines:
        if ": " in line and "(default: " in line:
            group, rest = line.split(": ", 1)
            groups[group] = rest.split(" (default: ")[0].split(", ")
    return groups


def test_groups_come_from_each_defaults_list():
    assert list(config_groups("train")) == TRAIN_GROUPS
    assert config_groups("train")["size"] == "paper"
    assert list(config_groups("generate")) == GENERATE_GROUPS


@pytest.mark.parametrize(
    ("module", "groups", "foreign"),
    [
        ("dpocc.train", TRAIN_GROUPS, ["grid", "source", "eogm", "pipeline", "model_size"]),
        ("dpocc.generate", GENERATE_GROUPS, ["model", "stage", "pipeline", "size"]),
    ],
)
def test_help_lists_only_the_groups_the_entry_point_reads(tmp_path, module, groups, foreign):
    res = subprocess.run(
        [sys.executable, "-m", module, "--help"],
        cwd=tmp_path,  # not the repository: the configs are found from anywhere
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    listed = _groups_section(res.stdout)
    assert list(listed) == groups
    for group, options in listed.items():
        assert options == sorted(p.stem for p in (CONF / group).glob("*.yaml"))
    assert not set(foreign) & set(listed)
    assert f"dpocc-{module.split('.')[1]}" in res.stdout.splitlines()[0]


def test_pipeline_help_lists_its_presets(capsys):
    with pytest.raises(SystemExit):
        pipeline_main(["--help"])
    out = capsys.readouterr().out
    assert "converged, cpu_study, demo, paper" in " ".join(out.split())
    assert "Configuration groups" not in out


def _console_scripts(bin_dir: Path) -> None:
    """The console scripts of pyproject.toml, written the way pip writes them."""
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    for name, target in scripts.items():
        module, func = target.split(":")
        path = bin_dir / name
        path.write_text(
            f"#!{sys.executable}\nimport re\nimport sys\nfrom {module} import {func}\n"
            "if __name__ == '__main__':\n"
            "    sys.argv[0] = re.sub(r'(-script\\.pyw|\\.exe)?$', '', sys.argv[0])\n"
            f"    sys.exit({func}())\n"
        )
        path.chmod(0o755)


COMPLETE = """
set -e
eval "$({script} -sc install=bash)"
complete -p {script}
COMP_LINE='{line}'
COMP_POINT=${{#COMP_LINE}}
COMP_WORDS=($COMP_LINE)
COMP_CWORD=$(( ${{#COMP_WORDS[@]}} - 1 ))
hydra_bash_completion || true
printf 'reply:%s\\n' "${{COMPREPLY[@]}}"
"""


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
@pytest.mark.parametrize(
    ("script", "line", "expected"),
    [
        ("dpocc-train", "dpocc-train model=pr", ["model=prednet", "model=predrnnpp"]),
        (
            "dpocc-train",
            "dpocc-train -m model=mim,prednet size=",
            ["size=demo", "size=paper", "size=tiny"],
        ),
        ("dpocc-train", "dpocc-train model=prednet model.stack", ["model.stack_sizes."]),
        (
            "dpocc-generate",
            "dpocc-generate grid=",
            ["grid=cpu", "grid=demo", "grid=paper", "grid=small", "grid=tiny"],
        ),
    ],
)
def test_tab_completion_of_the_console_scripts(tmp_path, script, line, expected):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    _console_scripts(bin_dir)
    env = _env()
    env["PATH"] = os.pathsep.join([str(bin_dir), env["PATH"]])
    res = subprocess.run(
        ["bash", "-c", COMPLETE.format(script=script, line=line)],
        cwd=tmp_path,  # completion must not depend on the working directory
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"hydra_bash_completion {script}" in res.stdout  # registered for the script's name
    replies = [ln[len("reply:") :] for ln in res.stdout.splitlines() if ln.startswith("reply:")]
    assert replies == expected, res.stdout


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (
            ["loss.alpah=1"],
            "loss.alpah: no such setting (did you mean loss.alpha?); to add a new "
            "one, write +loss.alpah=1",
        ),
        (
            ["model=prednett"],
            "model=prednett: Could not find 'model/prednett' (did you mean "
            "model=prednet?); model is one of double_prong, mim, prednet, predrnnpp, simvp, tau",
        ),
        (
            ["-m", "model=prednet,mimm"],
            "model=mimm: Could not find 'model/mimm' (did you mean "
            "model=mim?); model is one of double_prong, mim, prednet, predrnnpp, simvp, tau",
        ),
        (["model=prednet", "model.stack_sizes=[2,4]", "+extra=1", "~callbacks.progress"], None),
        (["-m", "model=prednet,mim", "model.stack_sizes=[2,4]"], None),  # per job: Hydra's
        (["experiment=demo", "demo_lr.recursive=1e-4", "hydra.run.dir=x"], None),
    ],
)
def test_a_misspelt_override_is_one_line_with_the_closest_name(argv, line):
    from dpocc.overrides import unknown_override

    assert unknown_override("train", argv) == line


def test_generate_settings_are_checked_without_resolving_them():
    from dpocc.overrides import unknown_override

    # out_dir interpolates ${hydra:...}, which only Hydra's run sets: not resolved by the check
    assert unknown_override("generate", ["out_dir=x", "source.num_segments=3"]) is None
    assert unknown_override("generate", ["source.num_segmnts=3"]) == (
        "source.num_segmnts: no such setting (did you mean source.num_segments?); to add a new "
        "one, write +source.num_segmnts=3"
    )


def test_the_entry_point_prints_it_as_one_line(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "dpocc.generate", "grid=tinyy"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert res.returncode == 1
    assert res.stderr.strip().splitlines() == [
        "dpocc.generate: error: grid=tinyy: Could not find 'grid/tinyy' (did you mean "
        "grid=tiny?); grid is one of cpu, demo, paper, small, tiny"
    ]


def test_a_choice_whose_extra_is_missing_says_what_to_install(monkeypatch):
    import importlib.util

    from dpocc.overrides import unknown_override

    assert unknown_override("train", ["-m", "hydra/sweeper=optuna"]) is None  # installed here
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "optuna" else real(name, *a)
    )
    assert unknown_override("train", ["-m", "hydra/sweeper=optuna"]) == (
        "hydra/sweeper=optuna needs dpocc's optional dependencies 'search': pip install "
        "'dpocc[search]' (or, in a checkout, pip install -e '.[search]')"
    )


def test_config_folders_of_the_users_are_left_to_hydra():
    from dpocc.overrides import unknown_override

    argv = ["hydra.searchpath=[file:///my/confs]", "model=my_net", "model.width_of_mine=3"]
    assert unknown_override("train", argv) is None
