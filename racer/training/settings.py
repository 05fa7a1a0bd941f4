"""The settings of a training run, as dataclasses: Hydra's structured configs of ``python -m racer.train``.

Each config group of ``conf/train.yaml`` is one of these classes (``racer.conf``
registers them), so a key that is not a field is an error naming it, and
``OmegaConf.to_object`` turns the composed configuration into a
:class:`TrainConfig` with nothing copied by hand. :func:`resolve` then makes
the run's :class:`RunSettings`: the driving aids resolved (the teacher's or the
base's aids with the command line's ``transforms.aids.*`` on top) and the
residual base's files checked.
"""

from __future__ import annotations

import os
from dataclasses import MISSING, asdict, dataclass, field, fields, make_dataclass, replace
from pathlib import Path
from typing import Any, Optional, get_type_hints

from racer.envs import RaceConfig, TorcsEnvConfig
from racer.teacher.practice import check_practice_slide
from racer.training.checkpoint import RESUME_OVERRIDES
from racer.teacher.traffic import TrafficRules
from racer.transforms import AidsConfig, TransformsConfig

BASE_HINT = (
    "residual_sac trains on top of a frozen base network: give base=PATH, a student checkpoint, or leave base "
    "unset to build one. Make one by distilling the teacher: "
    "`python -m racer.train +exp=dagger teacher_params=conf/teacher/hillclimb.json` (writes <run folder>/student.pt)."
)
OFF_POLICY = ("sac", "residual_sac")
ON_POLICY = ("ppo",)
IMITATION = ("bc", "dagger", "da_rb")
EXPERTS = ("teacher", "planner")
SCHEDULES = ("per_step", "between_episodes", "ray")


def _overrides_of(cls, name: str):
    """A dataclass with every field of ``cls`` as ``Optional`` and None by default: "keep the base's value"."""
    hints = get_type_hints(cls)
    return make_dataclass(name, [(f.name, Optional[hints[f.name]], None) for f in fields(cls)])


#: The ``transforms.aids`` node: overrides of :class:`AidsConfig` (None keeps the policy's own value).
AidsOverrides = _overrides_of(AidsConfig, "AidsOverrides")


def _field_default(f):
    return field(default=f.default) if f.default is not MISSING else field(default_factory=f.default_factory)


