"""``python -m racer.train +exp=NAME``: train on real TORCS (Hydra).

    python -m racer.train +exp=sac total_steps=200000
    python -m racer.train +exp=ppo_steer model.distribution=beta      # seed 003's steering task
    python -m racer.train +exp=ppo model.distribution=truncated_normal collector.envs=4
    python -m racer.train +exp=residual_sac                       # builds (or reuses) a base first
    python -m racer.train +exp=residual_sac base=student.pt
    python -m racer.train +exp=sac collector=between_episodes loss.lr=1e-4
    python -m racer.train -m +exp=sac loss.lr=1e-4,3e-4          # a sweep, one folder per run
    python -m racer.train resume=outputs/train/2026-12-13_15-00-00     # its own settings; total_steps= may grow
    python -m racer.train +exp=dagger expert=planner 'tracks=[corkscrew,wheel-1]' 'transforms.preview=[25,50,100]'
    python -m racer.train resume=RUN loss=dagger loss.iterations=6     # more DAgger iterations for a finished run

Presets (``conf/exp/``): ``sac``, ``residual_sac``, ``ppo``, ``ppo_steer``, ``bc``, ``dagger``, ``da_rb``,
``dart``, ``smile``, ``dagger_cil`` (conditional, ``model=cil_branched|cil_early|cil_late``) (the last six distil the teacher, or with ``expert=planner`` the planning teacher on each of
``tracks``, into ``student.pt``: a student, the base of residual_sac, or for smile a mixture of students). The configuration is
:class:`racer.training.config.TrainConfig` (nodes race, env, transforms, model, loss, collector, replay,
logger; groups loss, collector, logger). Each run writes into its
Hydra folder: ``config.yaml`` (the resolved configuration), CSV logs (metrics, episodes, laps, evals), ``checkpoint/``
(networks, optimisers, replay buffer, counters, random states; atomic) and
the memmap replay storage.
"""

from __future__ import annotations

import random
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from racer.atomic import write_text
from racer.conf import register, to_object
from racer.errors import exit_on_error, run
from racer.training.base import ensure_base
from racer.training.imitation import ImitationTrainer
from racer.training.off_policy import OffPolicyTrainer
from racer.training.on_policy import PPOTrainer
from racer.losses.config import IMITATION, ON_POLICY
from racer.training.resolve import resolve
from racer.training.resume import resume_config

register()


@hydra.main(config_path="../conf", config_name="train", version_base="1.3")
@exit_on_error
def main(dcfg: DictConfig) -> dict:
    if dcfg.resume:  # the run's own settings, with only its length, port, threads and logging changeable
        cfg, dcfg = resume_config(Path(dcfg.resume), list(HydraConfig.get().overrides.task))
        run_dir = Path(cfg.resume)
    else:
        cfg = to_object(dcfg)
        run_dir = Path(HydraConfig.get().runtime.output_dir)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    if cfg.loss.name == "residual_sac" and not cfg.base:
        cfg.base = dcfg.base = str(ensure_base(cfg))
    # the resolved configuration (base included): resume= and racer.evaluate policy=run read it
    write_text(run_dir / "config.yaml", OmegaConf.to_yaml(dcfg, resolve=True))
    if cfg.loss.name in IMITATION:
        result = ImitationTrainer(resolve(cfg), run_dir).run(resume=bool(cfg.resume))
        print(f"done: {result}")
        return result
    trainer = (PPOTrainer if cfg.loss.name in ON_POLICY else OffPolicyTrainer)(resolve(cfg), run_dir)
    if cfg.resume:
        try:
            trainer.restore()
        except BaseException:  # a refused checkpoint: leave no TORCS folder behind
            trainer.close()
            raise
        held = f", {len(trainer.buffer)} transitions" if hasattr(trainer, "buffer") else ""  # ppo keeps no replay
        print(f"resumed {run_dir} at {trainer.counters['env_steps']} steps{held}")
    counters = trainer.run()
    print(f"done: {counters}; files in {run_dir}")
    return counters


if __name__ == "__main__":
    run(main)
