"""From the Hydra configuration (``conf/train.yaml`` and its groups) to the settings the trainer reads."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from racer.envs import RaceConfig, TerminationConfig, TorcsEnvConfig
from racer.transforms import AidsConfig, TransformsConfig

BASE_HINT = (
    "residual_sac trains on top of a frozen base network: give base=PATH, a student checkpoint, or leave base "
    "unset to build one. Make one by distilling the teacher: "
    "`python -m racer.train +exp=dagger teacher_params=conf/teacher/hillclimb.json` (writes <run folder>/student.pt)."
)


@dataclass
class RunSettings:
    """Everything one training run needs, resolved and validated."""

    env: TorcsEnvConfig
    transforms: TransformsConfig
    loss: str
    hidden: tuple[int, ...]
    lr: float
    gamma: float
    tau: float
    alpha_init: float
    fixed_alpha: bool
    schedule: str
    warmup_steps: int
    utd: int
    replay_size: int
    batch_size: int
    total_steps: int
    checkpoint_every: int
    eval_every: int
    eval_max_ticks: int
    logger_backend: str
    project: str
    log_every: int
    base: Path | None = None
    demo: Path | None = None
    alpha_n: float = 2.5
    beta_start: float = 100.0
    beta_steps: int = 400_000
    delta: tuple[float, float] = (0.15, 0.50)


@dataclass
class ImitationSettings:
    """A distillation run (bc, dagger, da_rb): see ``racer.training.imitation``."""

    env: TorcsEnvConfig
    transforms: TransformsConfig
    mode: str
    teacher_params: Path | None
    demo_steps: int
    iterations: int
    steps_per_iter: int
    mix: float
    alpha: float
    criterion: str
    epochs: int
    batch_size: int
    lr: float
    val_fraction: float
    patience: int
    corner_weight: float
    steer_noise: float
    lap_max_ticks: int


IMITATION = ("bc", "dagger", "da_rb")


def _env_and_transforms(cfg: DictConfig, aids_base: AidsConfig | None = None) -> tuple[TorcsEnvConfig, TransformsConfig]:
    """The env and the transform stack; the aids are ``aids_base`` (default: AidsConfig()) with transforms.aids on top."""
    e = cfg.env
    race = RaceConfig(
        track=e.track, category=e.category, car=e.car, laps=e.laps, fuel_factor=e.fuel_factor,
        damage_factor=e.damage_factor,
    )  # fmt: skip
    env = TorcsEnvConfig(race=race, port=e.port, timeout_us=e.timeout_us, termination=TerminationConfig(max_ticks=e.max_ticks))
    t = cfg.transforms
    aids = (aids_base or AidsConfig()).with_overrides(**OmegaConf.to_container(t.aids, resolve=True))
    transforms = TransformsConfig(
        aids=aids, stage=t.stage, steer_noise=t.steer_noise, vecnorm=t.vecnorm, reward_scale=t.reward_scale,
        reward_clip=t.reward_clip,
    )  # fmt: skip
    return env, transforms


def imitation_settings_from(cfg: DictConfig) -> ImitationSettings:
    from racer.teacher import TeacherParams

    teacher = TeacherParams.load(cfg.teacher_params) if cfg.teacher_params else TeacherParams()
    # the teacher's tuned aids knobs (shift points, traction, ABS, launch) are the run's aids
    env, transforms = _env_and_transforms(cfg, teacher.aids())
    i = cfg.loss
    return ImitationSettings(
        env=env, transforms=transforms, mode=i.name, teacher_params=Path(cfg.teacher_params) if cfg.teacher_params else None,
        demo_steps=i.demo_steps, iterations=i.iterations, steps_per_iter=i.steps_per_iter, mix=i.mix, alpha=i.alpha,
        criterion=i.criterion, epochs=i.epochs, batch_size=i.batch_size, lr=i.lr, val_fraction=i.val_fraction,
        patience=i.patience, corner_weight=i.corner_weight, steer_noise=cfg.transforms.steer_noise,
        lap_max_ticks=cfg.eval_max_ticks,
    )  # fmt: skip


def base_build_settings(cfg: DictConfig) -> ImitationSettings:
    """DAgger (BC when ``iterations`` is 0) of the shipped teacher, the automatic base of residual_sac
    (``cfg.base_build``)."""
    from racer.teacher import TeacherParams

    b = cfg.base_build
    teacher = TeacherParams.load(b.teacher_params)
    env, transforms = _env_and_transforms(cfg, teacher.aids())
    return ImitationSettings(
        env=env, transforms=transforms, mode="dagger", teacher_params=Path(b.teacher_params), demo_steps=b.demo_steps,
        iterations=b.iterations, steps_per_iter=b.steps_per_iter, mix=0.5, alpha=0.5, criterion="brake", epochs=b.epochs, batch_size=1024,
        lr=1e-3, val_fraction=0.2, patience=10, corner_weight=4.0, steer_noise=cfg.transforms.steer_noise,
        lap_max_ticks=cfg.eval_max_ticks,
    )  # fmt: skip


def settings_from(cfg: DictConfig) -> RunSettings:
    """Validate and convert; errors name the bad value and what to do."""
    if cfg.total_steps < 1:
        raise ValueError(f"total_steps={cfg.total_steps}: give a positive number of environment steps")
    loss = cfg.loss
    extra = {}
    aids_base = None
    if loss.name == "residual_sac":
        if not cfg.base:
            raise SystemExit(BASE_HINT)
        base = Path(cfg.base)
        if not base.is_file():
            raise SystemExit(f"base={base}: no such file. {BASE_HINT}")
        from racer.models import Student

        aids_base = AidsConfig.from_dict(Student.load(base).aids)  # drive the base through its own aids
        demo = Path(loss.demo) if loss.get("demo") else base.parent / "dataset"
        if not (demo / "meta.json").is_file():
            raise SystemExit(
                f"loss.demo={demo}: no demonstration dataset there. The anchor of Eq. 6 samples its states from one: "
                "give loss.demo=FOLDER, the dataset/ a distillation run (+exp=bc|dagger|da_rb) writes next to student.pt"
            )
        extra = dict(base=base, demo=demo, alpha_n=loss.alpha_n, beta_start=loss.beta_start, beta_steps=loss.beta_steps,
                     delta=tuple(loss.delta))  # fmt: skip
    elif loss.name != "sac":
        raise ValueError(f"loss={loss.name!r}: the off-policy trainer runs 'sac' and 'residual_sac'")
    env, transforms = _env_and_transforms(cfg, aids_base)
    return RunSettings(
        env=env, transforms=transforms, loss=loss.name, hidden=tuple(cfg.model.hidden), lr=loss.lr, gamma=loss.gamma,
        tau=loss.tau, alpha_init=loss.alpha_init, fixed_alpha=loss.fixed_alpha, schedule=cfg.collector.schedule,
        warmup_steps=cfg.collector.warmup_steps, utd=cfg.collector.utd, replay_size=cfg.replay.size,
        batch_size=cfg.replay.batch_size, total_steps=cfg.total_steps, checkpoint_every=cfg.checkpoint_every,
        eval_every=cfg.eval_every, eval_max_ticks=cfg.eval_max_ticks, logger_backend=cfg.logger.backend,
        project=cfg.logger.project, log_every=cfg.logger.log_every, **extra,
    )  # fmt: skip
