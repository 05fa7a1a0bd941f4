"""``python -m racer.league``: a league of racer's policies and built-in robots, with a rating per entrant (Hydra).

    python -m racer.league 'entrants=[planner, inferno:1, olethros:1]'                     # 20 races, all in each
    python -m racer.league 'entrants=[planner, student@runs/x/student.pt, inferno:1]' format=pairs races=10
    python -m racer.league 'entrants=[planner, inferno:1]' 'race.opponents=[{module: inferno, index: 2}]'
    python -m racer.league 'entrants=[...]' hydra.run.dir=outputs/league/mine        # again: goes on from its races

Each race prints its order; at the end the ratings table (Weng-Lin, openskill's Plackett-Luce: mu with its
95 % interval) is printed and written with the races into Hydra's run folder (:mod:`racer.evaluation.league`).
racer's cars of one race share the observation (:func:`racer.evaluate.shared_layout`), so its network entrants
must read the same one (the planner reads any); each car drives through its own policy's driving aids. See
``conf/league.yaml`` for every option.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from racer.conf import EvaluateConfig, LeagueConfig, register, to_object
from racer.errors import exit_on_error, run
from racer.evaluation.league import parse_entrants, ratings_markdown, run_league
from racer.training.config import env_config

register()


def entrant_policy(cfg: LeagueConfig, spec: str):
    """The policy of a racer entrant's ``spec``: a controller built as racer.evaluate builds it, else a student
    checkpoint or run folder."""
    from racer.evaluate import make_policy, rival_policy

    if spec in ("planner", "teacher", "simple"):
        return make_policy(EvaluateConfig(policy=spec, teacher=cfg.teacher, planner=cfg.planner,
                                          race=replace(cfg.race, opponents=()), env=cfg.env, traffic=cfg.traffic))  # fmt: skip
    return rival_policy(spec, cfg.run_weights)


@hydra.main(config_path="../conf", config_name="league", version_base="1.3")
@exit_on_error
def main(dcfg: DictConfig) -> dict:
    cfg: LeagueConfig = to_object(dcfg)
    from racer.evaluate import shared_layout
    from racer.warmup import track_model

    torch.set_num_threads(cfg.threads)
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    entrants = parse_entrants(cfg.entrants)
    racers = [e for e in entrants if e.robot is None]
    built = [entrant_policy(cfg, e.spec) for e in racers]
    built, labels, transforms = shared_layout(built, [e.label for e in racers], cfg.transforms.resolve(built[0].aids),
                                              cfg.transforms)
    track = next((p.model for p in built if hasattr(p, "planned_lap_time")), None)  # the planner's model
    if transforms.preview and track is None:  # a student reads the track's model ahead
        track, _ = track_model(cfg.race, cfg.env.port, cfg.planner.cache, cfg.planner.warmup_speed, cfg.planner.rebuild)
    env = env_config(cfg.env, cfg.race)
    summary = run_league(entrants, dict(zip(labels, built)), env, transforms, out_dir, fmt=cfg.format, races=cfg.races,
                         seed=cfg.seed, track=track, settings=OmegaConf.to_container(dcfg, resolve=True))  # fmt: skip
    print(ratings_markdown(summary["ratings"]), end="")
    print(f"{len(summary['results'])} race(s); files in {out_dir}")
    return summary


if __name__ == "__main__":
    run(main)
