"""The whole study in one command: generate data, score the baselines, train both stages of
every model, evaluate, report. ``python -m dpocc.pipeline demo`` (``make demo``) or ``... paper``
(``make paper``).

A preset is ``dpocc/conf/pipeline/<name>.yaml``: the output folder, the overrides passed to
``dpocc.generate`` and ``dpocc.train``, the models, the baselines (:mod:`dpocc.baselines`,
scored into ``<out>/baselines/<name>/``) and the report's sequences. Every step skips work
already done, so an interrupted pipeline resumes where it stopped:

- generation resumes segment by segment (``dpocc.generate`` skips finished segments);
- a baseline result newer than the dataset's manifest is kept;
- a training run with ``metrics.json`` is done; one with a ``config.yaml`` and a checkpoint but
  no ``metrics.json`` is resumed (``python -m dpocc.train resume=<run>``: its own config, the
  newest checkpoint, optimizer, epoch, step and position in the epoch restored); one that died
  before its first checkpoint starts again in place;
- an evaluation newer than its checkpoint is kept.

``seeds: {model: [0, 1, 2]}`` trains a model once per seed, into
``<out>/runs/<model>/seed<k>/<stage>`` (the others into ``<out>/runs/<model>/<stage>``); the report
averages each window over the seeds of one configuration (:mod:`dpocc.paired`). ``jobs: N`` runs
N chains (both stages and the evaluation of one model and seed) side by side, each step's output
in ``<out>/logs/<model>[-seed<k>]-<step>.log``; after a failure no new step starts, the running
ones finish, and the pipeline stops with the first error. Every training step's wall-clock
seconds are added up in ``<out>/timings.json``.

Each step runs as its own process (the same commands a user would type, printed before running).
A step that fails stops the pipeline: the step prints its error, the pipeline one line naming the
step (exit status 1; ``HYDRA_FULL_ERROR=1`` shows the tracebacks).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from dpocc import rundir
from dpocc.atomic import write_text
from dpocc.conf import CONF_DIR as _CONF
from dpocc.errors import ConfigError, DpoccError, full_error, one_line_errors

__all__ = ["Pipeline", "main"]

# The presets, package data (dpocc/conf/pipeline/): found from an installed wheel too.
CONF_DIR = _CONF / "pipeline"
STAGES = ("one_step", "recursive")


def _run(cmd: list[str], log: Path | None = None) -> float:
    """Runs one step; returns its seconds. With ``log``, the step's output goes to that file
    (parallel steps: their outputs would interleave) and its last lines are shown if it fails."""
    print(f"\n$ {shlex.join(cmd)}" + (f"\n  (output: {log})" if log else ""), flush=True)
    t0 = time.perf_counter()
    if log is None:
        subprocess.run(cmd, check=True)
    else:
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("a") as out:
            done = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT)
        if done.returncode:
            tail = log.read_text(errors="replace").splitlines()[-15:]
            print("\n".join(f"  | {line}" for line in tail), flush=True)
            done.check_returncode()
    seconds = time.perf_counter() - t0
    print(f"  ({seconds:.0f} s{f': {log.stem}' if log else ''})", flush=True)
    return seconds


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
        self.path = path
        self.out = Path(str(cfg.out))
        self.data_root = Path(str(cfg.get("data_root") or self.out / "data"))
        self.python = sys.executable
        self.jobs = cfg.get("jobs", 1)
        if not isinstance(self.jobs, int) or isinstance(self.jobs, bool) or self.jobs < 1:
            raise ConfigError(f"{path}: jobs={self.jobs!r} is not a positive integer")
        for model in cfg.models:
            self.seeds(str(model))  # checked before anything runs
        self._lock = threading.Lock()
        self._failed = threading.Event()

    def seeds(self, model: str) -> list[int | None]:
        """The seeds the preset trains ``model`` with (its ``seeds:`` entry); ``[None]``: one run
        with the training config's own seed."""
        seeds = (self.cfg.get("seeds") or {}).get(model)
        if seeds is None:
            return [None]
        if not seeds or any(not isinstance(x, int) or isinstance(x, bool) for x in seeds):
            raise ConfigError(f"{self.path}: seeds.{model}={list(seeds)} is not a list of ints")
        return list(seeds)

    def run_dir(self, model: str, stage: str, seed: int | None = None) -> Path:
        """``<out>/runs/<model>/<stage>``, or ``<out>/runs/<model>/seed<k>/<stage>`` for a model
        the preset trains with several seeds."""
        runs = self.out / "runs" / model
        return (runs if seed is None else runs / f"seed{seed}") / stage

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

    def _log(self, model: str, stage: str, seed: int | None) -> Path | None:
        """Where a training or evaluation step writes its output when steps run in parallel."""
        if self.jobs == 1:
            return None
        name = model if seed is None else f"{model}-seed{seed}"
        return self.out / "logs" / f"{name}-{stage}.log"

    def train(self, model: str, stage: str, seed: int | None = None) -> Path:
        run = self.run_dir(model, stage, seed)
        if (run / rundir.METRICS).is_file():
            print(f"done already: {run}")
            return run
        log = self._log(model, stage, seed)
        started = (run / rundir.CONFIG).is_file() and rundir.RunDirectory(run).checkpoint_files()
        if started:  # interrupted after a checkpoint: everything else comes from its config
            self._timed(run, _run([self.python, "-m", "dpocc.train", f"resume={run}"], log))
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
        if seed is not None:
            cmd.append(f"seed={seed}")
        if stage == "recursive":
            cmd.append(f"init_from={self._stage1_checkpoint(model, seed)}")
        self._timed(run, _run(cmd, log))
        return run

    def _timed(self, run: Path, seconds: float) -> None:
        """Adds a training step's wall-clock seconds to ``<out>/timings.json`` (a resumed run
        adds its second part)."""
        with self._lock:
            path = self.out / "timings.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            times = json.loads(path.read_text()) if path.is_file() else {}
            key = str(run.relative_to(self.out))
            times[key] = round(times.get(key, 0.0) + seconds, 1)
            write_text(path, json.dumps(times, indent=1, sort_keys=True))

    def _stage1_checkpoint(self, model: str, seed: int | None = None) -> Path:
        return rundir.find_checkpoint(self.run_dir(model, "one_step", seed), "best")

    def evaluate(self, run: Path, log: Path | None = None) -> None:
        result = rundir.eval_metrics(run, "test")
        ckpt = rundir.find_checkpoint(run, "best")
        if result.is_file() and result.stat().st_mtime > ckpt.stat().st_mtime:
            print(f"evaluated already: {result}")
            return
        _run([self.python, "-m", "dpocc.evaluate", str(run)], log)

    def chain(self, model: str, seed: int | None = None) -> Path:
        """Both stages of one network with one seed, then the evaluation of the second;
        returns the second stage's run directory."""
        for stage in STAGES:
            if self._failed.is_set():
                raise _Skipped(model)
            run = self.train(model, stage, seed)
        self.evaluate(run, self._log(model, "evaluate", seed))
        return run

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
        tasks = [(str(m), seed) for m in self.cfg.models for seed in self.seeds(str(m))]
        if self.jobs == 1:
            final_runs = [self.chain(model, seed) for model, seed in tasks]
        else:
            final_runs = self._parallel(tasks)
        self.runs_table(tasks)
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

    def runs_table(self, tasks: list[tuple[str, int | None]]) -> Path:
        """``<out>/runs.md``: per training run, the steps and epochs it took, what ended it
        (``stopped_by`` of its ``metrics.json``: ``early_stopping`` means its validation MSE
        stopped improving), its lowest validation MSE and the step of it, and its wall-clock
        minutes (``timings.json``)."""
        from dpocc.report import validation_curves

        path = self.out / "timings.json"
        times = json.loads(path.read_text()) if path.is_file() else {}
        lines = [
            "| network | seed | stage | steps | epochs | stopped by | best val/mse | at step "
            "| minutes |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for model, seed in tasks:
            for stage in STAGES:
                run = self.run_dir(model, stage, seed)
                summary = json.loads((run / rundir.METRICS).read_text())
                curve = validation_curves(run)["mse"]
                best = min(
                    range(len(curve["values"])), key=curve["values"].__getitem__, default=None
                )
                best_cells = (
                    f"{curve['values'][best]:.4g} | {curve['steps'][best]}"
                    if best is not None
                    else " | "
                )
                minutes = times.get(str(run.relative_to(self.out)))
                lines.append(
                    f"| {model} | {'' if seed is None else seed} | {stage} | "
                    f"{summary['global_step']} | {summary['epochs']} | "
                    f"{summary.get('stopped_by', '')} | {best_cells} | "
                    f"{'' if minutes is None else f'{minutes / 60:.1f}'} |"
                )
        out = self.out / "runs.md"
        write_text(out, "\n".join(lines) + "\n")
        print(f"runs: {out}", flush=True)
        return out

    def _parallel(self, tasks: list[tuple[str, int | None]]) -> list[Path]:
        """Runs the chains ``jobs`` at a time, in the preset's order. After a failure no new
        step starts; the running ones finish, then the first error is raised."""
        with ThreadPoolExecutor(max_workers=self.jobs) as pool:
            futures = [pool.submit(self._guarded, *task) for task in tasks]
            wait(futures)
        errors = [f.exception() for f in futures if f.exception() is not None]
        real = [e for e in errors if not isinstance(e, _Skipped)]
        if real:
            raise real[0]
        return [f.result() for f in futures]

    def _guarded(self, model: str, seed: int | None) -> Path:
        if self._failed.is_set():
            raise _Skipped(model)
        try:
            return self.chain(model, seed)
        except BaseException:
            self._failed.set()
            raise


class _Skipped(Exception):
    """A chain not started because another one failed."""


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
