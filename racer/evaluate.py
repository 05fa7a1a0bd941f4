"""``python -m racer.evaluate``: standing-start laps of a policy, with telemetry and plots (Hydra).

    python -m racer.evaluate                                  # the analytic teacher, defaults
    python -m racer.evaluate teacher.params=best.json race.laps=3
    python -m racer.evaluate policy=planner race.track=wheel-1      # a warm-up lap models the track first (cached)
    python -m racer.evaluate policy=checkpoint checkpoint=runs/bc/student.pt
    python -m racer.evaluate policy=run run=outputs/train/2026-12-13_16-00-00    # a sac / residual_sac run
    python -m racer.evaluate race.track=alpine-1 transforms.aids.upshift_rpm=8200 transforms.aids.downshift_rpm=4500

Prints each lap's time, top speed, damage and time off track, and writes
``summary.json``, ``telemetry.parquet``, ``speed.png``, ``line.png`` and
``corners.txt`` into Hydra's run folder (``hydra.run.dir``). See
``conf/evaluate.yaml`` for every option.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from racer.conf import EvaluateConfig, register, to_object
from racer.errors import exit_on_error
from racer.evaluation import attempt_race, run_laps
from racer.keys import ACTION
from racer.training.settings import env_config
from racer.transforms import AidsConfig

POLICIES = ("teacher", "planner", "checkpoint", "simple", "run")

register()


class SimplePolicy:
    """The scripted :class:`racer.envs.simple_driver.SimpleDriver`'s command expressed as a policy action,
    through the default aids."""

    aids = AidsConfig()
    stage = None

    def __init__(self) -> None:
        from racer.envs.simple_driver import SimpleDriver

        self.driver = SimpleDriver()

    def __call__(self, td):
        command = self.driver(td).get("command")
        return td.set(ACTION, torch.cat([command["steer"], command["accel"] - command["brake"]], dim=-1))


def make_policy(cfg: EvaluateConfig, echo=print):
    """The policy named by ``cfg.policy`` (each brings its ``aids`` and observation ``stage``; None: any)."""
    if cfg.policy == "planner":
        from racer.teacher.planner import Planner, PlannerParams
        from racer.teacher.practice import practise
        from racer.track import track_model

        params = PlannerParams.named(cfg.planner.params)
        model, warmup = track_model(cfg.race, cfg.env.port, cfg.planner.cache, cfg.planner.warmup_speed, cfg.planner.rebuild)
        if warmup is None:
            echo(f"track model: {model.name} ({model.length:.1f} m), cached")
        else:
            echo(f"track model: {model.name} ({model.length:.1f} m) from a warm-up lap of {warmup.ticks} ticks: "
                 f"{warmup.drive_s:.1f} s driving, {warmup.fit_s:.2f} s fitting; saved to {warmup.path}")  # fmt: skip
        planner = Planner(model, params)
        planner.warmup = None if warmup is None else {"ticks": warmup.ticks, "drive_s": warmup.drive_s,
                                                      "fit_s": warmup.fit_s, "model": str(warmup.path)}  # fmt: skip
        echo(f"planned lap (flying, on the model): {planner.planned_lap_time():.2f} s")
        if cfg.planner.practice:
            done = practise(planner, cfg.race, cfg.env.port, cfg.planner.practice)
            planner.practice = done.summary()
            laps = ", ".join(f"{r.first_lap:.3f} s" if r.first_lap else r.outcome for r in done.laps)
            echo(f"practice: {len(done.laps)} lap(s) in {done.wall_s:.1f} s ({laps}); spots {[len(x) for x in done.spots]}")
        return planner
    if cfg.policy == "teacher":
        from racer.teacher import Teacher, TeacherParams

        return Teacher(TeacherParams.load(cfg.teacher.params) if cfg.teacher.params else TeacherParams())
    if cfg.policy == "checkpoint":
        if not cfg.checkpoint:
            raise ValueError("policy=checkpoint needs checkpoint=PATH (a student checkpoint, see racer.models.Student)")
        from racer.models import Student, StudentPolicy

        return StudentPolicy(Student.load(cfg.checkpoint))
    if cfg.policy == "simple":
        return SimplePolicy()
    if cfg.policy == "run":
        if not cfg.run:
            raise ValueError("policy=run needs run=DIR (the folder of a racer.train sac or residual_sac run)")
        from racer.training.run_policy import RunPolicy

        return RunPolicy(cfg.run, cfg.run_weights)
    raise ValueError(f"policy={cfg.policy!r}: choose one of {POLICIES}")


def _planner_notes(policy) -> dict | None:
    """The planner's warm-up and practice (reported apart from the scored lap) and its planned lap time, for the
    summary."""
    if not hasattr(policy, "planned_lap_time"):
        return None
    return {"warmup": policy.warmup, "practice": policy.practice, "planned_lap_time": policy.planned_lap_time(),
            "track_model": policy.model.name}


@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
@exit_on_error
def main(dcfg: DictConfig) -> dict:
    cfg: EvaluateConfig = to_object(dcfg)
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    torch.set_num_threads(cfg.threads)
    policy = make_policy(cfg)
    # one AidsConfig: the policy's own (the teacher's tuned knobs, the aids a student or run was
    # trained through, or the defaults), then the command line's transforms.aids.* on top
    transforms = cfg.transforms.resolve(policy.aids)
    if policy.stage is not None:
        transforms = replace(transforms, stage=policy.stage, preview=list(getattr(policy, "preview", [])),
                             lap_clock=getattr(policy, "lap_clock", True))  # the observation it learnt from
    from racer.track import TrackModel, track_model

    track = policy.model if isinstance(getattr(policy, "model", None), TrackModel) else None  # the planner's
    if transforms.preview and track is None:  # the policy reads the track's model ahead
        track, _ = track_model(cfg.race, cfg.env.port, cfg.planner.cache, cfg.planner.warmup_speed, cfg.planner.rebuild)
    env = env_config(cfg.env, attempt_race(cfg.race))
    label = {"checkpoint": f"checkpoint {cfg.checkpoint}", "run": f"run {cfg.run}"}.get(cfg.policy, cfg.policy)
    summary = run_laps(
        policy, env, transforms, out_dir, laps=cfg.race.laps, telemetry_format=cfg.telemetry.format,
        plots=cfg.telemetry.plots, reference=Path(cfg.reference) if cfg.reference else None, label=label,
        track=track, extra=_planner_notes(policy),
    )  # fmt: skip
    for lap in summary["laps"]:
        print(f"lap {lap['lap']}: {lap['time']:.3f} s, top speed {lap['top_speed']:.1f} km/h, "
              f"damage {lap['damage']:.0f}, off track {lap['off_track_time']:.2f} s")  # fmt: skip
    print(f"{summary['outcome']} ({summary['ticks']} ticks, {summary['distance']:.0f} m of a "
          f"{summary['track_length']:.1f} m lap, {summary['stale_ticks']} stale); files in {out_dir}")  # fmt: skip
    return summary


if __name__ == "__main__":
    main()
