"""The automatic base of ``+exp=residual_sac``: a DAgger student of the shipped teacher, built once and cached.

The cache key is a hash of everything that shapes the student: the teacher's
parameter file, the build settings, the race and the aids overrides. A build
goes to a temporary folder renamed into place, so an interrupted build is
never reused.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

from racer.atomic import atomic_dir, verify_dir
from racer.training.imitation import ImitationTrainer
from racer.training.settings import TrainConfig, resolve

#: Bumped when what a cached base was built with changes meaning (observation, file format).
BASE_FORMAT = 2


def cache_dir(cfg: TrainConfig) -> Path:
    return Path(cfg.base_build.cache).expanduser() if cfg.base_build.cache else Path.home() / ".cache" / "racer" / "bases"


def base_key(cfg: TrainConfig) -> str:
    b = cfg.base_build
    parts = {
        "format": BASE_FORMAT,
        "teacher": Path(b.teacher_params).read_text(),
        **({} if cfg.expert == "teacher" else {"expert": cfg.expert, "practice": cfg.practice}),  # (teacher keys as before)
        "build": asdict(b) | {"cache": None},
        "race": asdict(cfg.race),
        "termination": asdict(cfg.env.termination),
        "transforms": asdict(cfg.transforms),
        "eval_max_ticks": cfg.eval_max_ticks,
        **({"select": [cfg.select_races, cfg.select_noise]} if cfg.select_races else {}),  # (keys without as before)
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def ensure_base(cfg: TrainConfig) -> Path:
    """Path of the cached base student for ``cfg``, building it first when missing."""
    teacher = cfg.base_build.teacher_params
    if not Path(teacher).is_file():
        raise FileNotFoundError(f"base_build.teacher_params={teacher}: no such file; give a teacher parameter file")
    folder = cache_dir(cfg) / base_key(cfg)
    student = folder / "student.pt"
    if student.is_file():
        try:
            verify_dir(folder)
        except (ValueError, FileNotFoundError) as damage:
            print(f"warning: the cached base {folder} is damaged ({damage}); building it again")
        else:
            print(f"reusing the cached base {student}")
            return student
    print(f"no base given: building one by distilling {teacher} into {folder} (once)")
    settings = resolve(cfg, loss=cfg.base_build.loss, teacher_params=teacher)
    with atomic_dir(folder) as tmp:
        ImitationTrainer(settings, tmp).run()
    return student
