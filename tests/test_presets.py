"""Every preset of conf/exp composes and resolves into a run's settings (no TORCS)."""

from dataclasses import replace
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from racer.conf import register, to_object
from racer.models import Student
from racer.transforms.observation import ObservationLayout
from racer.teacher.planner import PlannerParams
from racer.training.base import base_key, build_config
from racer.training.config import BASE_PREVIEW
from racer.training.resolve import CONF, compose_settings, resolve

PRESETS = sorted(p.stem for p in (CONF / "exp").glob("*.yaml"))


settings = compose_settings


@pytest.fixture
def base(tmp_path):
    """A stage-1 student and a demonstration dataset beside it, as a distillation run leaves them."""
    path = tmp_path / "student.pt"
    Student().save(path)
    TensorDict(observation=torch.rand(8, 32), batch_size=[8]).memmap_(tmp_path / "dataset")
    return path


@pytest.mark.parametrize("preset", PRESETS)
def test_every_preset_resolves(preset, base):
    s = settings(f"+exp={preset}", *([f"base={base}"] if preset.startswith("residual_sac") else []))
    assert preset.startswith(s.loss.name)
    traffic = preset.endswith("_traffic")
    assert bool(s.env.race.opponents) == traffic and (s.select_races == 3) == traffic
    assert s.transforms.stage == (2 if traffic else 1)


def test_the_traffic_presets_train_as_the_readme_reports(base):
    fine_tune = settings("+exp=residual_sac_traffic", f"base={base}")
    assert (fine_tune.total_steps, fine_tune.env.race.laps, fine_tune.env.termination.max_ticks) == (40000, 3, 8000)
    assert fine_tune.env.reward_weights.damage == 4.0 and fine_tune.env.reward_weights.overtake == 1.0
    assert fine_tune.transforms.start_noise == 0.3 and fine_tune.env.timeout_us == 0
    assert fine_tune.loss.beta_steps == fine_tune.total_steps  # the anchor fades to 0 over the run
    distil = settings("+exp=dagger_traffic")
    assert (distil.env.race.laps, distil.loss.iterations, distil.loss.keep) == (2, 12, "best")
    assert distil.traffic.alongside_pull  # the cautious traffic rules
    assert distil.practice_slide == 20.0 and distil.loss.traffic_weight == 10.0  # the run of 2026-12-20


def test_the_main_job_builds_its_base_from_the_shipped_planner_with_a_preview():
    """+exp=residual_sac without base=: the distillation of conf/planner/tuned.json, warm-up and practice included,
    into a student reading the track preview; a run preview that differs is refused by name."""
    register()
    with initialize_config_dir(str(CONF), version_base=None):
        cfg = to_object(compose("train", overrides=["+exp=residual_sac"]))
        other = to_object(compose("train", overrides=["+exp=residual_sac", "transforms.preview=[20,40]"]))
    build = resolve(build_config(cfg))
    assert build.loss.name == "dagger" and build.expert == "planner" and build.practice == 8
    assert build.teacher_params == Path("conf/planner/tuned.json")
    assert build.transforms.aids == PlannerParams.named(None).aids()  # the planner's aids
    assert list(build.transforms.observation.preview) == BASE_PREVIEW and build.transforms.lap_clock
    assert build.env.race.track == "corkscrew"
    assert base_key(cfg) != base_key(replace(cfg, practice=4))  # the expert's practice shapes the base
    blind = replace(cfg, transforms=replace(cfg.transforms, lap_clock=False))
    assert not build_config(blind).transforms.lap_clock  # the run's own lap_clock=false holds on one track
    assert not build_config(replace(cfg, tracks=["corkscrew", "wheel-1"])).transforms.lap_clock  # off over several
    with pytest.raises(ValueError, match=r"transforms.preview=\[20.0, 40.0\]: the automatic base reads base_build"):
        build_config(other)


