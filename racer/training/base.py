"""The automatic base of ``+exp=residual_sac``: a DAgger student of the shipped teacher, built once and cached.

The cache key is a hash of everything that shapes the student: the teacher's
parameter file, the build settings, the race and the aids overrides. A build
goes to a temporary folder renamed into place, so an interrupted build is
never reused.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from racer.atomic import atomic_dir
from racer.training.config import base_build_settings
from racer.training.imitation import ImitationTrainer


def cache_dir(cfg: DictConfig) -> Path:
    return Path(cfg.base_build.cache).expanduser() if cfg.base_build.cache else Path.home() / ".cache" / "racer" / "bases"


def base_key(cfg: DictConfig) -> str:
    b = cfg.base_build
    parts = {
        "teacher": Path(b.teacher_params).read_text(),
        "build": OmegaConf.to_container(b, resolve=True) | {"cache": None},
        "race": {k: v for k, v in OmegaConf.to_container(cfg.env, resolve=True).items() if k != "port"},
        "transforms": OmegaConf.to_container(cfg.transforms, resolve=True),
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def ensure_base(cfg: DictConfig) -> Path:
    """Path of the cached base student for ``cfg``, building it first when missing."""
    folder = cache_dir(cfg) / base_key(cfg)
    student = folder / "student.pt"
    if student.is_file():
        print(f"reusing the cached base {student}")
        return student
    print(f"no base given: building one by distilling {cfg.base_build.teacher_params} into {folder} (once)")
    with atomic_dir(folder) as tmp:
        ImitationTrainer(base_build_settings(cfg), tmp).run()
    return student
