"""The composition of ``python -m racer.train``'s configuration: :class:`TrainConfig`, Hydra's structured config
of ``conf/train.yaml``, and :class:`RunSettings`, what the trainers read once it is resolved.

Each group's schema stands beside what it configures and is composed here:

    race        racer.envs.RaceConfig              loss        racer.losses.config (one per loss)
    env         EnvSettings (TorcsEnvConfig's)     model       racer.models.config.ModelConfig
    transforms  TransformsSettings (the stack's)   collector   racer.training.collection.CollectorConfig
    traffic     racer.teacher.traffic.TrafficRules replay      racer.training.collection.ReplayConfig
    base_build  BaseBuildConfig (below)            logger      racer.training.logging.LoggerConfig

``racer.conf`` registers them, so a key that is not a field is an error naming it, and
``OmegaConf.to_object`` turns the composed configuration into a :class:`TrainConfig` with nothing copied
by hand. :func:`racer.training.resolve.resolve` checks it and makes the :class:`RunSettings`;
:mod:`racer.training.resume` reads a run folder's ``config.yaml`` back.
"""

from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, field, fields, make_dataclass
from pathlib import Path
from typing import Any, Optional, get_type_hints

from racer.envs import RaceConfig, TorcsEnvConfig
from racer.envs.torcs.camera import CameraConfig
from racer.losses.config import ImitationConfig
from racer.models.config import ModelConfig
from racer.teacher.traffic import TrafficRules
from racer.training.collection import CollectorConfig, ReplayConfig
from racer.training.logging import LoggerConfig
from racer.transforms import AidsConfig, TransformsConfig


def _overrides_of(cls, name: str):
    """A dataclass with every field of ``cls`` as ``Optional`` and None by default: "keep the base's value"."""
    hints = get_type_hints(cls)
    return make_dataclass(name, [(f.name, Optional[hints[f.name]], None) for f in fields(cls)])


#: The ``transforms.aids`` node: overrides of :class:`AidsConfig` (None keeps the policy's own value).
AidsOverrides = _overrides_of(AidsConfig, "AidsOverrides")


def _field_default(f):
    return field(default=f.default) if f.default is not MISSING else field(default_factory=f.default_factory)


def _env_post_init(self) -> None:
    if isinstance(self.camera, dict):
        self.camera = CameraConfig.from_dict(self.camera)


#: The ``env`` node: every field of :class:`TorcsEnvConfig` but ``race`` (the ``race`` node is the one race).
#: ``camera`` is an untyped node made a :class:`CameraConfig` when the node becomes an object: OmegaConf 2.3
#: cannot merge a command line's ``env.camera={width:64,height:64}`` into a None of a dataclass type.
EnvSettings = make_dataclass(
    "EnvSettings",
    [(f.name, Any if f.name == "camera" else get_type_hints(TorcsEnvConfig)[f.name], _field_default(f))
     for f in fields(TorcsEnvConfig) if f.name != "race"],
    namespace={"__post_init__": _env_post_init},
)


def env_config(env, race: RaceConfig) -> TorcsEnvConfig:
    """The :class:`TorcsEnvConfig` of an ``env`` node (:data:`EnvSettings`) and a race."""
    return TorcsEnvConfig(race=race, **{f.name: getattr(env, f.name) for f in fields(env)})


def _resolve_transforms(self, base: AidsConfig | None = None) -> TransformsConfig:
    """The transform stack's config: ``base`` aids (default :class:`AidsConfig`) with the overrides on top."""
    given = {k: v for k, v in asdict(self.aids).items() if v is not None}
    rest = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "aids"}
    return TransformsConfig(aids=(base or AidsConfig()).with_overrides(**given), **rest)


#: The ``transforms`` node: :class:`TransformsConfig`'s fields with the aids given as :data:`AidsOverrides`;
#: ``.resolve(base_aids)`` makes the TransformsConfig.
TransformsSettings = make_dataclass(
    "TransformsSettings",
    [
        (f.name, AidsOverrides, field(default_factory=AidsOverrides)) if f.name == "aids"
        else (f.name, get_type_hints(TransformsConfig)[f.name], _field_default(f))
        for f in fields(TransformsConfig)
    ],
    namespace={"resolve": _resolve_transforms},
)
for _generated in (AidsOverrides, EnvSettings, TransformsSettings):
    _generated.__module__ = __name__  # importable by name: pickle and multiprocessing find them here


#: The track preview of the main job's automatic base (m ahead of the car).
BASE_PREVIEW = [10.0, 25.0, 50.0, 75.0, 100.0, 150.0, 200.0]


@dataclass
class BaseBuildConfig:
    """How ``+exp=residual_sac`` without ``base=`` builds its base: ``loss`` (the dagger option with a
    smaller budget) distils ``expert`` with ``teacher_params`` into a student that reads the track model's
    curvature at ``preview`` (m ahead; empty: Table 1's values alone), on the run's race; cached in ``cache``
    (None = ~/.cache/racer/bases).

    Attributes:
        expert: ``planner`` (the default: the planning teacher on the track's model, after the run's
            ``practice`` laps) or ``teacher`` (the analytic teacher; e.g. ``base_build.expert=teacher
            base_build.teacher_params=conf/teacher/hillclimb.json 'base_build.preview=[]'``).
        teacher_params: the expert's parameter file (the planner's shipped ``conf/planner/tuned.json``).
        preview: the base's track preview (:class:`racer.transforms.TrackPreview`); the residual run reads the
            same observation.
        lap_clock: whether the base reads Table 1's indices 29 and 30 (where and when on the lap); None: the run's
            ``transforms.lap_clock`` on one track, off over several ``tracks`` (where they would tell the tracks
            apart).
    """

    expert: str = "planner"
    teacher_params: str = "conf/planner/tuned.json"
    preview: list[float] = field(default_factory=lambda: list(BASE_PREVIEW))
    lap_clock: Optional[bool] = None
    cache: Optional[str] = None
    loss: ImitationConfig = field(default_factory=ImitationConfig)