#: The ``env`` node: every field of :class:`TorcsEnvConfig` but ``race`` (the ``race`` node is the one race).
EnvSettings = make_dataclass(
    "EnvSettings",
    [(f.name, get_type_hints(TorcsEnvConfig)[f.name], _field_default(f)) for f in fields(TorcsEnvConfig) if f.name != "race"],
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


@dataclass
class ModelConfig:
    """Actor and critics: hidden layer widths, LayerNorm after every hidden layer (seed 004, Table 4);
    ``distribution``: ppo's action head (:data:`racer.models.ppo.DISTRIBUTIONS`: normal, tanh_normal,
    truncated_normal, beta)."""

    hidden: tuple[int, ...] = (256, 256, 128)
    distribution: str = "beta"


@dataclass
class SACConfig:
    """``loss=sac``: TorchRL's SACLoss; automatic entropy with target -dim(A) unless ``fixed_alpha``;
    ``compile``: the gradient step through torch.compile with fused Adam (racer.training.update; numbers
    equal to float rounding, not bit for bit; the first update compiles for tens of seconds)."""

    name: str = "sac"
    lr: float = 3.0e-4
    gamma: float = 0.99
    tau: float = 0.005
    alpha_init: float = 1.0
    fixed_alpha: bool = False
    compile: bool = False


@dataclass
class ResidualSACConfig(SACConfig):
    """``loss=residual_sac``: Eq. 6 on a frozen base; anchor weight beta from ``beta_start`` to 0 over
    ``beta_steps``; ``delta`` the residual's bound per action; ``demo`` the anchor's D_demo (a distillation
    ``dataset/`` folder; None = the one next to the base)."""

    name: str = "residual_sac"
    lr: float = 1.0e-4
    alpha_init: float = 0.02
    fixed_alpha: bool = True
    alpha_n: float = 2.5
    beta_start: float = 100.0
    beta_steps: int = 400_000
    delta: tuple[float, float] = (0.15, 0.50)
    demo: Optional[str] = None


#: ImitationConfig.keep's choices.
KEEP = ("best", "last")


@dataclass
class ImitationConfig:
    """``loss=bc|dagger|da_rb``: distilling the teacher (see ``racer.training.imitation``).

    Attributes:
        demo_steps: teacher transitions recorded first (seed 004: 5e5).
        iterations: DAgger iterations after BC (0 for bc).
        steps_per_iter: learner steps per iteration (seed 004: 1e5).
        mix: the teacher acts with probability ``mix ** iteration``.
        alpha, criterion: DA-RB keeps states above ``alpha`` times the maximum of
            the criterion (``brake`` or ``all``).
        epochs, batch_size, lr, val_fraction, patience: the regression (early
            stopping on the validation share).
        corner_weight: k of Eq. 7.
        traffic_weight: k_t, the extra weight of states near other cars (stage 2; 0 = Eq. 7 alone:
            :func:`racer.losses.bc.corner_weighted_loss`).
        traffic_range: m, the nearest car's distance below which a state weighs more (with ``traffic_weight``).
        expert_noise: sigma of N(0, sigma) added to the steer whenever the expert's action is executed (DART:
            the car leaves the expert's line a little and the label stays the expert's clean action, so the
            student sees how the expert recovers); 0: the expert drives its own line.
        expert_noise_ticks: ticks each draw of that noise is held (1: a new draw every tick; 25: half a second,
            which moves the car off the line further than white noise of the same sigma).
        mirror: also train on every labelled state's mirror image (:mod:`racer.transforms.mirror`: the track
            reflected left to right, the steer label negated), which doubles each fit's data; needs
            ``transforms.lap_clock=false``.
        keep: which stage's student becomes ``student.pt``: ``best`` (ranked by its closed-loop laps, or by its
            selection races with ``select_races``) or ``last`` (the final stage, trained on the whole aggregate;
            every stage is still lapped, raced and saved in ``stages/``).
    """

    name: str = "bc"
    demo_steps: int = 50_000
    iterations: int = 0
    steps_per_iter: int = 0
    mix: float = 0.5
    alpha: float = 0.5
    criterion: str = "brake"
    epochs: int = 50
    batch_size: int = 1024
    lr: float = 1.0e-3
    val_fraction: float = 0.2
    patience: int = 10
    corner_weight: float = 4.0
    traffic_weight: float = 0.0
    traffic_range: float = 20.0
    expert_noise: float = 0.0
    expert_noise_ticks: int = 1
    mirror: bool = False
    keep: str = "best"

    def __post_init__(self) -> None:
        from racer.losses.bc import check_traffic_values  # torch's objectives, imported when a config is made

        if self.keep not in KEEP:
            raise ValueError(f"loss.keep={self.keep!r}: choose one of {KEEP} (the ranked best stage or the last)")
        check_traffic_values(self.traffic_weight, self.traffic_range)  # before the warm-up and practice laps
        if not 0.0 <= self.expert_noise <= 1.0:
            raise ValueError(f"loss.expert_noise={self.expert_noise}: give the sigma of the steer noise on the expert's "
                             "executed actions, 0 (off) to 1")  # fmt: skip
        if self.expert_noise_ticks < 1:
            raise ValueError(f"loss.expert_noise_ticks={self.expert_noise_ticks}: give the ticks a noise draw is held, "
                             ">= 1")  # fmt: skip


@dataclass
class PPOConfig:
    """``loss=ppo``: TorchRL's ClipPPOLoss with GAE; the defaults are seed 003's (from SB3's).

    Attributes:
        frames_per_batch: environment steps collected per batch, over all ``collector.envs`` TORCS instances
            (a multiple of them).
        epochs: passes over each batch; minibatch_size: transitions per gradient step.
        clip_epsilon: the ratio's clip; entropy_coeff, critic_coeff: weights of the entropy bonus and the
            value loss (squared error); max_grad_norm: the gradients' norm bound.
        gamma, lmbda: discount and GAE's lambda; normalize_advantage: per minibatch.
    """

    name: str = "ppo"
    lr: float = 3.0e-4
    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.1
    entropy_coeff: float = 0.0
    critic_coeff: float = 0.5
    max_grad_norm: float = 0.5
    frames_per_batch: int = 1024
    epochs: int = 10
    minibatch_size: int = 128
    normalize_advantage: bool = True


#: The loss group's options.
LOSSES = {
    "sac": SACConfig(),
    "residual_sac": ResidualSACConfig(),
    "bc": ImitationConfig(),
    "dagger": ImitationConfig(name="dagger", iterations=5, steps_per_iter=20_000),
    "da_rb": ImitationConfig(name="da_rb", iterations=5, steps_per_iter=20_000),
    "ppo": PPOConfig(),
}


@dataclass
class CollectorConfig:
    """``collector``: ``per_step`` (``utd`` gradient steps after every env step), ``between_episodes``
    (``utd`` per collected step while the car is parked) or ``ray`` (sac / residual_sac: ``num_workers`` TORCS
    workers on a Ray cluster send batches of ``frames_per_batch`` steps, ``utd`` gradient steps follow each step
    received; :mod:`racer.training.distributed`). ``warmup_steps`` before learning (sac: uniform random
    actions; residual_sac: its untrained residual). ``update_threads``: torch intra-op threads of the
    gradient steps (None: the run's ``threads``; 0: every CPU this process may use). The between_episodes
    option sets 0: the car is parked while the steps run, so the core TORCS drives on is free.
    ``envs``: ppo: TORCS instances batched in one env (``TorcsEnv(num_envs=N)``, ports ``env.port`` ..
    ``env.port + N - 1``; evaluation laps run on ``env.port + N``).
    ``address``: ray: the cluster to join (``auto``: the one ``ray start`` made on this machine;
    ``HOST:PORT`` of its head; None: a local cluster started and stopped by the run). Worker k drives on port
    ``env.port + k`` (k = 1 .. num_workers) of the machine it lands on; evaluation laps run here on
    ``env.port``."""

    schedule: str = "per_step"
    warmup_steps: int = 10_000
    utd: int = 1
    update_threads: Optional[int] = None
    envs: int = 1
    num_workers: int = 2
    frames_per_batch: int = 500
    address: Optional[str] = None

    def gradient_threads(self, threads: int) -> int:
        """The intra-op thread count of the gradient steps, for a run of ``threads`` threads."""
        if self.update_threads is None:
            return threads
        return self.update_threads or len(os.sched_getaffinity(0))


@dataclass
class ReplayConfig:
    """``replay``: memmap storage of ``size`` transitions in the run folder, batches of ``batch_size``."""

    size: int = 1_000_000
    batch_size: int = 256


@dataclass
class LoggerConfig:
    """``logger``: ``csv`` or ``wandb`` (also writes the CSV; offline unless WANDB_MODE or a key says
    otherwise); a loss row every ``log_every`` env steps."""

    backend: str = "csv"
    project: str = "racer"
    log_every: int = 1000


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
            every ``eval_every`` steps (0: never).
        eval_max_ticks: tick limit of an evaluation (and distillation) lap.
        select_races: in traffic (opponents in the race), races from the last grid slot
            (:func:`racer.evaluation.races.selection_races`) that choose the run's kept policy instead of
            one lap: bc / dagger / da_rb race them after every stage, sac / residual_sac at every
            evaluation (``best_policy.pt``); most finished, then least damage, then best position; each
            lap within ``eval_max_ticks``. 0: off.
        select_noise: sigma of N(0, sigma) on the steer over each selection race's start
            (``transforms.start_noise``), which makes the races from one slot distinct.
        base: residual_sac's frozen base (a student checkpoint); None = build one.
        expert: bc / dagger / da_rb: who labels the states: ``teacher`` (the analytic teacher) or ``planner``
            (the planning teacher on each track's model).
        teacher_params: bc / dagger / da_rb: the expert's parameter file (None: the teacher's hand-set
            parameters, the planner's shipped ones).
        traffic: expert=planner: its rules among other cars (racer.teacher.traffic.TrafficRules; group
            ``traffic``: racing, the default, or cautious).
        tracks: the run's tracks (``race.category``; empty: ``race.track`` alone), one TORCS each on ports
            ``env.port + i``. bc / dagger / da_rb: every stage drives its steps split evenly over them and laps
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


def resolve(cfg: TrainConfig, loss: Any = None, teacher_params: str | None = None) -> RunSettings:
    """Check ``cfg`` and resolve it into :class:`RunSettings`; errors name the bad value and the fix.

    ``loss`` and ``teacher_params`` replace the config's (the automatic base build
    runs its own distillation loss within the main job's config)."""
    loss = loss if loss is not None else cfg.loss
    teacher_params = teacher_params if teacher_params is not None else cfg.teacher_params
    if loss is None or loss.name not in OFF_POLICY + ON_POLICY + IMITATION:
        raise ValueError(f"loss={getattr(loss, 'name', None)!r}: choose one of {OFF_POLICY + ON_POLICY + IMITATION} "
                         "(+exp=NAME)")  # fmt: skip
    if cfg.total_steps < 1:
        raise ValueError(f"total_steps={cfg.total_steps}: give a positive number of environment steps")
    if cfg.collector.schedule not in SCHEDULES:
        raise ValueError(f"collector.schedule={cfg.collector.schedule!r}: choose one of {SCHEDULES}")
    if cfg.collector.update_threads is not None and cfg.collector.update_threads < 0:
        raise ValueError(
            f"collector.update_threads={cfg.collector.update_threads}: give null (the run's threads), 0 (every CPU) "
            "or a thread count"
        )
    if cfg.threads < 1:
        raise ValueError(f"threads={cfg.threads}: give a positive number of torch intra-op threads")
    if cfg.collector.schedule == "ray":
        _check_ray(cfg.collector, loss.name)
    if cfg.collector.envs < 1 or (cfg.collector.envs > 1 and loss.name not in ON_POLICY):
        raise ValueError(f"collector.envs={cfg.collector.envs}: ppo collects from 1 or more TORCS instances; "
                         f"{loss.name} drives one (collector.envs=1)")  # fmt: skip
    if loss.name in ON_POLICY:
        _check_ppo(loss, cfg)
    elif cfg.transforms.constant_speed is not None:
        raise ValueError(f"transforms.constant_speed={cfg.transforms.constant_speed} (the steering-only task) is for "
                         f"ppo; {loss.name}'s networks act (steer, accel-brake)")  # fmt: skip
    if cfg.expert not in EXPERTS:
        raise ValueError(f"expert={cfg.expert!r}: choose one of {EXPERTS}")
    if cfg.practice < 0:
        raise ValueError(f"practice={cfg.practice}: give a number of practice laps, >= 0")
    check_practice_slide(cfg.practice_slide)  # before the warm-up
    if cfg.tracks and loss.name not in IMITATION + OFF_POLICY:
        raise ValueError(f"tracks={list(cfg.tracks)} is for {IMITATION + OFF_POLICY}; {loss.name} trains on race.track "
                         "alone")  # fmt: skip
    if len(cfg.tracks) > 1 and loss.name in OFF_POLICY and (cfg.collector.schedule == "ray" or cfg.select_races):
        raise ValueError(f"tracks={list(cfg.tracks)}: {loss.name} over several tracks drives them here in turn; "
                         "use collector=per_step or between_episodes and select_races=0")  # fmt: skip
    _check_selection(cfg, loss.name)
    env = env_config(cfg.env, cfg.race)
    aids, base, demo, params, observation = None, None, None, None, None
    transforms = cfg.transforms
    if loss.name in IMITATION:
        if loss.mirror and transforms.lap_clock:
            raise ValueError("loss.mirror=true with transforms.lap_clock=true: a mirror image keeps its place and time "
                             "on the lap, which names the unmirrored track; set transforms.lap_clock=false")  # fmt: skip
        params = Path(teacher_params) if teacher_params else None
        # the expert's aids (the teacher's tuned shift, traction, ABS and launch knobs) are the run's aids
        aids = expert_params(cfg.expert, params).aids()
    elif loss.name == "residual_sac":
        base, demo = _base_files(cfg.base, loss.demo)
        from racer.training.builders import load_base

        student = load_base(base, transforms.stage, transforms.opponent_encoding)  # at the run's stage
        aids = AidsConfig.from_dict(student.aids)  # drive the base through its own aids
        observation = student.observation  # and give it the observation it learnt from
        if transforms.preview and list(transforms.preview) != list(observation.preview):
            raise ValueError(f"transforms.preview={list(transforms.preview)}: the base {base} reads the preview "
                             f"{list(observation.preview)}; leave transforms.preview unset")  # fmt: skip
        if transforms.opponent_motion and not observation.opponent_motion:
            raise ValueError(f"transforms.opponent_motion=true: the base {base} does not read the opponents' motion; "
                             "leave transforms.opponent_motion unset")  # fmt: skip
    transforms = transforms.resolve(aids)
    if observation is not None:
        transforms = transforms.with_observation(observation)
    races = tuple(replace(cfg.race, track=t) for t in cfg.tracks) or (cfg.race,)
    return RunSettings(
        env=env, transforms=transforms, model=cfg.model, loss=loss, collector=cfg.collector,
        replay=cfg.replay, logger=cfg.logger, total_steps=cfg.total_steps, checkpoint_every=cfg.checkpoint_every,
        eval_every=cfg.eval_every, eval_max_ticks=cfg.eval_max_ticks, select_races=cfg.select_races,
        select_noise=cfg.select_noise, seed=cfg.seed, threads=cfg.threads, device=learner_device(cfg.device),
        teacher_params=params, base=base, demo=demo, expert=cfg.expert, traffic=cfg.traffic, races=races,
        track_cache=cfg.track_cache, practice=cfg.practice, practice_slide=cfg.practice_slide,
    )  # fmt: skip


def _check_selection(cfg: TrainConfig, loss: str) -> None:
    if cfg.select_races < 0 or cfg.select_noise < 0:
        raise ValueError(f"select_races={cfg.select_races}, select_noise={cfg.select_noise}: give a number of races "
                         ">= 0 and a steer sigma >= 0")  # fmt: skip
    if not cfg.select_races:
        return
    if not cfg.race.opponents:
        raise ValueError(f"select_races={cfg.select_races}: selection races are races among opponents; give the race "
                         "opponents (+race@race=inferno5) or leave select_races=0")  # fmt: skip
    if cfg.race.racers != 1:
        raise ValueError(f"select_races={cfg.select_races} races one racer car; race.racers={cfg.race.racers}")
    if loss in ON_POLICY:
        raise ValueError(f"select_races={cfg.select_races} is for {IMITATION + OFF_POLICY}; ppo keeps its fastest "
                         "evaluation lap")  # fmt: skip


def _check_ray(collector: CollectorConfig, loss: str) -> None:
    if loss not in OFF_POLICY:
        raise ValueError(f"collector=ray collects for {OFF_POLICY}; {loss} collects in its own loop (ppo: "
                         "collector.envs=N TORCS instances; bc/dagger/da_rb: the expert's episodes)")  # fmt: skip
    if collector.num_workers < 1:
        raise ValueError(f"collector.num_workers={collector.num_workers}: give at least one Ray worker")
    if collector.frames_per_batch < 1:
        raise ValueError(f"collector.frames_per_batch={collector.frames_per_batch}: give a positive number of steps")


def _check_ppo(loss: PPOConfig, cfg: TrainConfig) -> None:
    from racer.models.ppo import DISTRIBUTIONS

    if cfg.model.distribution not in DISTRIBUTIONS:
        raise ValueError(f"model.distribution={cfg.model.distribution!r}: choose one of {sorted(DISTRIBUTIONS)}")
    envs = cfg.collector.envs
    if loss.frames_per_batch < envs or loss.frames_per_batch % envs:
        raise ValueError(f"loss.frames_per_batch={loss.frames_per_batch}: give a multiple of collector.envs={envs} "
                         "(each instance drives the same number of steps a batch)")  # fmt: skip
    if not 0 < loss.minibatch_size <= loss.frames_per_batch:
        raise ValueError(f"loss.minibatch_size={loss.minibatch_size}: give 1 .. loss.frames_per_batch "
                         f"({loss.frames_per_batch})")  # fmt: skip
    if loss.epochs < 1:
        raise ValueError(f"loss.epochs={loss.epochs}: give at least one pass over each batch")
    if not 0 < loss.clip_epsilon < 1:
        raise ValueError(f"loss.clip_epsilon={loss.clip_epsilon}: give a ratio clip in (0, 1), e.g. 0.1 or 0.2")


def expert_params(expert: str, path: Path | None):
    """The parameters of ``expert`` (:data:`EXPERTS`) from ``path``: a TeacherParams (None: hand-set) or a
    PlannerParams (None: the shipped tuned ones)."""
    if expert == "planner":
        from racer.teacher.planner import PlannerParams

        return PlannerParams.named(None if path is None else str(path))
    from racer.teacher import TeacherParams

    return TeacherParams.load(path) if path else TeacherParams()


def learner_device(device: str) -> str:
    """``device`` checked: a torch device of type cpu or cuda that this machine has."""
    import torch

    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device={device!r} is not a torch device; use cpu, cuda or cuda:N") from None
    if parsed.type not in ("cpu", "cuda"):
        raise ValueError(f"device={device!r}: the learner runs on cpu or cuda")
    if parsed.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(
                f"device={device!r}: torch {torch.__version__} sees no CUDA device (torch.cuda.is_available() is "
                "False); use device=cpu, or a CUDA build of torch on a machine with a GPU"
            )
        if parsed.index is not None and parsed.index >= torch.cuda.device_count():
            raise ValueError(f"device={device!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return str(parsed)


def _base_files(base: str | None, demo: str | None) -> tuple[Path, Path]:
    if not base:
        raise ValueError(BASE_HINT)
    base = Path(base)
    if not base.is_file():
        raise FileNotFoundError(f"base={base}: no such file. {BASE_HINT}")
    demo = Path(demo) if demo else base.parent / "dataset"
    if not (demo / "meta.json").is_file():
        raise FileNotFoundError(
            f"loss.demo={demo}: no demonstration dataset there. The anchor of Eq. 6 samples its states from one: "
            "give loss.demo=FOLDER, the dataset/ a distillation run (+exp=bc|dagger|da_rb) writes next to student.pt"
        )
    return base, demo


def load_train_config(path: Path) -> TrainConfig:
    """The :class:`TrainConfig` of a run from the ``config.yaml`` racer.train wrote in its folder."""
    from omegaconf import OmegaConf

    return train_config_from(OmegaConf.load(path), path)


def train_config_from(raw, source) -> TrainConfig:
    """:class:`TrainConfig` from a plain (untyped) configuration; ``source`` names it in errors."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    name = OmegaConf.select(raw, "loss.name")
    if name not in LOSSES:
        raise ValueError(f"{source}: loss.name={name!r} is not one of {sorted(LOSSES)}; is this a racer.train config.yaml?")
    schema = OmegaConf.structured(TrainConfig(loss=LOSSES[name]))
    try:
        return OmegaConf.to_object(OmegaConf.merge(schema, raw))
    except OmegaConfBaseException as e:
        raise ValueError(f"{source} does not fit this version's training settings ({e}); retrain, or read it by hand") from None


def resume_config(run_dir: Path, overrides: list[str]):
    """The configuration that resumes ``run_dir``: its own ``config.yaml`` with the command line's
    :data:`RESUME_OVERRIDES` on top; returns (TrainConfig, the merged plain config). Any other
    override is refused: a resumed run keeps the settings its checkpoint was made with."""
    from omegaconf import OmegaConf

    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"resume={run_dir}: no config.yaml there; give the folder of a racer.train run")
    saved = OmegaConf.load(path)
    keys = {o: o.lstrip("+~").split("=", 1)[0] for o in overrides}
    # ``loss=NAME`` naming the run's own loss only lets Hydra compose ``loss.iterations`` (the default group is sac)
    same_loss = {o for o, k in keys.items() if k == "loss" and o.split("=", 1)[1] == saved.loss.name}
    refused = [o for o, k in keys.items()
               if not k.startswith(RESUME_OVERRIDES) and not k.startswith("hydra.") and o not in same_loss]  # fmt: skip
    if refused:
        raise ValueError(
            f"resume={run_dir} continues that run with its own settings ({path}); {refused} cannot change on resume. "
            f"Give only resume=RUN and, if needed, total_steps=N (for bc/dagger/da_rb: loss=NAME loss.iterations=N), "
            "env.port=P, threads=N, device=D, collector.update_threads=N, collector.num_workers=N, "
            "collector.address=A or logger.*=..."
        )
    allowed = [o.lstrip("+") for o, k in keys.items() if k != "resume" and not k.startswith("hydra.") and o not in same_loss]
    raw = OmegaConf.merge(saved, OmegaConf.from_dotlist(allowed))
    raw.resume = str(run_dir)
    return train_config_from(raw, path), raw
