"""A run folder's configuration read back: :func:`load_train_config` (a finished run's, for racer.evaluate
``policy=run``) and :func:`resume_config` (``resume=RUN``: the run's own settings, with only
:data:`racer.training.checkpoint.RESUME_OVERRIDES` allowed on the command line).
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from racer.losses.config import LOSSES
from racer.training.checkpoint import RESUME_OVERRIDES
from racer.training.config import TrainConfig


def load_train_config(path: Path) -> TrainConfig:
    """The :class:`TrainConfig` of a run from the ``config.yaml`` racer.train wrote in its folder."""
    return train_config_from(OmegaConf.load(path), path)


def train_config_from(raw, source) -> TrainConfig:
    """:class:`TrainConfig` from a plain (untyped) configuration; ``source`` names it in errors."""
    name = OmegaConf.select(raw, "loss.name")
    if name not in LOSSES:
        raise ValueError(f"{source}: loss.name={name!r} is not one of {sorted(LOSSES)}; is this a racer.train config.yaml?")
    schema = OmegaConf.structured(TrainConfig(loss=LOSSES[name]))
    try:
        return OmegaConf.to_object(OmegaConf.merge(schema, raw))
    except OmegaConfBaseException as e:
        raise ValueError(f"{source} does not fit this version's training settings ({e}); retrain, or read it by hand") from None


def resume_config(run_dir: Path, overrides: list[str]):
    """The configuration that resumes ``run_dir``: its own ``config.yaml`` with the command line's
    :data:`RESUME_OVERRIDES` on top; returns (TrainConfig, the merged plain config). Any other
    override is refused: a resumed run keeps the settings its checkpoint was made with."""
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"resume={run_dir}: no config.yaml there; give the folder of a racer.train run")
    saved = OmegaConf.load(path)
    keys = {o: o.lstrip("+~").split("=", 1)[0] for o in overrides}
    # ``loss=NAME`` naming the run's own loss only lets Hydra compose ``loss.iterations`` (the default group is sac)
    same_loss = {o for o, k in keys.items() if k == "loss" and o.split("=", 1)[1] == saved.loss.name}
    refused = [o for o, k in keys.items()
               if not k.startswith(RESUME_OVERRIDES) and not k.startswith("hydra.") and o not in same_loss]  # fmt: skip
    if refused:
        raise ValueError(
            f"resume={run_dir} continues that run with its own settings ({path}); {refused} cannot change on resume. "
            f"Give only resume=RUN and, if needed, total_steps=N (for bc/dagger/da_rb: loss=NAME loss.iterations=N), "
            "env.port=P, threads=N, device=D, collector.update_threads=N, collector.num_workers=N, "
            "collector.address=A or logger.*=..."
        )
    allowed = [o.lstrip("+") for o, k in keys.items() if k != "resume" and not k.startswith("hydra.") and o not in same_loss]
    raw = OmegaConf.merge(saved, OmegaConf.from_dotlist(allowed))
    raw.resume = str(run_dir)
    return train_config_from(raw, path), raw
