"""``hydra/sweeper=optuna``: a hyperparameter search with current Optuna (4 and 5) that keeps
Hydra's override syntax (docs/cluster.md, "Hyperparameter search").

::

    python -m dpocc.train -m hydra/sweeper=optuna 'loss.alpha=tag(log, interval(0.1, 100))' \\
        hydra.sweeper.n_trials=20 hydra.sweep.dir=multirun/alpha_search

Each trial is one job of the configured launcher (the basic one, or submitit's, so a search runs
on a cluster too); its value is what the task function returns (``dpocc.train`` returns the
validation metric that ``objective`` names). The study lives in SQLite (by default
``<sweep dir>/optuna.db``): ``n_trials`` is the size of the study, so running the same command
again finishes an interrupted search; the trial a Ctrl-C or a kill cut short is run again first.
After every trial the sweeper rewrites ``<sweep dir>/trials.csv`` (one row per trial) and
``<sweep dir>/best.yaml`` (the best trial's value, parameters, job directory and the overrides
that reproduce it).

Sweep syntax, as Hydra's: ``interval(a, b)`` is a float between ``a`` and ``b``,
``tag(log, interval(a, b))`` the same on a log scale, ``range(a, b, step)`` the values of Hydra's
range (``b`` excluded; integers stay integers), ``choice(x, y)`` or ``x,y`` a categorical
choice; any other override is passed unchanged to every trial.

Optuna is imported only when a search runs, so the plugin costs nothing where ``optuna`` is not
installed (``pip install 'dpocc[search]'``).
"""

import csv
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import (
    ChoiceSweep,
    IntervalSweep,
    Override,
    RangeSweep,
    Transformer,
)
from hydra.core.plugins import Plugins
from hydra.core.utils import JobReturn, JobStatus
from hydra.errors import HydraException
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)

__all__ = ["OptunaSweeper", "OptunaSweeperConf", "search_space"]

TRIALS_FILE = "trials.csv"
BEST_FILE = "best.yaml"
INTERRUPTED = "interrupted_trials"  # study user attribute: numbers of the trials cut short


@dataclass
class OptunaSweeperConf:
    _target_: str = "hydra_plugins.dpocc_optuna_sweeper.optuna_sweeper.OptunaSweeper"
    # The study's name inside its storage; one storage may hold several studies.
    study_name: str = "dpocc"
    # An Optuna storage URL (sqlite:///path.db, postgresql://...); null: SQLite in
    # <hydra.sweep.dir>/optuna.db. Rerunning with the same study and storage resumes it.
    storage: str | None = None
    # minimize or maximize the task's return value.
    direction: str = "minimize"
    # Size of the study: finished trials (complete or failed) it should have. A rerun runs only
    # the missing ones; interrupted trials do not count and are run again.
    n_trials: int = 20
    # Trials asked for at once and launched as one batch (parallel under submitit).
    n_jobs: int = 1
    # Fraction of failed trials tolerated before the search stops with the job's error.
    max_failure_rate: float = 0.0
    # The Optuna sampler, instantiated (any optuna.samplers class and its arguments).
    sampler: Any = field(
        default_factory=lambda: {"_target_": "optuna.samplers.TPESampler", "seed": None}
    )
    # Search space and fixed overrides from a config (e.g. an experiment); the command line's
    # overrides are added to them.
    params: dict[str, str] | None = None


ConfigStore.instance().store(
    group="hydra/sweeper", name="optuna", node=OptunaSweeperConf, provider="dpocc"
)


def _import_optuna() -> Any:
    try:
        import optuna
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise HydraException(
            "hydra/sweeper=optuna needs optuna >= 4: pip install 'dpocc[search]'"
        ) from err
    return optuna