def test_an_unknown_kept_stage_is_refused_by_name():
    with pytest.raises(Exception, match="loss.keep='worst': choose one of"):
        settings("+exp=dagger", "loss.keep=worst")


def test_a_negative_practice_slide_is_refused_before_any_driving():
    with pytest.raises(ValueError, match="practice_slide=-5.0: give the slip angle"):
        settings("+exp=dagger", "expert=planner", "practice_slide=-5")
    assert settings("+exp=dagger", "expert=planner", "practice_slide=20").practice_slide == 20.0


def test_pass_decisions_are_refused_where_no_planner_passes_anyone():
    assert settings("+exp=dagger_traffic", "loss.pass_weight=1").loss.pass_weight == 1.0
    with pytest.raises(ValueError, match="loss.pass_weight=1.0 .* expert=planner \\(now teacher\\)"):
        settings("+exp=dagger_traffic", "loss.pass_weight=1", "expert=teacher")
    with pytest.raises(ValueError, match="loss.pass_weight=1.0 .* transforms.stage=2 \\(now 1\\)"):
        settings("+exp=dagger", "expert=planner", "loss.pass_weight=1")


def test_the_fine_tune_reads_its_bases_opponent_motion(base, tmp_path):
    from racer.training.builders import load_base

    moving = tmp_path / "moving.pt"
    Student(ObservationLayout(stage=2, opponent_encoding="log", opponent_motion=True)).save(moving)
    s = settings("+exp=residual_sac_traffic", f"base={moving}", "loss.demo=null")
    assert s.transforms.opponent_motion and s.transforms.opponent_encoding == "log" and s.transforms.observation.size == 104
    assert settings("+exp=dagger_traffic", "transforms.opponent_motion=true").transforms.observation.size == 104 + 5
    with pytest.raises(ValueError, match="base=.*moving.pt reads stage 2, the run's transforms.stage=1"):
        settings("+exp=residual_sac", f"base={moving}", "loss.demo=null")  # refused before any driving
    assert load_base(base, 2, "log").observation == ObservationLayout(stage=2, opponent_encoding="log")  # widened
    with pytest.raises(Exception, match="the base .* does not read the opponents' motion"):
        settings("+exp=residual_sac_traffic", f"base={base}", "transforms.opponent_motion=true")


def test_an_action_repeat_is_ppos_and_its_evaluations_hold_the_commands_tick_by_tick():
    from racer.transforms import build_transforms
    from racer.transforms.hold_command import HoldCommand

    s = settings("+exp=ppo_steer_camera")  # the preset holds each command for 4 ticks
    assert s.env.action_repeat == 4 and s.transforms.hold_ticks == 1  # training: the env holds them
    stack = build_transforms(replace(s.transforms, hold_ticks=s.env.action_repeat))
    assert isinstance(stack[0], HoldCommand) and stack[0].ticks == 4  # evaluation: next to the env
    with pytest.raises(ValueError, match="env.action_repeat=4 holds each of ppo's commands for 4 ticks; sac acts"):
        settings("+exp=sac", "env.action_repeat=4")
    with pytest.raises(ValueError, match="env.action_repeat=2 with transforms.image_frames=3"):
        settings("+exp=ppo_steer_camera", "env.action_repeat=2", "transforms.image_frames=3")
    with pytest.raises(ValueError, match="transforms.hold_ticks=0"):
        replace(s.transforms, hold_ticks=0)


def test_a_lead_in_is_ppos_and_its_evaluations_start_at_the_grid():
    s = settings("+exp=ppo_steer_camera", "env.lead_in=[0,2000]", "env.lead_in_speed=50")
    assert list(s.env.lead_in) == [0.0, 2000.0] and s.env.lead_in_speed == 50.0
    with pytest.raises(ValueError, match=r"env.lead_in=\[0.0, 2000.0\] starts ppo's .* sac evaluates on its training"):
        settings("+exp=sac", "env.lead_in=[0,2000]")
