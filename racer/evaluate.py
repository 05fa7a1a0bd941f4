"""``python -m racer.evaluate``: standing-start laps of a policy, with telemetry and plots (Hydra).

    python -m racer.evaluate                                  # the analytic teacher, defaults
    python -m racer.evaluate teacher.params=best.json race.laps=3
    python -m racer.evaluate policy=planner race.track=wheel-1      # a warm-up lap models the track first (cached)
    python -m racer.evaluate policy=checkpoint checkpoint=runs/bc/student.pt
    python -m racer.evaluate policy=run run=outputs/train/2026-12-13_16-00-00    # a sac / residual_sac run
    python -m racer.evaluate race.track=alpine-1 transforms.aids.upshift_rpm=8200 transforms.aids.downshift_rpm=4500

    python -m racer.evaluate +race=inferno5 policy=checkpoint checkpoint=student.pt     # 10 races, starting last
    python -m racer.evaluate +race=inferno5 env.random_grid=true races=20 policy=planner
    python -m racer.evaluate policy=checkpoint checkpoint=a.pt 'rivals=[b.pt]' races=10  # head to head
    python -m racer.evaluate +race=inferno5 policy=checkpoint checkpoint=student.pt telemetry.expert=planner \
        traffic=cautious races=1     # every tick of the race, with the teacher's action beside the student's
    python -m racer.evaluate policy=planner env.attach=10.0.0.5:3001   # on a server racer did not start (a league's)

A time trial prints each lap's time, top speed, damage and time off track, and
writes ``summary.json``, ``telemetry.parquet``, ``speed.png``, ``line.png`` and
``corners.txt`` into Hydra's run folder (``hydra.run.dir``). Races (a race
with opponents, several racer cars, or ``races=N``) print the per-race table
and write ``races.csv``, ``standings.csv``, ``races.json`` and
``positions.png`` (:mod:`racer.evaluation.races`), and with ``telemetry.races=true`` or
``telemetry.expert=planner|teacher`` a ``telemetry/race_NN.parquet`` per race. See ``conf/evaluate.yaml``
for every option.

``env.attach=HOST:PORT`` drives the scored laps on an SCR server that someone else started (its track, car
and reply timeout are its own; ``race.track`` names the track for the track model, whose length stands in for
the length such a server does not report, unless ``env.track_length=M`` gives it). The planner's warm-up and
practice still run on racer's own TORCS, on ``env.port``.
"""

from __future__ import annotations

import copy
from dataclasses import replace
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from racer.conf import EvaluateConfig, register, to_object
from racer.errors import exit_on_error, run
from racer.evaluation import CarResult, attempt_race, results_table, run_laps, run_races
from racer.keys import ACTION
from racer.training.config import env_config
from racer.transforms import AidsConfig

POLICIES = ("teacher", "planner", "checkpoint", "simple", "run")

register()


class SimplePolicy:
    """The scripted :class:`racer.envs.simple_driver.SimpleDriver`'s command expressed as a policy action,
    through the default aids."""

    aids = AidsConfig()
    observation = None  # reads raw fields only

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
        from racer.teacher.practice import practise, practise_commands
        from racer.warmup import track_and_car

        params = PlannerParams.named(cfg.planner.params)
        model, car, warmup = track_and_car(cfg.race, cfg.env.port, cfg.planner.cache, cfg.planner.warmup_speed,
                                           cfg.planner.rebuild)  # fmt: skip
        if warmup is None:
            echo(f"track model: {model.name} ({model.length:.1f} m), cached")
        else:
            echo(f"track model: {model.name} ({model.length:.1f} m) from a warm-up lap of {warmup.ticks} ticks: "
                 f"{warmup.drive_s:.1f} s driving, {warmup.fit_s:.2f} s fitting; saved to {warmup.path}")  # fmt: skip
        echo(f"car model: {car.car}, {car.top_gear} gears, rev limit {car.rev_limit:.0f} rpm, {car.driven} wheels driven")
        planner = Planner(model, car, params, cfg.traffic, cfg.transforms.command_set)
        planner.warmup = None if warmup is None else {"ticks": warmup.ticks, "drive_s": warmup.drive_s,
                                                      "fit_s": warmup.fit_s, "model": str(warmup.path)}  # fmt: skip
        echo(f"planned lap (flying, on the model): {planner.planned_lap_time():.2f} s")
        if cfg.planner.practice:
            done = practise(planner, cfg.race, cfg.env.port, cfg.planner.practice, max_slide=cfg.planner.practice_slide)
            planner.practice = done.summary()
            echo(f"practice: {len(done.laps)} lap(s) in {done.wall_s:.1f} s ({done.lap_list()}); spots "
                 f"{[len(x) for x in done.spots]}")  # fmt: skip
            if cfg.transforms.commands:  # each commanded line is practised as the racing line was
                bands = practise_commands(planner, cfg.race, cfg.env.port, cfg.planner.practice,
                                          cfg.planner.practice_slide, echo)  # fmt: skip
                planner.practice["commands"] = {c: p.summary() for c, p in bands.items()}
        return planner
    if cfg.policy == "teacher":
        from racer.teacher import Teacher, TeacherParams

        return Teacher(TeacherParams.load(cfg.teacher.params) if cfg.teacher.params else TeacherParams())
    if cfg.policy == "checkpoint":
        if not cfg.checkpoint:
            raise ValueError("policy=checkpoint needs checkpoint=PATH (a student checkpoint, see "
                             "racer.models.Student, or a SMILe mixture, racer.models.Mixture)")
        from racer.models import load_policy

        return load_policy(cfg.checkpoint)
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


