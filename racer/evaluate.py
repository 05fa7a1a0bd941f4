"""``python -m racer.evaluate``: standing-start laps of a policy, with telemetry and plots (Hydra).

    python -m racer.evaluate                                  # the analytic teacher, defaults
    python -m racer.evaluate teacher.params=best.json laps=3
    python -m racer.evaluate policy=checkpoint checkpoint=runs/bc/student.pt
    python -m racer.evaluate policy=run run=outputs/train/2026-12-13_16-00-00    # a sac / residual_sac run
    python -m racer.evaluate race.track=g-track-1 +aids.upshift_rpm=8200 +aids.downshift_rpm=4500

Prints each lap's time, top speed, damage and time off track, and writes
``summary.json``, ``telemetry.parquet``, ``speed.png``, ``line.png`` and
``corners.txt`` into Hydra's run folder (``hydra.run.dir``). See
``conf/evaluate.yaml`` for every option.
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from racer.envs import Opponent, RaceConfig, TorcsEnvConfig
from racer.evaluation import run_laps
from racer.transforms import AidsConfig, TransformsConfig

POLICIES = ("teacher", "checkpoint", "simple", "run")


def teacher_params(cfg: DictConfig):
    from racer.teacher import TeacherParams

    return TeacherParams.load(cfg.teacher.params) if cfg.teacher.params else TeacherParams()


def make_policy(cfg: DictConfig):
    """The policy named by ``cfg.policy``, with a message naming the fix for a bad choice."""
    if cfg.policy == "teacher":
        from racer.teacher import Teacher

        return Teacher(teacher_params(cfg))
    if cfg.policy == "checkpoint":
        if not cfg.checkpoint:
            raise ValueError("policy=checkpoint needs checkpoint=PATH (a student checkpoint, see racer.models.Student)")
        from racer.models import Student, StudentPolicy

        return StudentPolicy(Student.load(cfg.checkpoint))
    if cfg.policy == "simple":
        from racer.envs.simple_driver import SimpleDriver
        from racer.transforms.aids import ACTION

        driver = SimpleDriver()

        def simple(td):  # the scripted driver's command, expressed as a policy action
            td = driver(td)
            command = td.get("command")
            return td.set(ACTION, torch.cat([command["steer"], command["accel"] - command["brake"]], dim=-1))

        return simple
    if cfg.policy == "run":
        if not cfg.run:
            raise ValueError("policy=run needs run=DIR (the folder of a racer.train sac or residual_sac run)")
        from racer.training.run_policy import RunPolicy

        return RunPolicy(cfg.run, cfg.run_weights)
    raise ValueError(f"policy={cfg.policy!r}: choose one of {POLICIES}")


def configs(cfg: DictConfig, policy) -> tuple[TorcsEnvConfig, TransformsConfig]:
    """The race and the transform stack for ``policy`` (:func:`make_policy`'s), which brings its own aids."""
    race = OmegaConf.to_container(cfg.race, resolve=True)
    race["opponents"] = tuple(Opponent(**o) for o in race.get("opponents", []))
    env = TorcsEnvConfig(
        race=RaceConfig(laps=cfg.laps + 1, races=1, **race), port=cfg.env.port, timeout_us=cfg.env.timeout_us
    )
    # one AidsConfig: the defaults, then the teacher's tuned knobs (shift points, traction,
    # ABS, launch) when a teacher runs, or the aids a student was trained through, then
    # the command line's aids.* overrides; a trained run also brings its observation stage
    stage = cfg.stage
    if cfg.policy == "run":
        base, stage = policy.settings.transforms.aids, policy.settings.transforms.stage
    elif cfg.policy == "teacher":
        base = policy.params.aids()
    elif cfg.policy == "checkpoint":
        base = AidsConfig.from_dict(policy.model.aids)  # the aids the student was trained through
    else:
        base = AidsConfig()
    aids = base.with_overrides(**OmegaConf.to_container(cfg.aids, resolve=True))
    return env, TransformsConfig(aids=aids, stage=stage)


@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    torch.set_num_threads(cfg.threads)
    policy = make_policy(cfg)
    env_config, transforms = configs(cfg, policy)
    label = {"checkpoint": f"checkpoint {cfg.checkpoint}", "run": f"run {cfg.run}"}.get(cfg.policy, cfg.policy)
    summary = run_laps(
        policy, env_config, transforms, out_dir, laps=cfg.laps, max_ticks=cfg.max_ticks,
        telemetry_format=cfg.telemetry.format, plots=cfg.telemetry.plots,
        reference=Path(cfg.reference) if cfg.reference else None, label=label,
    )  # fmt: skip
    for lap in summary["laps"]:
        print(f"lap {lap['lap']}: {lap['time']:.3f} s, top speed {lap['top_speed']:.1f} km/h, "
              f"damage {lap['damage']:.0f}, off track {lap['off_track_time']:.2f} s")  # fmt: skip
    print(f"{summary['outcome']} ({summary['ticks']} ticks, {summary['stale_ticks']} stale); files in {out_dir}")
    return summary


if __name__ == "__main__":
    main()