def _distribution(override: Override) -> Any:
    """The Optuna distribution of a sweep override."""
    from optuna.distributions import (
        CategoricalDistribution,
        FloatDistribution,
        IntDistribution,
    )

    value = override.value()
    key = override.get_key_element()
    if isinstance(value, ChoiceSweep):  # x,y or choice(x, y); not glob(), which needs a config
        return CategoricalDistribution(
            list(override.sweep_iterator(transformer=Transformer.encode))
        )
    if isinstance(value, RangeSweep):
        values = list(override.sweep_iterator(transformer=Transformer.encode))
        if not values:
            raise HydraException(f"{key}: the range {override.input_line} is empty")
        start, step = value.start, value.step
        if all(isinstance(v, int) for v in (start, value.stop, step)) and step > 0:
            high = int(start) + int(step) * (len(values) - 1)
            return IntDistribution(int(start), high, step=int(step))
        return CategoricalDistribution(values)
    if isinstance(value, IntervalSweep):
        # Hydra parses an interval's bounds as floats: integers are searched with range()
        return FloatDistribution(float(value.start), float(value.end), log="log" in value.tags)
    raise HydraException(f"{key}: hydra/sweeper=optuna does not support {override.input_line!r}")


def search_space(arguments: Sequence[str]) -> tuple[dict[str, Any], list[str]]:
    """Split Hydra overrides into the search space (name -> Optuna distribution) and the fixed
    overrides passed unchanged to every trial."""
    parsed = OverridesParser.create().parse_overrides(list(arguments))
    space: dict[str, Any] = {}
    fixed: list[str] = []
    for override in parsed:
        if override.is_sweep_override():
            space[override.get_key_element()] = _distribution(override)
        else:
            fixed.append(override.input_line)
    return space, fixed


def _plain(value: Any) -> Any:
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def _format(value: Any) -> str:
    return repr(value) if isinstance(value, float) else str(value)