def rival_policy(spec: str, run_weights: str = "last"):
    """A rival's policy: a student checkpoint (a file) or a racer.train run folder."""
    path = Path(spec)
    if path.is_dir():
        from racer.training.run_policy import RunPolicy

        return RunPolicy(path, run_weights)
    if path.is_file():
        from racer.models import load_policy

        return load_policy(path)
    raise FileNotFoundError(f"rivals: {spec!r} is neither a student checkpoint nor a racer.train run folder")


def race_field(cfg: EvaluateConfig, policy, label: str, transforms):
    """The policies (one per racer car), their labels and the transforms of a race: one observation for all (the
    first stage-2 reader's, else the first network's; a stage-1 student is widened to stage 2 when another reads
    stage 2: racer.models.expand) and each car's own aids."""
    if cfg.rivals:
        policies = [policy] + [rival_policy(r, cfg.run_weights) for r in cfg.rivals]
        labels = [label] + list(cfg.rivals)
    else:
        policies = [policy] + [copy.deepcopy(policy) for _ in range(1, cfg.race.racers)]  # each its own traffic view
        labels = [label] + [f"{label} (car {i + 1})" for i in range(1, cfg.race.racers)]
    return shared_layout(policies, labels, transforms, cfg.transforms)


def shared_layout(policies: list, labels: list[str], transforms, settings):
    """``policies`` (one per racer car, labelled ``labels``) ready to share one race, with its transforms: one
    observation for all (the first stage-2 reader's, else the first network's; a stage-1 student is widened to
    stage 2 when another reads stage 2) and each car's own aids. ``transforms`` holds the first car's aids;
    ``settings`` (the ``transforms`` node) resolves another car's from its own aids when they differ, with the
    same ``transforms.aids.*`` overrides on top."""
    from racer.models import StudentPolicy

    policies = list(policies)
    policy = policies[0]
    own = [p.observation for p in policies if p.observation is not None]
    layout = max(own, key=lambda o: o.stage) if own else transforms.observation  # the first of the highest stage
    for i, p in enumerate(policies):
        if getattr(p, "action_repeat", 1) > 1:
            raise ValueError(f"{labels[i]} was trained with env.action_repeat={p.action_repeat}; a race steps its cars "
                             "tick by tick together and holds no car's commands: evaluate it in a time trial (no race.opponents, race.racers, rivals or races)")  # fmt: skip
        if p.observation is not None and p.observation.stage < layout.stage:
            if not isinstance(p, StudentPolicy) or layout.opponent_motion:
                raise ValueError(f"{labels[i]} reads stage 1 and another car stage 2; only a student checkpoint is "
                                 "widened to stage 2 (racer.models.expand), and not to one with the opponents' motion "
                                 "(transforms.opponent_motion)")  # fmt: skip
            policies[i] = p = StudentPolicy(p.model.to_stage2(layout.opponent_encoding))
        if p.observation is not None and p.observation != layout:
            raise ValueError(f"{labels[i]} reads the observation {p.observation.to_dict()}, another car "
                             f"{layout.to_dict()}: the cars of one race share the observation; race policies trained "
                             "with the same transforms.stage, preview, lap_clock, opponent_encoding, "
                             "opponent_motion and commands")  # fmt: skip
    transforms = transforms.with_observation(layout)
    if any(p.aids != policy.aids for p in policies):
        own = [transforms.aids] + [settings.resolve(p.aids).aids for p in policies[1:]]
        transforms = replace(transforms, aids=tuple(own))
    return policies, labels, transforms


