"""The automatic base of ``+exp=residual_sac``: a DAgger student of the shipped planner, built once and cached.

The base distils ``base_build.expert`` (the planning teacher with ``conf/planner/tuned.json``, warm-up and
practice included) on the run's race into a student that reads the track model's preview
(``base_build.preview``). The cache key is a hash of everything that shapes the student: the expert's
parameter file, its practice, the build settings, the race and the transforms. A build goes to a temporary
folder renamed into place, so an interrupted build is never reused.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, replace
from pathlib import Path

from racer.atomic import atomic_dir, verify_dir
from racer.training.imitation import ImitationTrainer
from racer.training.config import TrainConfig
from racer.training.resolve import EXPERTS, resolve

#: Bumped when what a cached base was built with changes meaning (observation, file format).
BASE_FORMAT = 3


def cache_dir(cfg: TrainConfig) -> Path:
    return Path(cfg.base_build.cache).expanduser() if cfg.base_build.cache else Path.home() / ".cache" / "racer" / "bases"


def build_config(cfg: TrainConfig) -> TrainConfig:
    """The distillation that makes the base of ``cfg``: its race (and ``tracks``), env and transforms with
    ``base_build``'s expert, parameter file, preview, lap clock and loss; ValueError naming a bad ``base_build``
    value."""
    b = cfg.base_build
    if b.expert not in EXPERTS:
        raise ValueError(f"base_build.expert={b.expert!r}: choose one of {EXPERTS}")
    preview = [float(m) for m in b.preview]
    if cfg.transforms.preview and [float(m) for m in cfg.transforms.preview] != preview:
        raise ValueError(f"transforms.preview={list(cfg.transforms.preview)}: the automatic base reads "
                         f"base_build.preview={preview}; set base_build.preview instead, or give base=PATH")  # fmt: skip
    lap_clock = (cfg.transforms.lap_clock and len(cfg.tracks) < 2) if b.lap_clock is None else b.lap_clock
    transforms = replace(cfg.transforms, preview=preview, lap_clock=lap_clock)
    return replace(cfg, expert=b.expert, teacher_params=b.teacher_params, loss=b.loss, transforms=transforms)


def base_key(cfg: TrainConfig) -> str:
    b = cfg.base_build
    build = build_config(cfg)
    planner = {"practice": cfg.practice, "practice_slide": cfg.practice_slide, "traffic": asdict(cfg.traffic)}
    parts = {
        "format": BASE_FORMAT,
        "teacher": Path(b.teacher_params).read_text(),
        **(planner if b.expert == "planner" else {}),
        "build": asdict(b) | {"cache": None},
        "race": asdict(cfg.race),
        **({"tracks": list(cfg.tracks)} if cfg.tracks else {}),
        "termination": asdict(cfg.env.termination),
        "transforms": asdict(build.transforms),
        "eval_max_ticks": cfg.eval_max_ticks,
        **({"select": [cfg.select_races, cfg.select_noise]} if cfg.select_races else {}),
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def ensure_base(cfg: TrainConfig) -> Path:
    """Path of the cached base student for ``cfg``, building it first when missing."""
    teacher = cfg.base_build.teacher_params
    if not Path(teacher).is_file():
        raise FileNotFoundError(f"base_build.teacher_params={teacher}: no such file; give the expert's parameter file "
                                "(conf/planner/tuned.json for the planner, conf/teacher/hillclimb.json for the teacher)")  # fmt: skip
    build = build_config(cfg)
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
    print(f"no base given: building one by distilling the {build.expert} ({teacher}) into {folder} (once)")
    with atomic_dir(folder) as tmp:
        ImitationTrainer(resolve(build), tmp).run()
    return student
