"""``python -m racer.train +exp=NAME``: train on real TORCS (Hydra).

    python -m racer.train +exp=sac total_steps=200000
    python -m racer.train +exp=residual_sac                       # builds (or reuses) a base first
    python -m racer.train +exp=residual_sac base=student.pt
    python -m racer.train +exp=sac collector=between_episodes loss.lr=1e-4
    python -m racer.train -m +exp=sac loss.lr=1e-4,3e-4          # a sweep, one folder per run
    python -m racer.train +exp=sac resume=outputs/train/2026-12-13_15-00-00

Presets (``conf/exp/``): ``sac``, ``residual_sac``, ``bc``, ``dagger``, ``da_rb``
(the last three distil the teacher into ``student.pt``, the base of residual_sac). Config groups: env,
transforms, model, loss, collector, replay, logger. Each run writes into its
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

from racer.training.base import ensure_base
from racer.training.config import IMITATION, imitation_settings_from, settings_from
from racer.training.imitation import ImitationTrainer
from racer.training.off_policy import OffPolicyTrainer


@hydra.main(config_path="../conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    run_dir = Path(cfg.resume) if cfg.resume else Path(HydraConfig.get().runtime.output_dir)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    if cfg.loss.name in IMITATION:
        if cfg.resume:
            raise SystemExit(f"resume is for sac and residual_sac; re-run +exp={cfg.loss.name} instead (it takes minutes)")
        result = ImitationTrainer(imitation_settings_from(cfg), run_dir).run()
        print(f"done: {result}")
        return result
    if cfg.loss.name == "residual_sac" and not cfg.base:
        cfg.base = str(ensure_base(cfg))
    trainer = OffPolicyTrainer(settings_from(cfg), run_dir)
    if not cfg.resume:  # the resolved configuration (base included): racer.evaluate policy=run reads it
        write_text(run_dir / "config.yaml", OmegaConf.to_yaml(cfg))
    if cfg.resume:
        trainer.restore()
        print(f"resumed {run_dir} at {trainer.counters['env_steps']} steps, {len(trainer.buffer)} transitions")
    counters = trainer.run()
    print(f"done: {counters}; files in {run_dir}")
    return counters


if __name__ == "__main__":
    main()