def race_experts(cfg: EvaluateConfig, cars: int) -> list | None:
    """``telemetry.expert``'s policy for each of ``cars`` racer cars (built once, copied: each keeps its own
    view of the traffic), or None without one."""
    if cfg.telemetry.expert is None:
        return None
    expert = make_policy(replace(cfg, policy=cfg.telemetry.expert))
    return [expert] + [copy.deepcopy(expert) for _ in range(cars - 1)]


def _race(cfg: EvaluateConfig, policy, label: str, transforms, track, out_dir: Path) -> dict:
    policies, labels, transforms = race_field(cfg, policy, label, transforms)
    race = replace(cfg.race, racers=len(policies))
    telemetry = cfg.telemetry.format if cfg.telemetry.races or cfg.telemetry.expert else None
    summary = run_races(policies, labels, env_config(cfg.env, race), transforms, out_dir, races=cfg.races or 10,
                        seed=cfg.seed, track=track, telemetry=telemetry,
                        experts=race_experts(cfg, len(policies)))  # fmt: skip
    print(results_table([CarResult(**c) for c in summary["cars"]]))
    for name, t in summary["totals"].items():
        field_damage = "-" if t["field_mean_damage"] is None else f"{t['field_mean_damage']:.0f}"
        low, high = t["finish_rate_ci"]
        print(f"{name}: finished {t['finished']} of {t['races']} (95 % interval of the rate {low:.2f}-{high:.2f}), "
              f"mean position {t['mean_position']:.2f}, gained "
              f"{t['mean_gained']:+.2f}, positions {t['positions']}, laps led {t['laps_led']}, contacts "
              f"{t['contacts']}, damage {t['mean_damage']:.0f} (robots {field_damage})")  # fmt: skip
    for name, bands in summary.get("expert_gap", {}).items():
        cells = ", ".join(f"{band} {b['steer']:.3f} / {b['accel_brake']:.3f} ({b['ticks']} ticks)"
                          for band, b in bands.items() if b["ticks"])  # fmt: skip
        print(f"{name}: |action - {cfg.telemetry.expert}'s|, steer / accel-brake, by the nearest car's distance: {cells}")
    print(f"files in {out_dir}")
    return summary


def policy_inputs(policy, env, transforms):
    """``env`` (a TorcsEnvConfig) and ``transforms`` as ``policy`` trained: for a camera policy its ``env.camera``,
    and for a policy on ``"image"`` (a camera PPO run, :class:`racer.training.run_policy.RunPolicy`) its image
    stack (``transforms.image``, ``image_frames``, ``image_pool``; a camera student reads the frames themselves);
    for a run trained with ``env.action_repeat`` its commands held as long (``transforms.hold_ticks``; the env
    steps tick by tick). Other policies leave both as they are."""
    repeat = getattr(policy, "action_repeat", 1)
    if repeat > 1:
        transforms = replace(transforms, hold_ticks=repeat)
    camera = getattr(policy, "camera", None)
    if camera is None:
        return env, transforms
    frames = getattr(policy, "image_frames", None)
    if frames is not None:
        transforms = replace(transforms, image=True, image_frames=frames, image_pool=policy.image_pool)
    return replace(env, camera=camera), transforms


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
    if policy.observation is not None:
        transforms = transforms.with_observation(policy.observation)  # the observation it learnt from
    from racer.track import TrackModel
    from racer.warmup import track_model

    track = policy.model if isinstance(getattr(policy, "model", None), TrackModel) else None  # the planner's
    if transforms.preview and track is None:  # the policy reads the track's model ahead
        track, _ = track_model(cfg.race, cfg.env.port, cfg.planner.cache, cfg.planner.warmup_speed, cfg.planner.rebuild)
    label = {"checkpoint": f"checkpoint {cfg.checkpoint}", "run": f"run {cfg.run}"}.get(cfg.policy, cfg.policy)
    if cfg.racing:
        return _race(cfg, policy, label, transforms, track, out_dir)
    env = env_config(cfg.env, attempt_race(cfg.race))
    env, transforms = policy_inputs(policy, env, transforms)
    if env.attach and env.track_length is None:  # the server does not report it: the track model's
        model = track or track_model(cfg.race, cfg.env.port, cfg.planner.cache, cfg.planner.warmup_speed,
                                     cfg.planner.rebuild)[0]  # fmt: skip
        env = replace(env, track_length=model.length)
        print(f"env.attach={env.attach}: the track's length, {model.length:.1f} m, from the track model {model.name}")
    torch.manual_seed(cfg.seed)  # a schedule of commands and a mixture's draws repeat with the seed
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
    run(main)
