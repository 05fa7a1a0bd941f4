"""An Optuna sweeper for Hydra multiruns of ``racer.train``, registered as ``hydra/sweeper=optuna``.

    python -m racer.train -m hydra/sweeper=optuna hydra.sweeper.n_trials=20 +exp=sac \\
        'loss.lr=tag(log, interval(1e-5, 1e-3))' 'loss.batch_size=choice(128, 256)' total_steps=50000

Every sweep override of the command line is a dimension of the search
(``interval(a, b)``: a float; ``int(interval(a, b))``: an int; ``tag(log,
interval(a, b))`` on a log scale; ``range(a, b[, step])``: ints;
``choice(...)`` or ``a,b,c``: categorical); the other overrides hold for every
trial. Each trial is one run of the task, in its own folder of the sweep
(``hydra.sweep.dir/N``), and the study records it as a trial whose value is the
run's ``objective`` entry: racer.train returns ``best_eval_lap`` (s, the
fastest deterministic evaluation lap; set ``eval_every``), minimised by
default. A run that fails, or returns no such value (no lap completed), is a
failed trial: Optuna's samplers ignore it. A trial's job number (its run
folder's name) is its number in the study, and its run folder and overrides are
kept as its user attributes.

The study lives in ``storage``, the RDB URL racer.tune uses too (SQLite by
default, or PostgreSQL for a study shared across machines), under
``study_name``; a second sweep with the same storage and name goes on with the
same study (``n_trials`` more). ``n_jobs`` trials are asked and launched
together (a parallel launcher runs them side by side). At the end the best
trial's parameters are written to ``optimization_results.yaml`` in the sweep
folder. This plugin is racer's own: Hydra's ``hydra-optuna-sweeper`` requires
Optuna < 3, racer Optuna >= 4.
"""

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, List, Optional

import optuna
from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import ChoiceSweep, IntervalSweep, Override, RangeSweep, Transformer
from hydra.core.plugins import Plugins
from hydra.core.utils import JobStatus
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)

SAMPLERS = ("tpe", "random", "cmaes")
DIRECTIONS = ("minimize", "maximize")


@dataclass
class OptunaSweeperConf:
    """``hydra.sweeper.*``.

    Attributes:
        n_trials: trials this sweep runs. n_jobs: trials asked and launched together.
        direction: minimize (lap times) or maximize. objective: the entry of the run's returned dict to optimise.
        storage: Optuna RDB URL (the study persists there and resumes). study_name: the study's name.
        sampler: tpe, random or cmaes. seed: the sampler's seed (None: unseeded).
    """

    _target_: str = "hydra_plugins.racer_optuna_sweeper.optuna_sweeper.RacerOptunaSweeper"
    n_trials: int = 20
    n_jobs: int = 1
    direction: str = "minimize"
    objective: str = "best_eval_lap"
    storage: str = "sqlite:///outputs/tune/sweeps.db"
    study_name: str = "racer-sweep"
    sampler: str = "tpe"
    seed: Optional[int] = None


ConfigStore.instance().store(group="hydra/sweeper", name="optuna", node=OptunaSweeperConf, provider="racer")


def distribution(override: Override) -> optuna.distributions.BaseDistribution:
    """The Optuna distribution of one sweep override (module docstring); ValueError for one it cannot search."""
    value = override.value()
    if isinstance(value, RangeSweep) and all(isinstance(v, int) for v in (value.start, value.stop, value.step)):
        return optuna.distributions.IntDistribution(value.start, value.stop - value.step, step=value.step)
    if isinstance(value, (ChoiceSweep, RangeSweep)):  # a float range is its listed values
        choices = list(override.sweep_iterator(transformer=Transformer.encode))
        return optuna.distributions.CategoricalDistribution(choices)
    if isinstance(value, IntervalSweep):
        log_scale = "log" in value.tags
        if isinstance(value.start, int) and isinstance(value.end, int):
            return optuna.distributions.IntDistribution(value.start, value.end, log=log_scale)
        return optuna.distributions.FloatDistribution(float(value.start), float(value.end), log=log_scale)
    raise ValueError(f"{override.get_key_element()}: the optuna sweeper searches interval(...), range(...) and "
                     f"choice(...), not {override.input_line!r}")  # fmt: skip


