"""The whole study in one command: generate data, score the baselines, train both stages of
every model, evaluate, report. ``python -m dpocc.pipeline demo`` (``make demo``) or ``... paper``
(``make paper``).

A preset is ``dpocc/conf/pipeline/<name>.yaml``: the output folder, the overrides passed to
``dpocc.generate`` and ``dpocc.train``, the models, the baselines (:mod:`dpocc.baselines`,
scored into ``<out>/baselines/<name>/``) and the report's sequences. Every step skips work
already done, so an interrupted pipeline resumes where it stopped:

- generation resumes segment by segment (``dpocc.generate`` skips finished segments);
- a baseline result newer than the dataset's manifest is kept;
- a training run with ``metrics.json`` is done; one with a ``config.yaml`` but no
  ``metrics.json`` is resumed (``python -m dpocc.train resume=<run>``: its own config, the newest
  checkpoint, optimizer, epoch, step and position in the epoch restored);
- an evaluation newer than its checkpoint is kept.

Each step runs as its own process (the same commands a user would type, printed before running).
A step that fails stops the pipeline: the step prints its error, the pipeline one line naming the
step (exit status 1; ``HYDRA_FULL_ERROR=1`` shows the tracebacks).
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from dpocc import rundir
from dpocc.conf import CONF_DIR as _CONF
from dpocc.errors import ConfigError, DpoccError, full_error, one_line_errors

__all__ = ["Pipeline", "main"]

# The presets, package data (dpocc/conf/pipeline/): found from an installed wheel too.
CONF_DIR = _CONF / "pipeline"
STAGES = ("one_step", "recursive")


def _run(cmd: list[str]) -> None:
    print(f"\n$ {shlex.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    print(f"  ({time.perf_counter() - t0:.0f} s)", flush=True)


class Pipeline:
    """Runs one preset; see the module docstring.

    Args:
        preset: a preset name (``dpocc/conf/pipeline/<name>.yaml``) or a YAML path.
        overrides: ``key=value`` changes to the preset (OmegaConf dotlist), e.g.
            ``out=outputs/x`` or ``models=[prednet]``.
    """

    def __init__(self, preset: str, overrides: list[str] | None = None) -> None:
        path = Path(preset) if preset.endswith(".yaml") else CONF_DIR / f"{preset}.yaml"
        if not path.is_file():
            known = sorted(p.stem for p in CONF_DIR.glob("*.yaml"))
            raise FileNotFoundError(f"pipeline preset {preset!r} not found; known: {known}")
        cfg = OmegaConf.merge(OmegaConf.load(path), OmegaConf.from_dotlist(overrides or []))
        for key in ("out", "models", "generate", "train"):  # required fields
            if key not in cfg:
                raise ConfigError(f"{path}: the preset lacks the field {key!r}")
        self.cfg = cfg
        self.out = Path(str(cfg.out))
        self.data_root = Path(str(cfg.get("data_root") or self.out / "data"))
        self.python = sys.executable

    def run_dir(self, model: str, stage: str) -> Path:
        return self.out / "runs" / model / stage

    def baseline_dir(self, name: str) -> Path:
        return self.out / "baselines" / name

    def baselines(self) -> list[Path]:
        """Score each baseline of the preset on the test split (kept when newer than the
        dataset's manifest); returns their result directories."""
        from dpocc.shards import MANIFEST_NAME

        manifest = self.data_root / MANIFEST_NAME
        dirs = []
        for name in self.cfg.get("baselines") or []:
            out = self.baseline_dir(str(name))
            result = out / "test_metrics.json"
            if result.is_file() and result.stat().st_mtime > manifest.stat().st_mtime:
                print(f"scored already: {result}")
            else:
                _run(
                    [
                        self.python,
                        "-m",
                        "dpocc.evaluate",
                        "--baseline",
                        str(name),
                        "--data",
                        str(self.data_root),
                        "--out",
                        str(out),
                    ]
                )
            dirs.append(out)
        return dirs

    def generate(self) -> None:
        if self.cfg.get("data_root"):
            print(f"using the existing dataset {self.data_root}")
            return
        extra = list(self.cfg.get("extra_generate") or [])
        _run(
            [
                self.python,
                "-m",
                "dpocc.generate",
                *self.cfg.generate,
                *extra,
                f"out_dir={self.data_root}",
            ]
        )

    def train(self, model: str, stage: str) -> Path:
        run = self.run_dir(model, stage)
        if (run / rundir.METRICS).is_file():
            print(f"done already: {run}")
            return run
        if (run / rundir.CONFIG).is_file():  # started: everything else comes from its config
            _run([self.python, "-m", "dpocc.train", f"resume={run}"])
            return run
        cmd = [
            self.python,
            "-m",
            "dpocc.train",
            *self.cfg.train,
            f"model={model}",
            f"stage={stage}",
            f"data.root={self.data_root}",
            f"hydra.run.dir={run}",
            *(self.cfg.get("model_overrides") or {}).get(model, []),
        ]
        if stage == "recursive":
            cmd.append(f"init_from={self._stage1_checkpoint(model)}")
        _run(cmd)
        return run

    def _stage1_checkpoint(self, model: str) -> Path:
        return rundir.find_checkpoint(self.run_dir(model, "one_step"), "best")

    def evaluate(self, run: Path) -> None:

        result = rundir.eval_metrics(run, "test")
        ckpt = rundir.find_checkpoint(run, "best")
        if result.is_file() and result.stat().st_mtime > ckpt.stat().st_mtime:
            print(f"evaluated already: {result}")
            return
        _run([self.python, "-m", "dpocc.evaluate", str(run)])

    def report(self, runs: list[Path], baselines: list[Path] | None = None) -> Path:
        out = self.out / "report"
        seqs = [str(s) for s in self.cfg.get("report", {}).get("sequences", [0])]
        extra = ["--baselines", *map(str, baselines)] if baselines else []
        _run(
            [
                self.python,
                "-m",
                "dpocc.report",
                *map(str, runs),
                *extra,
                "--out",
                str(out),
                "--sequences",
                *seqs,
            ]
        )
        return out

    def run(self) -> dict[str, Any]:
        t0 = time.perf_counter()
        self.generate()
        baselines = self.baselines()
        final_runs = []
        for model in self.cfg.models:
            for stage in STAGES:
                run = self.train(model, stage)
            final_runs.append(run)
        for run in final_runs:
            self.evaluate(run)
        report = self.report(final_runs, baselines)
        minutes = (time.perf_counter() - t0) / 60
        print(f"\npipeline {self.cfg.get('name', '')} finished in {minutes:.1f} min")
        print(f"table: {report / 'table1.md'}\nfigures: {report}/")
        return {
            "report": str(report),
            "runs": [str(r) for r in final_runs],
            "baselines": [str(b) for b in baselines],
            "minutes": minutes,
        }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m dpocc.pipeline", description=__doc__.split("\n")[0])
    presets = ", ".join(sorted(path.stem for path in CONF_DIR.glob("*.yaml")))
    p.add_argument("preset", help=f"a preset of dpocc/conf/pipeline/ ({presets}) or a YAML path")
    p.add_argument("overrides", nargs="*", help="preset changes, e.g. out=outputs/x")
    args = p.parse_args(argv)
    with one_line_errors("dpocc.pipeline"):
        try:
            Pipeline(args.preset, args.overrides).run()
        except subprocess.CalledProcessError as exc:
            if full_error():
                raise
            cmd = exc.cmd if isinstance(exc.cmd, str) else shlex.join(map(str, exc.cmd))
            raise StepFailed(
                f"the step `{cmd}` failed (exit status {exc.returncode}); its error is above"
            ) from exc


class StepFailed(DpoccError):
    """A step of the pipeline exited with an error."""


if __name__ == "__main__":
    main()
