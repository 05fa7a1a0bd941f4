"""Hydra's structured configs for the entry points: the dataclasses are the schema of ``conf/``.

``register()`` stores in Hydra's ConfigStore:

- ``train_schema`` (:class:`racer.training.config.TrainConfig`), ``evaluate_schema``
  (:class:`EvaluateConfig`), ``tune_schema`` (:class:`TuneConfig`) and ``league_schema``
  (:class:`LeagueConfig`): the first entry of ``conf/train.yaml``, ``conf/evaluate.yaml``,
  ``conf/tune.yaml`` and ``conf/league.yaml``'s defaults;
- the options of the groups ``loss`` (sac, residual_sac, ppo, bc, dagger, da_rb, dart, smile), ``model`` (mlp,
  cil_branched, cil_early, cil_late), ``collector``
  (per_step, between_episodes, ray) and ``logger`` (csv, wandb).

Every node is typed, so an unknown key is an error that names it, and
``OmegaConf.to_object`` yields the dataclasses themselves. The race is one node
of :class:`racer.envs.RaceConfig` in all three (``race.track=alpine-1``), the
aids' overrides one spelling (``transforms.aids.upshift_rpm=8200``).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from racer.envs import LEAGUE_TIMEOUT_US, RaceConfig, TerminationConfig
from racer.teacher.traffic import TrafficRules
from racer.losses.config import LOSSES
from racer.models.config import MODELS
from racer.training.collection import CollectorConfig
from racer.training.config import EnvSettings, TrainConfig, TransformsSettings
from racer.training.logging import LoggerConfig


@dataclass
class TeacherNode:
    """``teacher.params``: a JSON of teacher parameters (e.g. racer.tune's export); None = hand-set."""

    params: Optional[str] = None


@dataclass
class PlannerNode:
    """``policy=planner``: ``planner.params`` a JSON of planner parameters (None: the shipped tuned ones,
    ``conf/planner/tuned.json``; ``defaults``: those of racer.teacher.planner.PLANNER_SPACE); the track model
    (the planner's, and a student's track preview's) comes from ``planner.cache`` (None: ~/.cache/racer/tracks)
    or a warm-up lap at ``planner.warmup_speed`` km/h, run again with ``planner.rebuild=true``; then
    ``planner.practice`` practice laps (synchronous, fresh races: racer.teacher.practice) slow its plan where it
    ran wide (and, with ``planner.practice_slide`` > 0, where it slid more than that many degrees), before the
    scored lap."""

    params: Optional[str] = None
    cache: Optional[str] = None
    warmup_speed: float = 120.0
    rebuild: bool = False
    practice: int = 8
    practice_slide: float = 0.0


#: TelemetryNode.expert's choices: policies racer.evaluate builds from the config alone.
EXPERTS = ("planner", "teacher")


@dataclass
class TelemetryNode:
    """``telemetry.format``: parquet or csv; ``telemetry.plots``: write speed.png and line.png;
    ``telemetry.races``: races write ``telemetry/race_NN.FORMAT`` (one row per racer car and tick);
    ``telemetry.expert``: planner or teacher, built as for ``policy=`` (its ``planner.*``, ``teacher.*`` and
    ``traffic``), labels every state of those rows with its own action (``expert_steer``, ``expert_accel_brake``;
    never executed) and the side of the pass it has under way there (``expert_pass``: +1 left, -1 right, 0
    none), and turns ``telemetry.races`` on."""

    format: str = "parquet"
    plots: bool = True
    races: bool = False
    expert: Optional[str] = None

    def __post_init__(self) -> None:
        if self.expert is not None and self.expert not in EXPERTS:
            raise ValueError(f"telemetry.expert={self.expert!r}: choose one of {EXPERTS} (or leave it unset)")


@dataclass
class EvaluateConfig:
    """``python -m racer.evaluate``: standing-start laps of a policy under scoring conditions.

    Attributes:
        policy: teacher | planner | checkpoint | simple | run.
        checkpoint: a student checkpoint, for policy=checkpoint.
        run: a racer.train sac / residual_sac run folder, for policy=run.
        run_weights: last (its last checkpoint) | best (its fastest evaluation lap's weights).
        race: the race; ``race.laps`` laps are driven.
        env: port, reply timeout (10 ms league conditions; 0 = synchronous) and end
            predicates (``env.termination.max_ticks``, 30,000 ticks = 600 s simulated by
            default, is the attempt's tick limit).
        transforms: the policy's observation stage and ``transforms.aids.*`` overrides
            of the aids the policy brings.
        reference: telemetry of a reference lap, for the corner table's deltas.
        races: races to run (:func:`racer.evaluation.run_races`): None runs 10 when the race has opponents or
            several racer cars (``+race=inferno5``, ``race.opponents=[...]``), else the time trial of ``race.laps``.
        rivals: student checkpoints (files) or racer.train run folders driving racer's other cars, head to head
            (``race.racers`` becomes 1 + their number); with none and ``race.racers > 1`` the policy races itself.
        seed: the random grid's seed (``env.random_grid=true``) and each race's torch seed
            (:func:`racer.evaluation.races.race_seed`); a time trial seeds torch with it (its high-level commands'
            schedule, ``transforms.commands``, and a SMILe mixture's draws).
        traffic: policy=planner: its rules among other cars (racer.teacher.traffic.TrafficRules; group
            ``traffic``: racing, the default, or cautious).
    """

    policy: str = "teacher"
    checkpoint: Optional[str] = None
    run: Optional[str] = None
    run_weights: str = "last"
    teacher: TeacherNode = field(default_factory=TeacherNode)
    planner: PlannerNode = field(default_factory=PlannerNode)
    race: RaceConfig = field(default_factory=RaceConfig)
    env: EnvSettings = field(
        default_factory=lambda: EnvSettings(timeout_us=LEAGUE_TIMEOUT_US, termination=TerminationConfig(max_ticks=30_000))
    )
    transforms: TransformsSettings = field(default_factory=TransformsSettings)
    threads: int = 1
    telemetry: TelemetryNode = field(default_factory=TelemetryNode)
    reference: Optional[str] = None
    races: Optional[int] = None
    rivals: list[str] = field(default_factory=list)
    seed: int = 0
    traffic: TrafficRules = field(default_factory=TrafficRules)

    def __post_init__(self) -> None:
        if self.env.lead_in is not None:
            raise ValueError(f"env.lead_in={list(self.env.lead_in)}: racer.evaluate scores laps from the grid, and a "
                             "lead-in would drive part of each lap itself: leave env.lead_in unset")  # fmt: skip
        if self.env.action_repeat != 1:
            raise ValueError(f"env.action_repeat={self.env.action_repeat}: racer.evaluate drives tick by tick (its "
                             "ticks, telemetry and time off the track count ticks); a run trained with "
                             "env.action_repeat holds its commands as long by itself (transforms.hold_ticks): "
                             "leave env.action_repeat at 1")  # fmt: skip

    @property
    def racing(self) -> bool:
        """True when the evaluation is races in traffic rather than a time trial."""
        return self.races is not None or bool(self.race.opponents) or self.race.racers > 1 or bool(self.rivals)


@dataclass
class HeartbeatNode:
    """A killed worker's trial: silent for ``grace`` s (beating every ``interval`` s) -> failed, run again once."""

    interval: int = 10
    grace: int = 60


@dataclass
class TrialNode:
    """``trial.score``: best lap or the first (standing-start) lap; ``trial.max_ticks``: bail-out for a car
    that is slow but never stuck; ``trial.damage_penalty``: s added to a lap per point of damage (0: damage
    is free); ``trial.practice``: the planner's practice laps on each track before its scored one;
    ``trial.practice_slide``: deg of slip angle beyond which practice slows the plan (0: slides are not looked at)."""

    score: str = "best"
    max_ticks: int = 20_000
    damage_penalty: float = 0.1
    practice: int = 8
    practice_slide: float = 0.0


@dataclass
class TuneConfig:
    """``python -m racer.tune``: the Optuna search of a controller's parameters (see ``racer.tune``).

    ``controller``: teacher | planner; ``study``: the study's name (None: ``racer-CONTROLLER``);
    ``tracks``: race ``race`` on each (empty: on ``race.track``); ``cars``: and with each of these cars (empty:
    ``race.car``), every track with every car; ``track_cache``: the planner's track
    models (None: ~/.cache/racer/tracks, built by a warm-up lap when missing); ``export``: the best point's file
    (None: ``outputs/tune/best_CONTROLLER.json``); ``sampler``: ``tpe``, or ``cmaes`` for a local search from
    ``start`` whose first step is ``sigma0`` of each parameter's range."""

    controller: str = "teacher"
    study: Optional[str] = None
    storage: str = "sqlite:///outputs/tune/teacher.db"
    n_trials: int = 100
    workers: Optional[int] = None
    port: int = 3201
    seed: int = 0
    start: Optional[str] = None
    heartbeat: HeartbeatNode = field(default_factory=HeartbeatNode)
    export: Optional[str] = None
    race: RaceConfig = field(default_factory=lambda: RaceConfig(laps=3))
    tracks: list[str] = field(default_factory=list)
    cars: list[str] = field(default_factory=list)
    track_cache: Optional[str] = None
    trial: TrialNode = field(default_factory=TrialNode)
    sampler: str = "tpe"
    sigma0: float = 0.1


@dataclass
class LeagueConfig:
    """``python -m racer.league``: racer's policies and built-in robots raced against each other, with a rating
    per entrant (:mod:`racer.evaluation.league`).

    Attributes:
        entrants: ``SPEC`` or ``NAME@SPEC`` each: planner | teacher | simple | a student checkpoint | a racer.train
            run folder | a built-in robot as MODULE:INDEX (inferno:1, olethros:1).
        format: field (every entrant in every race) | pairs (every pair with one of racer's cars in it).
        races: races of the field, or of each pair. seed: the grids' draws (and the start noise's).
        race: track, car, laps and session; ``race.opponents`` are background robots in every race, unrated.
        env: port, reply timeout (the standard 10 ms by default) and end predicates.
        transforms: the observation and aids' overrides, as for racer.evaluate; ``transforms.start_noise``
            (0.3 by default) perturbs each start so races from one grid differ.
        run_weights, teacher, planner, traffic: how racer's entrants are built, as for racer.evaluate.
    """

    entrants: list[str] = field(default_factory=list)
    format: str = "field"
    races: int = 20
    seed: int = 0
    race: RaceConfig = field(default_factory=lambda: RaceConfig(session="race", laps=3))
    env: EnvSettings = field(
        default_factory=lambda: EnvSettings(timeout_us=LEAGUE_TIMEOUT_US, termination=TerminationConfig(max_ticks=30_000))
    )
    transforms: TransformsSettings = field(default_factory=lambda: TransformsSettings(start_noise=0.3))
    run_weights: str = "last"
    teacher: TeacherNode = field(default_factory=TeacherNode)
    planner: PlannerNode = field(default_factory=PlannerNode)
    traffic: TrafficRules = field(default_factory=TrafficRules)
    threads: int = 1


def register() -> None:
    """Store the schemas and the group options in Hydra's ConfigStore (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="evaluate_schema", node=EvaluateConfig)
    cs.store(name="tune_schema", node=TuneConfig)
    cs.store(name="league_schema", node=LeagueConfig)
    for name, loss in LOSSES.items():
        cs.store(group="loss", name=name, node=loss)
    cs.store(group="collector", name="per_step", node=CollectorConfig())
    cs.store(group="collector", name="between_episodes", node=CollectorConfig(schedule="between_episodes", update_threads=0))
    cs.store(group="collector", name="ray", node=CollectorConfig(schedule="ray"))
    for name, model in MODELS.items():
        cs.store(group="model", name=name, node=model)
    cs.store(group="logger", name="csv", node=LoggerConfig())
    cs.store(group="logger", name="wandb", node=LoggerConfig(backend="wandb"))


def to_object(cfg: DictConfig) -> Any:
    """The composed configuration as its dataclasses (interpolations resolved).

    Raises:
        ValueError: a key the schema does not have (Hydra adds ``+key=value`` to any node), naming it and the
            closest known setting.
    """
    unknown = unknown_keys(cfg)
    if unknown:
        raise ValueError(f"unknown setting(s): {'; '.join(unknown)}. See `--cfg job` for every setting")
    return OmegaConf.to_object(cfg)


def unknown_keys(node: DictConfig, prefix: str = "") -> list[str]:
    """The keys of ``node`` and its sub-nodes that their dataclass does not declare, each as
    ``"KEY (did you mean KNOWN?)"`` where a known one is close."""
    kind = OmegaConf.get_type(node)
    if not is_dataclass(kind):
        return []  # a dict-typed setting takes any key
    known = [f.name for f in fields(kind)]
    found = []
    for key, child in node.items_ex(resolve=False):
        if key not in known:
            close = difflib.get_close_matches(str(key), known, n=1)
            found.append(f"{prefix}{key}" + (f" (did you mean {prefix}{close[0]}?)" if close else ""))
        elif isinstance(child, DictConfig):
            found += unknown_keys(child, f"{prefix}{key}.")
    return found


__all__ = ["EvaluateConfig", "LeagueConfig", "TuneConfig", "register", "to_object"]