class RacerOptunaSweeper(Sweeper):
    """Runs ``n_trials`` trials of the task, each a Hydra job, asked of and told to an Optuna study."""

    def __init__(self, n_trials: int, n_jobs: int, direction: str, objective: str, storage: str, study_name: str,
                 sampler: str, seed: Optional[int]) -> None:  # fmt: skip
        if n_trials < 1 or n_jobs < 1:
            raise ValueError(f"hydra.sweeper.n_trials={n_trials}, n_jobs={n_jobs}: give at least 1 of each")
        if direction not in DIRECTIONS:
            raise ValueError(f"hydra.sweeper.direction={direction!r}: choose one of {DIRECTIONS}")
        if sampler not in SAMPLERS:
            raise ValueError(f"hydra.sweeper.sampler={sampler!r}: choose one of {SAMPLERS}")
        self.n_trials, self.n_jobs, self.direction, self.objective = n_trials, n_jobs, direction, objective
        self.storage_url, self.study_name, self.sampler, self.seed = storage, study_name, sampler, seed

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.hydra_context, self.config = hydra_context, config
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )
        self.sweep_dir = Path(config.hydra.sweep.dir)

    def _study(self) -> optuna.Study:
        from racer.tuning.study import prepare_storage, storage

        # no heartbeats (None): a trial here is asked and told, not run by Study.optimize
        sampler = {
            "tpe": lambda: optuna.samplers.TPESampler(seed=self.seed),
            "random": lambda: optuna.samplers.RandomSampler(seed=self.seed),
            "cmaes": lambda: optuna.samplers.CmaEsSampler(seed=self.seed),
        }[self.sampler]()
        rdb = storage(prepare_storage(self.storage_url), None, None)
        return optuna.create_study(study_name=self.study_name, storage=rdb, sampler=sampler, direction=self.direction,
                                   load_if_exists=True)  # fmt: skip

    def sweep(self, arguments: List[str]) -> Any:
        parsed = OverridesParser.create().parse_overrides(arguments)
        space = {o.get_key_element(): distribution(o) for o in parsed if o.is_sweep_override()}
        fixed = [f"{o.get_key_element()}={o.get_value_element_as_str()}" for o in parsed if not o.is_sweep_override()]
        if not space:
            raise ValueError("the optuna sweeper got no sweep override to search: give one such as "
                             "'loss.lr=interval(1e-5, 1e-3)'")  # fmt: skip
        study = self._study()
        log.info(f"optuna sweep: study {self.study_name!r} in {self.storage_url}, {self.n_trials} trial(s) over "
                 f"{sorted(space)}")  # fmt: skip
        self.sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, self.sweep_dir / "multirun.yaml")
        done = 0
        while done < self.n_trials:
            trials = [study.ask(space) for _ in range(min(self.n_jobs, self.n_trials - done))]
            batch = [tuple(fixed + [f"{k}={t.params[k]}" for k in space]) for t in trials]
            self.validate_batch_is_legal(batch)
            # job numbers (the run folders' names) are the trials' numbers: a resumed study never reuses a folder
            returns = self.launcher.launch(batch, initial_job_idx=trials[0].number)
            for trial, overrides, ret in zip(trials, batch, returns):
                trial.set_user_attr("overrides", list(overrides))
                trial.set_user_attr("run_dir", str(ret.hydra_cfg.hydra.runtime.output_dir))
                value, why = self._value(ret)
                if value is None:
                    log.warning(f"trial {trial.number} ({', '.join(overrides)}) failed: {why}")
                    trial.set_user_attr("failure", why)
                    study.tell(trial, state=optuna.trial.TrialState.FAIL)
                else:
                    study.tell(trial, value)
            done += len(trials)
        self._write_results(study)
        return study

    def _value(self, ret) -> tuple[Optional[float], str]:
        """The trial's value from its job's return, or None and why not."""
        if ret.status != JobStatus.COMPLETED:
            return None, f"the run raised {ret._return_value!r}"
        value = ret.return_value.get(self.objective) if isinstance(ret.return_value, dict) else None
        if value is None:
            return None, f"the run returned no {self.objective!r} (for best_eval_lap: no evaluation lap completed)"
        return float(value), ""

    def _write_results(self, study: optuna.Study) -> None:
        complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
        results = {"study": self.study_name, "storage": self.storage_url, "trials": len(study.trials),
                   "complete": len(complete)}  # fmt: skip
        if complete:
            results.update(best_value=study.best_value, best_params=study.best_params,
                           best_run_dir=study.best_trial.user_attrs.get("run_dir"))  # fmt: skip
        OmegaConf.save(OmegaConf.create(results), self.sweep_dir / "optimization_results.yaml")
        log.info(f"optuna sweep done: {results}")
