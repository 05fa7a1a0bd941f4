"""The pieces of a SAC or residual SAC run, built from its settings (the trainer and ``run_policy`` share them).

- :func:`build_actor_and_loss`: the actor (SAC, or residual on the frozen base
  ``settings.base``) and its loss (twin critics and their targets inside);
- :func:`build_ppo`: PPO's actor (``model.distribution``'s head), its
  ClipPPOLoss (the value network inside) and GAE's value network;
- :func:`make_optimisers`: one Adam per parameter group, keyed ``"actor"``,
  ``"critic"`` and, unless alpha is fixed, ``"alpha"`` (the keys of a
  checkpoint's ``optimisers``); fused Adam on request;
- :func:`make_replay_buffer`: a :class:`~torchrl.data.TensorDictReplayBuffer`
  on memmap storage in ``scratch_dir`` (the run's ``replay/`` folder);
- :func:`demo_observations`: the ``observation`` column of a distillation
  ``dataset/`` folder, D_demo of residual SAC's anchor (Eq. 6).

The target critics' Polyak updater is :func:`racer.losses.soft_update`; one whole
gradient step (sample, loss, backward, optimisers, target update) is
:class:`racer.training.update.SACUpdate`.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import ClipPPOLoss

from racer.atomic import MANIFEST, verify_dir
from racer.keys import OBSERVATION
from racer.losses import LinearDecay, ResidualSACLoss, SACLoss
from racer.models import Student
from racer.models.actor_critic import make_actor, make_critic
from racer.models.expand import OPPONENT_COLUMNS, empty_track_columns
from racer.models.ppo import make_ppo_actor, make_shared_value, make_value
from racer.models.residual import make_residual_actor, student_base


def build_actor_and_loss(s) -> tuple[ProbabilisticActor, SACLoss]:
    """The actor (SAC, or residual on the frozen base ``s.base``) and its loss, from a run's settings."""
    obs_dim = s.transforms.observation.size
    critic = make_critic(obs_dim, s.model.hidden)
    if s.loss.name == "residual_sac":
        base = load_base(s.base, s.transforms.stage, s.transforms.opponent_encoding)
        actor = make_residual_actor(student_base(base), obs_dim, s.loss.delta, s.model.hidden)
        loss = ResidualSACLoss(
            actor, critic, alpha_n=s.loss.alpha_n, beta=LinearDecay(s.loss.beta_start, 0.0, s.loss.beta_steps), gamma=s.loss.gamma,
            alpha_init=s.loss.alpha_init, fixed_alpha=s.loss.fixed_alpha,
        )  # fmt: skip
        return actor, loss
    actor = make_actor(obs_dim, s.model.hidden)
    return actor, SACLoss(actor, critic, gamma=s.loss.gamma, alpha_init=s.loss.alpha_init, fixed_alpha=s.loss.fixed_alpha)


def load_base(path, stage: int, opponent_encoding: str = "linear") -> Student:
    """The residual's frozen base, a student checkpoint, read for an observation of ``stage``: a stage-1 student
    under stage 2 is widened with the sectors under ``opponent_encoding`` (:meth:`racer.models.Student.to_stage2`:
    in traffic it starts from the driving it learnt on an empty track)."""
    base = Student.load(path)
    own = base.observation.stage
    if own == stage:
        return base
    if (own, stage) == (1, 2):
        return base.to_stage2(opponent_encoding)
    raise ValueError(f"base={path} reads stage {own}, the run's transforms.stage={stage}: give a base of "
                     "stage 1 or of the run's stage")  # fmt: skip