@dataclass
class TrainConfig:
    """The whole of ``python -m racer.train``'s configuration (``conf/train.yaml``).

    Attributes:
        race: the race (shared with racer.evaluate and racer.tune); a training
            episode is a ``race.laps``-lap race.
        env: the env (port, reply timeout, end predicates); it races ``race``.
        transforms: the transform stack; ``transforms.aids.*`` override the aids.
        total_steps: environment steps of the run.
        threads: torch intra-op threads (1: a per-step policy call never waits for a
            second thread on a core that TORCS or another job holds).
        device: sac / residual_sac: the learner's torch device (``cpu``, ``cuda``,
            ``cuda:N``): networks, optimisers and every batch live there; the
            env stays on the CPU, each step's observation goes to the device and
            the action comes back.
        resume: a run folder to continue from its last checkpoint.
        checkpoint_every: env steps between checkpoints (0: only at the end).
        eval_every: a deterministic evaluation lap at the first episode end after
            every ``eval_every`` steps, and one of the final weights at the run's end unless no gradient step
            followed the last (0: never).
        eval_max_ticks: tick limit of an evaluation (and distillation) lap.
        select_races: in traffic (opponents in the race), races from the last grid slot
            (:func:`racer.evaluation.races.selection_races`) that choose the run's kept policy instead of
            one lap: bc / dagger / da_rb / dart / smile race them after every stage, sac / residual_sac at every
            evaluation (``best_policy.pt``); most finished, then positions gained against damage, then race
            time (:func:`racer.evaluation.races.selection_key`); each
            lap within ``eval_max_ticks``. 0: off.
        select_noise: sigma of N(0, sigma) on the steer over each selection race's start
            (``transforms.start_noise``), which makes the races from one slot distinct.
        base: residual_sac's frozen base (a student checkpoint); None = build one.
        expert: bc / dagger / da_rb / dart / smile: who labels the states: ``teacher`` (the analytic teacher) or ``planner``
            (the planning teacher on each track's model).
        teacher_params: bc / dagger / da_rb / dart / smile: the expert's parameter file (None: the teacher's hand-set
            parameters, the planner's shipped ones).
        traffic: expert=planner: its rules among other cars (racer.teacher.traffic.TrafficRules; group
            ``traffic``: racing, the default, or cautious).
        tracks: the run's tracks (``race.category``; empty: ``race.track`` alone), one TORCS each on ports
            ``env.port + i``. bc / dagger / da_rb / dart / smile: every stage drives its steps split evenly over them and laps
            each. sac / residual_sac: episodes take the tracks in turn, every evaluation laps each and
            ``best_policy.pt`` is the best mean lap (residual_sac's automatic base is distilled on all of them).
        track_cache: the folder of track models (the planner's and a track preview's; None:
            ~/.cache/racer/tracks); a missing one is built by a warm-up lap.
        practice: expert=planner: its practice laps on each track before the distillation drives
            (racer.teacher.practice).
        practice_slide: expert=planner: deg of slip angle beyond which a practice lap's tick counts as trouble and
            its plan is slowed there (0, the default: slides are not looked at).
    """

    race: RaceConfig = field(default_factory=lambda: RaceConfig(laps=2))
    env: EnvSettings = field(default_factory=EnvSettings)
    transforms: TransformsSettings = field(default_factory=TransformsSettings)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: Any = None
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    total_steps: int = 100_000
    seed: int = 0
    threads: int = 1
    device: str = "cpu"
    resume: Optional[str] = None
    checkpoint_every: int = 5000
    eval_every: int = 0
    eval_max_ticks: int = 6000
    select_races: int = 0
    select_noise: float = 0.3
    base: Optional[str] = None
    base_build: BaseBuildConfig = field(default_factory=BaseBuildConfig)
    expert: str = "teacher"
    teacher_params: Optional[str] = None
    traffic: TrafficRules = field(default_factory=TrafficRules)
    tracks: list[str] = field(default_factory=list)
    track_cache: Optional[str] = None
    practice: int = 8
    practice_slide: float = 0.0


@dataclass
class RunSettings:
    """A run's settings with everything resolved: what the trainers read.

    ``env.race`` is the run's race (``races`` every race of a distillation over
    several tracks), ``transforms.aids`` the aids it drives through; ``base`` and
    ``demo`` are set for residual_sac.
    """

    env: TorcsEnvConfig
    transforms: TransformsConfig
    model: ModelConfig
    loss: Any
    collector: CollectorConfig
    replay: ReplayConfig
    logger: LoggerConfig
    total_steps: int
    checkpoint_every: int
    eval_every: int
    eval_max_ticks: int
    select_races: int = 0
    select_noise: float = 0.3
    seed: int = 0
    threads: int = 1
    device: str = "cpu"
    teacher_params: Path | None = None
    base: Path | None = None
    demo: Path | None = None
    expert: str = "teacher"
    traffic: TrafficRules = field(default_factory=TrafficRules)
    races: tuple[RaceConfig, ...] = ()
    track_cache: str | None = None
    practice: int = 0
    practice_slide: float = 0.0
