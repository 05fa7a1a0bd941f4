"""A training run's configuration checked and resolved: :func:`resolve` turns a
:class:`racer.training.config.TrainConfig` into the :class:`racer.training.config.RunSettings` the trainers
read, with the driving aids resolved (the expert's or the base's aids with the command line's
``transforms.aids.*`` on top) and the residual base's files checked. Every error names the bad value and
the fix.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from racer.models.camera_student import CAMERA_VECTORS
from racer.models.cnn import MIN_SIDE, NORMS
from racer.models.conditional import CONDITIONALS
from racer.models.ppo import DISTRIBUTIONS
from racer.losses.config import IMITATION, OFF_POLICY, ON_POLICY, PPOConfig
from racer.teacher import TeacherParams
from racer.teacher.planner import PlannerParams
from racer.teacher.practice import check_practice_slide
from racer.training.builders import load_base
from racer.training.collection import SCHEDULES, CollectorConfig
from racer.training.config import RunSettings, TrainConfig, env_config
from racer.training.device import learner_device
from racer.transforms import AidsConfig

BASE_HINT = (
    "residual_sac trains on top of a frozen base network: give base=PATH, a student checkpoint, or leave base "
    "unset to build one. Make one by distilling the teacher: "
    "`python -m racer.train +exp=dagger teacher_params=conf/teacher/hillclimb.json` (writes <run folder>/student.pt)."
)
#: The Hydra configuration folder (``conf/`` of the checkout).
CONF = Path(__file__).resolve().parents[2] / "conf"
#: Who labels a distillation's states (``expert=``).
EXPERTS = ("teacher", "planner")


def compose_settings(*overrides: str) -> RunSettings:
    """The settings ``python -m racer.train OVERRIDES`` runs with: ``conf/train.yaml`` composed with the
    command-line ``overrides`` (``"+exp=ppo_steer_camera"``, ``"seed=1"``, ...) and resolved; starts nothing.

    Raises:
        ValueError: an unknown setting or a bad value, as :func:`racer.conf.to_object` and :func:`resolve` name it.
    """
    from hydra import compose, initialize_config_dir

    from racer.conf import register, to_object

    register()
    with initialize_config_dir(str(CONF), version_base=None):
        return resolve(to_object(compose("train", overrides=list(overrides))))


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
    _check_camera(cfg, loss.name)
    if cfg.env.lead_in is not None and loss.name not in ON_POLICY:
        raise ValueError(f"env.lead_in={list(cfg.env.lead_in)} starts ppo's training episodes along the lap (its "
                         f"evaluations run from the grid on their own TORCS); {loss.name} evaluates on its training "
                         "instance: leave env.lead_in unset (DAgger's learner starts along the lap with "
                         "loss.lead_in)")  # fmt: skip
    if cfg.env.action_repeat > 1:
        _check_action_repeat(cfg, loss.name)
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
    _check_model(cfg, loss)
    env = env_config(cfg.env, cfg.race)
    aids, base, demo, params, observation = None, None, None, None, None
    transforms = cfg.transforms
    if loss.name in IMITATION:
        if loss.mirror and transforms.lap_clock:
            raise ValueError("loss.mirror=true with transforms.lap_clock=true: a mirror image keeps its place and time "
                             "on the lap, which names the unmirrored track; set transforms.lap_clock=false")  # fmt: skip
        if loss.pass_weight > 0 and (cfg.expert != "planner" or not cfg.race.opponents or transforms.stage != 2):
            raise ValueError(f"loss.pass_weight={loss.pass_weight} trains on the planner's pass decisions in traffic: "
                             f"set expert=planner (now {cfg.expert}), race opponents (+race@race=inferno5) and "
                             f"transforms.stage=2 (now {transforms.stage}), or leave loss.pass_weight=0")  # fmt: skip
        params = Path(teacher_params) if teacher_params else None
        # the expert's aids (the teacher's tuned shift, traction, ABS and launch knobs) are the run's aids
        aids = expert_params(cfg.expert, params).aids()
    elif loss.name == "residual_sac":
        base, demo = _base_files(cfg.base, loss.demo)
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


def _check_model(cfg: TrainConfig, loss) -> None:
    """A distillation with high-level commands learns them from the planner, which executes them; a conditional
    student (``model=cil_*``) is distilled, reads the command and is not also branched by pass decisions."""
    if cfg.transforms.commands and loss.name in IMITATION and cfg.expert != "planner":
        raise ValueError(f"transforms.commands=true: a student learns each command from an expert that executes "
                         f"it: set expert=planner (now {cfg.expert})")  # fmt: skip
    if cfg.model.conditional is not None:
        if cfg.model.conditional not in CONDITIONALS:
            raise ValueError(f"model.conditional={cfg.model.conditional!r}: choose one of {CONDITIONALS} "
                             "(model=cil_branched|cil_early|cil_late)")  # fmt: skip
        if loss.name not in IMITATION:
            raise ValueError(f"model.conditional={cfg.model.conditional}: conditional networks are distilled "
                             f"students (loss {IMITATION}); {loss.name} trains its own networks")  # fmt: skip
        if not cfg.transforms.commands:
            raise ValueError(f"model.conditional={cfg.model.conditional} reads the high-level command: set "
                             "transforms.commands=true")  # fmt: skip
        if getattr(loss, "pass_weight", 0) > 0:
            raise ValueError(f"model.conditional={cfg.model.conditional} with loss.pass_weight={loss.pass_weight}: "
                             "a student is branched by the command or by pass decisions, not both")  # fmt: skip


def _check_camera(cfg: TrainConfig, loss_name: str) -> None:
    """A policy on the camera's image needs the camera, and is PPO's (seed 003's task); a camera student
    (``model.camera_vector``) needs the camera too, and is distilled by bc, dagger, da_rb or dart. Either's CNN
    needs its norm and frames of at least :data:`MIN_SIDE` pixels a side. ``model.share_cnn`` needs a camera
    PPO's CNN."""
    if cfg.model.share_cnn and not (cfg.transforms.image and loss_name in ON_POLICY):
        raise ValueError("model.share_cnn=true shares a camera PPO actor's CNN with its value network: it needs "
                         "transforms.image=true and loss=ppo (+exp=ppo_steer_camera)")  # fmt: skip
    if cfg.model.camera_vector is not None:
        _check_camera_student(cfg, loss_name)
    elif cfg.transforms.image:
        if cfg.env.camera is None:
            raise ValueError("transforms.image=true reads the camera's frame: give env.camera (e.g. "
                             "env.camera={width:64,height:64}), or +exp=ppo_steer_camera")  # fmt: skip
        if loss_name not in ON_POLICY:
            raise ValueError(f"transforms.image=true: {loss_name}'s networks read the observation vector; camera "
                             f"policies train with {ON_POLICY} (+exp=ppo_steer_camera; a camera student of "
                             "the planner: +exp=dagger_camera)")  # fmt: skip
    else:
        return
    if cfg.model.cnn_norm not in NORMS:
        raise ValueError(f"model.cnn_norm={cfg.model.cnn_norm!r}: choose one of {NORMS}")
    if min(cfg.env.camera.height, cfg.env.camera.width) < MIN_SIDE:
        raise ValueError(f"env.camera={cfg.env.camera.width}x{cfg.env.camera.height}: seed 003's CNN needs each side "
                         f">= {MIN_SIDE} pixels")  # fmt: skip


def _check_camera_student(cfg: TrainConfig, loss_name: str) -> None:
    vector = cfg.model.camera_vector
    if vector not in CAMERA_VECTORS:
        raise ValueError(f"model.camera_vector={vector!r}: choose one of {CAMERA_VECTORS}")
    if cfg.env.camera is None:
        raise ValueError("model=camera distils a student of the camera's frames: give env.camera (e.g. "
                         "env.camera={width:50,height:50,view:chase_high}), or +exp=dagger_camera")  # fmt: skip
    distillers = tuple(m for m in IMITATION if m != "smile")
    if loss_name not in distillers:
        why = ("smile's mixture of students is one of vector students" if loss_name == "smile" else
               f"{loss_name} trains its own networks (a camera policy of ppo: +exp=ppo_steer_camera)")  # fmt: skip
        raise ValueError(f"model=camera is a distilled student: train it with loss {distillers} (+exp=dagger_camera); "
                         f"{why}")  # fmt: skip
    if cfg.transforms.image:
        raise ValueError("model=camera reads the camera's frames itself; leave transforms.image=false (the image key "
                         "is ppo's camera input)")  # fmt: skip
    if cfg.model.conditional is not None:
        raise ValueError(f"model.conditional={cfg.model.conditional} with model.camera_vector={vector}: a student is "
                         "conditional on the command or a camera student, not both")  # fmt: skip


def _check_action_repeat(cfg: TrainConfig, loss: str) -> None:
    """``env.action_repeat`` is ppo's, and its evaluations hold each command tick by tick
    (:class:`racer.transforms.hold_command.HoldCommand`), which a stack of frames would read differently."""
    repeat = cfg.env.action_repeat
    if loss not in ON_POLICY:
        raise ValueError(f"env.action_repeat={repeat} holds each of ppo's commands for {repeat} ticks; {loss} acts "
                         "every tick (its demonstrations and evaluations are ticks): leave env.action_repeat at 1")  # fmt: skip
    if cfg.transforms.image_frames > 1:
        raise ValueError(f"env.action_repeat={repeat} with transforms.image_frames={cfg.transforms.image_frames}: "
                         f"training would stack every {repeat}th frame and its tick-by-tick evaluations every "
                         "frame; use one of them")  # fmt: skip


def _check_ppo(loss: PPOConfig, cfg: TrainConfig) -> None:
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
    if loss.stop_at_lap and not cfg.eval_every:
        raise ValueError("loss.stop_at_lap=true ends the run at the first evaluation that laps: give eval_every > 0 "
                         "(env steps between evaluations)")  # fmt: skip
    if not 0 < loss.clip_epsilon < 1:
        raise ValueError(f"loss.clip_epsilon={loss.clip_epsilon}: give a ratio clip in (0, 1), e.g. 0.1 or 0.2")
    if loss.target_kl is not None and not loss.target_kl > 0:
        raise ValueError(f"loss.target_kl={loss.target_kl}: give a KL bound in nats > 0 (e.g. 0.02), or null for "
                         "every epoch")  # fmt: skip


def expert_params(expert: str, path: Path | None):
    """The parameters of ``expert`` (:data:`EXPERTS`) from ``path``: a TeacherParams (None: hand-set) or a
    PlannerParams (None: the shipped tuned ones)."""
    if expert == "planner":
        return PlannerParams.named(None if path is None else str(path))
    return TeacherParams.load(path) if path else TeacherParams()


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
