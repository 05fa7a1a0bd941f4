"""``python -m racer.explain``: attributions of a trained policy over one recorded lap (Hydra).

    python -m racer.explain policy=checkpoint checkpoint=runs/bc/student.pt
    python -m racer.explain policy=run run=outputs/train/2026-12-14_12-00-00 method=saliency component=1
    python -m racer.explain policy=run run=RUN frame=1200          # the bars of the frame nearest 1,200 m

Drives one standing-start attempt at a lap (synchronous, the policy's own
aids and observation, as racer.evaluate does), then attributes action
``component`` (0: steer, 1: accel-brake) to every input at every tick
(:func:`racer.explain.attribute`). Writes into Hydra's run folder:

    attributions.csv   per tick: distFromStart (m), the action, one column per input (Table 1's names)
    deviance.csv       per tick: distFromStart, the reference beam angle (deg), the weighted beam deviance (deg)
    beams.png          the range finders' weights along the lap beside the track map (racer.explain.plots)
    frame.png          the chosen frame's attribution per input (``frame``: m along the lap; None: the tick
                       of the largest |action|)
    deviance.png       the deviance's distribution
    summary.json       policy, method, component, ticks, the deviance's median and quartiles, the outcome

A camera policy (a ``+exp=ppo_steer_camera`` run, a ``+exp=dagger_camera`` student) is explained on its frames
instead, by Grad-CAM on its CNN's last convolution (:mod:`racer.explain.camera`; ``method`` is not used):

    gradcam.csv        per tick: distFromStart, the action, the track's column (px), the weighted spatial deviance
                       (px) and the heatmap's column weights
    gradcam.png        ``strip`` frames evenly along the recorded attempt over their heatmaps (red), the track's
                       column marked (green)
    deviance.png, summary.json   as above, in pixels; summary.json's ``reliance``: how far the action moves with
                       each tick's frames, or its observation, taken from another tick
                       (:func:`racer.explain.camera.input_reliance`)

The track map needs the track's model (``planner.cache``, else a warm-up lap
builds it). The schema is :class:`ExplainConfig`.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

import hydra
import numpy as np
import torch
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from racer.atomic import write_text
from racer.conf import EvaluateConfig, register, to_object
from racer.errors import exit_on_error, run

NETWORK_POLICIES = ("checkpoint", "run")


@dataclass
class ExplainConfig(EvaluateConfig):
    """racer.evaluate's policy, race and env settings (``policy=checkpoint|run``), and:

    Attributes:
        method: integrated_gradients | saliency.
        component: the action's value to explain (0: steer, 1: accel-brake; a steering-only PPO run has 0).
        frame: m along the lap of the frame whose bars are drawn (None: the tick of the largest |action|).
        n_steps: integrated gradients' steps from the baseline (zeros) to the input.
        max_ticks: the recorded attempt's tick limit.
        strip: frames in a camera policy's ``gradcam.png``.
    """

    policy: str = "checkpoint"
    method: str = "integrated_gradients"
    component: int = 0
    frame: Optional[float] = None
    n_steps: int = 32
    max_ticks: int = 12_000
    strip: int = 8


register()
ConfigStore.instance().store(name="explain_schema", node=ExplainConfig)


def record_lap(policy, cfg: ExplainConfig):
    """One attempt at a lap of ``policy``: (LapResult, observations ``(T, obs_dim)``, actions ``(T, A)``,
    distFromStart ``(T,)``, the raw range finders ``(T, 19)``, the track model or None, and for a camera policy
    its images ``(T, C, H, W)`` and the SCR ``angle`` ``(T,)``, rad (else None, None))."""
    from racer.evaluate import policy_inputs
    from racer.evaluation import attempt_race
    from racer.explain.camera import policy_frames
    from racer.laps import drive, env_steps
    from racer.keys import ACTION, OBSERVATION, SCR
    from racer.warmup import track_model
    from racer.training.config import env_config
    from racer.task import make_env

    transforms = cfg.transforms.resolve(policy.aids)
    transforms = replace(transforms.with_observation(policy.observation), steer_noise=0.0)
    env_cfg, transforms = policy_inputs(policy, replace(cfg.env, timeout_us=0), transforms)
    camera = getattr(policy, "camera", None)
    model, _ = track_model(cfg.race, cfg.env.port, cfg.planner.cache, cfg.planner.warmup_speed, cfg.planner.rebuild)
    env = make_env(env_config(env_cfg, attempt_race(replace(cfg.race, laps=1))), transforms, track=model)
    obs, act, s, beams, images, angles = [], [], [], [], [], []

    def on_tick(step) -> None:  # the state each action was chosen in: the step's root
        td = step.data
        obs.append(td.get(OBSERVATION).clone())
        act.append(td.get(ACTION).clone())
        beams.append(td.get((SCR, "track")).numpy().astype(np.float64).reshape(-1))
        s.append(float(td.get((SCR, "distFromStart")).reshape(-1)[0]))
        if camera is not None:
            images.append(policy_frames(policy, td))
            angles.append(float(td.get((SCR, "angle")).reshape(-1)[0]))

    try:
        result = drive(env_steps(env, policy), laps=1, max_ticks=cfg.max_ticks, on_tick=on_tick)
    finally:
        env.close()
    frames = (torch.stack(images), np.asarray(angles)) if camera is not None else (None, None)
    return result, torch.stack(obs), torch.stack(act), np.asarray(s), np.stack(beams), model, *frames


def _csv(header: list[str], rows) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue()


@hydra.main(config_path="../../conf", config_name="explain", version_base="1.3")
@exit_on_error
def main(dcfg: DictConfig) -> dict:
    from racer.evaluate import make_policy
    from racer.explain import METHODS, action_function, attribute, beam_weights, reference_angles, weighted_deviance
    from racer.explain.plots import beam_map, deviance_plot, frame_bars

    cfg: ExplainConfig = to_object(dcfg)
    out = Path(HydraConfig.get().runtime.output_dir)
    if cfg.policy not in NETWORK_POLICIES:
        raise ValueError(f"policy={cfg.policy!r}: attributions need a network; choose one of {NETWORK_POLICIES} "
                         "(checkpoint=PATH a student, run=DIR a racer.train sac, residual_sac or ppo run)")  # fmt: skip
    if cfg.method not in METHODS:
        raise ValueError(f"method={cfg.method!r}: choose one of {METHODS}")
    torch.set_num_threads(cfg.threads)
    policy = make_policy(cfg)
    result, obs, act, s, beams, model, images, angles = record_lap(policy, cfg)
    if images is not None:
        return explain_frames(policy, cfg, out, result, s, obs, images, angles)
    f = action_function(policy)
    _check_component(f, obs[:1], cfg.component)
    print(f"recorded {len(obs)} ticks ({result.outcome}); attributing action {cfg.component} by {cfg.method}")
    attr = attribute(f, obs, cfg.component, cfg.method, n_steps=cfg.n_steps).numpy()
    names = policy.observation.names()
    action = f(obs).detach()[:, cfg.component].numpy()
    write_text(out / "attributions.csv", _csv(["tick", "distFromStart", "action", *names],
               ([i, s[i], action[i], *attr[i]] for i in range(len(attr)))))  # fmt: skip
    ref = reference_angles(beams)
    dev = weighted_deviance(beam_weights(attr), ref)
    write_text(out / "deviance.csv", _csv(["tick", "distFromStart", "reference_angle", "deviance"],
               ([i, s[i], ref[i], dev[i]] for i in range(len(dev)))))  # fmt: skip
    label = _label(cfg)
    beam_map(s, beam_weights(attr), dev, out / "beams.png", model, f"{cfg.method}, action {cfg.component}: {label}")
    tick = int(np.argmin(np.abs(s - cfg.frame))) if cfg.frame is not None else int(np.argmax(np.abs(action)))
    frame_bars(names, attr[tick], out / "frame.png", f"tick {tick} at {s[tick]:.0f} m, action {action[tick]:+.3f}")
    deviance_plot(dev, out / "deviance.png", f"{label}: weighted beam deviance over {np.isfinite(dev).sum()} frames")
    stats = _deviance_stats(dev)
    summary = {"policy": label, "method": cfg.method, "component": cfg.component, "ticks": len(obs),
               "outcome": result.outcome, "lap_time": result.first_lap, "frame": {"tick": tick, "distFromStart": s[tick]},
               "deviance": stats}  # fmt: skip
    write_text(out / "summary.json", json.dumps(summary, indent=2))
    print(f"deviance median {stats['median']} deg over {stats['frames']} frames; files in {out}")
    return summary


def _label(cfg: ExplainConfig) -> str:
    """The policy as the summary and the plots name it."""
    return {"checkpoint": f"checkpoint {cfg.checkpoint}", "run": f"run {cfg.run}"}[cfg.policy]


def _check_component(f, sample: torch.Tensor, component: int, *context: torch.Tensor) -> None:
    """ValueError naming a ``component`` that ``f``'s action (on one ``sample`` and its ``context``) does not
    have."""
    width = f(sample, *context).shape[-1]
    if not 0 <= component < width:
        raise ValueError(f"component={component}: the policy's network acts {width} value(s); give 0 .. {width - 1}")


def _deviance_stats(dev: np.ndarray) -> dict:
    """The quartiles of the finite deviances and their count (None quartiles without any)."""
    finite = dev[np.isfinite(dev)]
    q = np.percentile(finite, [25, 50, 75]).tolist() if len(finite) else [None] * 3
    return {"q25": q[0], "median": q[1], "q75": q[2], "frames": int(len(finite))}


def explain_frames(policy, cfg: ExplainConfig, out: Path, result, s: np.ndarray, obs: torch.Tensor,
                   images: torch.Tensor, angles: np.ndarray) -> dict:  # fmt: skip
    """A camera policy's Grad-CAM over its recorded frames (the module docstring's files)."""
    from racer.envs.torcs.camera import VIEWS
    from racer.explain.camera import actions, column_weights, grad_cam, image_function, input_reliance
    from racer.explain.camera import spatial_deviance, track_column, write_strip
    from racer.explain.plots import deviance_plot

    f, layer, rgb = image_function(policy)
    _check_component(f, images[:1], cfg.component, obs[:1])
    print(f"recorded {len(images)} frames ({result.outcome}); Grad-CAM of action {cfg.component}")
    maps = grad_cam(f, layer, images, cfg.component, context=obs)
    acted = actions(f, images, obs, cfg.component)
    action = acted.numpy()
    h, w = images.shape[-2:]
    ref = track_column(angles, w, h, VIEWS[policy.camera.view].fovy)
    weights = column_weights(maps)
    dev = spatial_deviance(weights, ref)
    write_text(out / "gradcam.csv", _csv(["tick", "distFromStart", "action", "track_column", "deviance",
                                          *(f"w{j}" for j in range(w))],
                                         ([i, s[i], action[i], ref[i], dev[i], *weights[i]] for i in range(len(dev)))))  # fmt: skip
    picks = np.linspace(0, len(images) - 1, min(cfg.strip, len(images))).round().astype(int)
    last = images[picks][:, rgb]  # the newest RGB frame of each tick
    write_strip(out / "gradcam.png", last, maps[picks], ref[picks])
    label = _label(cfg)
    deviance_plot(dev, out / "deviance.png", f"{label}: weighted spatial deviance (px) over {np.isfinite(dev).sum()} frames")
    stats = _deviance_stats(dev)
    reliance = input_reliance(f, images, obs, cfg.component, base=acted)
    summary = {"policy": label, "method": "grad_cam", "component": cfg.component, "ticks": len(images),
               "outcome": result.outcome, "lap_time": result.first_lap, "strip_ticks": picks.tolist(),
               "deviance": {**stats, "unit": "px"}, "reliance": reliance}  # fmt: skip
    write_text(out / "summary.json", json.dumps(summary, indent=2))
    print(f"action {cfg.component} moves {reliance['frames']:.3f} with other ticks' frames, {reliance['vector']:.3f} "
          f"with other ticks' observations (its spread {reliance['spread']:.3f})")
    print(f"weighted spatial deviance median {stats['median']} px over {stats['frames']} frames; files in {out}")
    return summary


if __name__ == "__main__":
    run(main)