class OptunaSweeper(Sweeper):
    """See the module docstring; the arguments are :class:`OptunaSweeperConf`'s fields."""

    def __init__(
        self,
        study_name: str,
        storage: str | None,
        direction: str,
        n_trials: int,
        n_jobs: int,
        max_failure_rate: float,
        sampler: Any,
        params: Any = None,
    ) -> None:
        if direction not in ("minimize", "maximize"):
            raise HydraException(
                f"hydra.sweeper.direction must be minimize or maximize, got {direction!r}"
            )
        if n_trials < 1 or n_jobs < 1:
            raise HydraException(
                f"hydra.sweeper.n_trials and n_jobs must be >= 1, got {n_trials} and {n_jobs}"
            )
        self.study_name = study_name
        self.storage = storage
        self.direction = direction
        self.n_trials = int(n_trials)
        self.n_jobs = int(n_jobs)
        self.max_failure_rate = float(max_failure_rate)
        # Hydra instantiates the sampler's config before calling this (a dict when called
        # directly): keep either, instantiated in _open_study.
        self.sampler = _plain(sampler) if sampler else None
        self.params = _plain(params) if params else {}
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None
        self.launcher: Any = None

    def setup(
        self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig
    ) -> None:
        self.config = config
        self.hydra_context = hydra_context
        self.launcher = Plugins.instance().instantiate_launcher(
            config=config, hydra_context=hydra_context, task_function=task_function
        )

    # -- the study -------------------------------------------------------------------------

    def _open_study(self, sweep_dir: Path, space: dict[str, Any], fixed: list[str]) -> Any:
        optuna = _import_optuna()
        from hydra.utils import instantiate
        from optuna.distributions import distribution_to_json

        storage = self.storage or f"sqlite:///{(sweep_dir / 'optuna.db').resolve()}"
        sampler = instantiate(self.sampler) if isinstance(self.sampler, dict) else self.sampler
        study = optuna.create_study(
            study_name=self.study_name,
            storage=storage,
            sampler=sampler,
            direction=self.direction,
            load_if_exists=True,
        )
        if study.direction.name.lower() != self.direction:
            raise HydraException(
                f"study {self.study_name!r} in {storage} was made to "
                f"{study.direction.name.lower()}, this search asks to {self.direction}: "
                "use another hydra.sweeper.study_name"
            )
        signature = {
            "search_space": {k: distribution_to_json(v) for k, v in sorted(space.items())},
            "fixed_overrides": sorted(fixed),
        }
        for key, value in signature.items():
            stored = study.user_attrs.get(key)
            if stored is None:
                study.set_user_attr(key, value)
            elif stored != value:
                raise HydraException(
                    f"study {self.study_name!r} in {storage} was made with {key} {stored}, this "
                    f"search has {value}: its trials would not be comparable; use another "
                    "hydra.sweeper.study_name (or hydra.sweep.dir)"
                )
        self.storage_url = storage
        return study

    def _recover_interrupted(self, study: Any, numbers: Sequence[int] | None = None) -> None:
        """Mark trials left running (by a Ctrl-C or a kill) as failed and interrupted, and
        enqueue their parameters so that they run again first."""
        from optuna.trial import TrialState

        cut = [
            t
            for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
            if numbers is None or t.number in numbers
        ]
        if not cut:
            return
        interrupted = list(study.user_attrs.get(INTERRUPTED, []))
        for t in cut:
            study.tell(t.number, state=TrialState.FAIL)
            interrupted.append(t.number)
            study.enqueue_trial(t.params, user_attrs={"retry_of": t.number})
            log.warning(f"trial {t.number} {t.params} was interrupted; it will run again")
        study.set_user_attr(INTERRUPTED, interrupted)

    def _finished(self, study: Any) -> tuple[int, int]:
        """(trials that count towards n_trials, failed ones among them)."""
        from optuna.trial import TrialState

        interrupted = set(study.user_attrs.get(INTERRUPTED, []))
        done = failed = 0
        for t in study.get_trials(deepcopy=False):
            if t.state == TrialState.COMPLETE:
                done += 1
            elif t.state == TrialState.FAIL and t.number not in interrupted:
                done += 1
                failed += 1
        return done, failed

    # -- the sweep -------------------------------------------------------------------------

    def sweep(self, arguments: list[str]) -> Any:
        assert self.config is not None and self.launcher is not None
        params = [f"{k}={v}" for k, v in self.params.items()]
        space, fixed = search_space([*params, *arguments])
        if not space:
            raise HydraException(
                "hydra/sweeper=optuna has nothing to search: give a sweep, e.g. "
                "'loss.alpha=tag(log, interval(0.1, 100))'"
            )
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, sweep_dir / "multirun.yaml")
        study = self._open_study(sweep_dir, space, fixed)
        self._recover_interrupted(study)
        log.info(
            f"Optuna study {self.study_name!r} in {self.storage_url}: {self._finished(study)[0]} "
            f"of {self.n_trials} trials done; searching {sorted(space)}"
        )
        returns = []
        while True:
            done, _ = self._finished(study)
            if done >= self.n_trials:
                break
            trials = [study.ask(space) for _ in range(min(self.n_jobs, self.n_trials - done))]
            overrides = []
            for trial in trials:
                trial_overrides = [f"{k}={_format(v)}" for k, v in trial.params.items()] + fixed
                trial.set_user_attr("overrides", trial_overrides)
                overrides.append(trial_overrides)
            try:
                results = self._launch(trials, overrides)
            except BaseException as stop:
                # A job that printed a one-line config or data error exits with its message
                # (dpocc.errors.ErrorExit): that trial failed, and the search stops. Anything
                # else (Ctrl-C, a signal's exit) interrupted the batch: its trials run again.
                message = getattr(stop, "message", None)
                if isinstance(stop, SystemExit) and message is not None and len(trials) == 1:
                    self._fail(study, trials[0], message)
                else:
                    self._recover_interrupted(study, [t.number for t in trials])
                self._write_outputs(study, sweep_dir)
                raise
            errors = [self._tell(study, t, r) for t, r in zip(trials, results, strict=True)]
            self._write_outputs(study, sweep_dir)
            returns.append(results)
            done, failed = self._finished(study)
            first_error = next((e for e in errors if e is not None), None)
            if first_error is not None and failed / max(done, 1) > self.max_failure_rate:
                raise HydraException(
                    f"{failed} of {done} trials failed (hydra.sweeper.max_failure_rate="
                    f"{self.max_failure_rate}); the first error of this batch: {first_error}"
                ) from (first_error if isinstance(first_error, BaseException) else None)
        best = self._write_outputs(study, sweep_dir)
        if best is not None:
            log.info(
                f"best trial {best['number']}: {best['value']:.6g} with {best['params']} "
                f"({sweep_dir / BEST_FILE}, {sweep_dir / TRIALS_FILE})"
            )
        return returns

    def _launch(self, trials: list[Any], overrides: list[list[str]]) -> list[JobReturn]:
        """One launcher batch whose job numbers are the trial numbers (job directories
        ``<number>_...`` do not collide when a study resumes)."""
        numbers = [t.number for t in trials]
        if numbers == list(range(numbers[0], numbers[0] + len(numbers))):
            return list(self.launcher.launch(overrides, initial_job_idx=numbers[0]))
        results: list[JobReturn] = []
        for number, ov in zip(numbers, overrides, strict=True):
            results.extend(self.launcher.launch([ov], initial_job_idx=number))
        return results

    def _tell(self, study: Any, trial: Any, ret: JobReturn) -> BaseException | str | None:
        """Record a job's result in the study; return its error (None when it completed)."""

        if ret.hydra_cfg is not None:
            trial.set_user_attr("job_dir", str(ret.hydra_cfg.hydra.runtime.output_dir))
        error: BaseException | str | None = None
        value = None
        if ret.status != JobStatus.COMPLETED:
            error = ret._return_value
        else:
            try:
                value = float(ret.return_value)
            except (TypeError, ValueError):
                error = f"the task returned {ret.return_value!r}, not a number"
            else:
                if not math.isfinite(value):
                    error = f"the task returned {value}"
        if error is not None:
            self._fail(study, trial, error)
        else:
            study.tell(trial, value)
        return error

    def _fail(self, study: Any, trial: Any, error: BaseException | str) -> None:
        """Record ``trial`` as failed with its error."""
        from optuna.trial import TrialState

        trial.set_user_attr("error", str(error)[:500])
        study.tell(trial, state=TrialState.FAIL)
        log.warning(f"trial {trial.number} failed: {error}")

    # -- outputs ---------------------------------------------------------------------------

    def _write_outputs(self, study: Any, sweep_dir: Path) -> dict[str, Any] | None:
        """Rewrite trials.csv and best.yaml; return the best trial's entry."""
        from optuna.trial import TrialState

        trials = study.get_trials(deepcopy=False)
        interrupted = set(study.user_attrs.get(INTERRUPTED, []))
        names = sorted({k for t in trials for k in t.params})
        rows = []
        for t in trials:
            state = t.state.name
            if t.state == TrialState.FAIL and t.number in interrupted:
                state = "INTERRUPTED"
            duration = t.duration.total_seconds() if t.duration is not None else None
            rows.append(
                {
                    "number": t.number,
                    "state": state,
                    "value": t.value,
                    **{f"params.{k}": t.params.get(k) for k in names},
                    "retry_of": t.user_attrs.get("retry_of"),
                    "duration_s": None if duration is None else round(duration, 3),
                    "job_dir": t.user_attrs.get("job_dir"),
                    "error": t.user_attrs.get("error"),
                }
            )
        header = ["number", "state", "value", *(f"params.{k}" for k in names)]
        header += ["retry_of", "duration_s", "job_dir", "error"]
        tmp = sweep_dir / f".{TRIALS_FILE}.tmp"
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=header)
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, sweep_dir / TRIALS_FILE)

        complete = [t for t in trials if t.state == TrialState.COMPLETE]
        best = None
        if complete:
            b = study.best_trial
            best = {
                "number": b.number,
                "value": b.value,
                "params": dict(b.params),
                "overrides": list(b.user_attrs.get("overrides", [])),
                "job_dir": b.user_attrs.get("job_dir"),
            }
        done, failed = self._finished(study)
        summary = {
            "study": study.study_name,
            "storage": self.storage_url,
            "objective": OmegaConf.select(self.config, "objective", default=None),
            "direction": self.direction,
            "n_trials": self.n_trials,
            "trials": {"done": done, "failed": failed, "interrupted": len(interrupted)},
            "best": best,
        }
        tmp = sweep_dir / f".{BEST_FILE}.tmp"
        OmegaConf.save(OmegaConf.create(summary), tmp)
        os.replace(tmp, sweep_dir / BEST_FILE)
        return best