def build_ppo(s) -> tuple[ProbabilisticActor, ClipPPOLoss, TensorDictModuleBase]:
    """PPO's actor (:func:`racer.models.ppo.make_ppo_actor`), its ClipPPOLoss with the value network
    (squared-error value loss; the entropy is computed, and weighted by ``loss.entropy_coeff``), and the value
    network that maps the policy's input to ``"state_value"`` (GAE's); on the camera's image with
    ``transforms.image``, and with ``model.share_cnn`` the value network on the actor's CNN
    (:func:`racer.models.ppo.make_shared_value`)."""
    obs_dim, p, m = s.transforms.observation.size, s.loss, s.model
    image = s.transforms.image_shape(s.env.camera)
    actor = make_ppo_actor(obs_dim, s.transforms.action_size, m.distribution, m.hidden, image, m.cnn_norm, m.share_cnn)
    if m.share_cnn:
        critic, value = make_shared_value(actor)
    else:
        critic = value = make_value(obs_dim, m.hidden, image, m.cnn_norm)
    loss = ClipPPOLoss(
        actor, critic, clip_epsilon=p.clip_epsilon, entropy_bonus=True, entropy_coeff=p.entropy_coeff,
        critic_coeff=p.critic_coeff, loss_critic_type="l2", normalize_advantage=p.normalize_advantage,
    )  # fmt: skip
    return actor, loss, value


def make_optimisers(
    loss: SACLoss, lr: float, fixed_alpha: bool, fused: bool = False
) -> dict[str, torch.optim.Optimizer]:
    """Adam for the actor's and the critics' parameters and, unless ``fixed_alpha``, for log alpha.

    ``fused``: torch's fused Adam kernel (one call per optimiser; on this CPU 0.56 ms for the three against
    1.34 ms), equal to the default's arithmetic to float rounding (about 4e-9 after a few steps), not bit for
    bit; the compiled learner (``loss.compile=true``) uses it. The default keeps today's numbers exactly. (The
    ``foreach`` implementation is bit-identical but slower on the CPU, 1.55 ms.)
    """
    kw = {"fused": True} if fused else {}
    optimisers = {
        "actor": torch.optim.Adam(loss.actor_network_params.values(True, True), lr=lr, **kw),
        "critic": torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=lr, **kw),
    }
    if not fixed_alpha:
        optimisers["alpha"] = torch.optim.Adam([loss.log_alpha], lr=lr, **kw)
    return optimisers


def make_replay_buffer(size: int, batch_size: int, scratch_dir: Path) -> TensorDictReplayBuffer:
    """An empty buffer of ``size`` transitions on memmap storage in ``scratch_dir``, sampling ``batch_size``."""
    storage = LazyMemmapStorage(size, scratch_dir=Path(scratch_dir))
    return TensorDictReplayBuffer(storage=storage, batch_size=batch_size)


def demo_observations(folder: Path, obs_dim: int) -> torch.Tensor:
    """The ``observation`` column (``(N, obs_dim)``) of a distillation ``dataset/`` folder: D_demo of Eq. 6.
    Stage-1 demonstrations for a stage-2 run (``obs_dim`` 36 wider) read as stage 2 on an empty track
    (:func:`racer.models.expand.empty_track_columns`).

    Raises:
        FileNotFoundError: ``folder`` holds no memmap dataset.
        ValueError: its observations are not ``(N, obs_dim)`` with N > 0.
    """
    folder = Path(folder)
    if not (folder / "meta.json").is_file():
        raise FileNotFoundError(f"loss.demo={folder}: no demonstration dataset there; give loss.demo=FOLDER, the "
                                "dataset/ a distillation run (+exp=bc|dagger|da_rb) writes next to student.pt")  # fmt: skip
    if (folder / MANIFEST).is_file():  # written by racer: verified, a damaged file is named
        verify_dir(folder)
    obs = TensorDict.load_memmap(folder)[OBSERVATION]
    if obs.ndim == 2 and obs.shape[1] + OPPONENT_COLUMNS == obs_dim:
        obs = empty_track_columns(obs)
    if obs.ndim != 2 or obs.shape[1] != obs_dim or len(obs) == 0:
        raise ValueError(f"loss.demo={folder}: observations of shape {tuple(obs.shape)}, the run needs (N, {obs_dim}); "
                         "use the dataset of a distillation run with the same transforms.stage")  # fmt: skip
    return obs.clone()
