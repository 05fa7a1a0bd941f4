"""The distilled student network of seed 004 (Table 4) and its checkpoint format.

    32 -> 256 -> 256 -> 128 -> 2, LayerNorm and ReLU after every hidden layer, tanh output
    (108,674 parameters for a 32-dim input).

A student may carry a fixed residual (``residual``, :class:`ResidualHead`): the mean correction of a residual
SAC run on it, so the whole deterministic policy, base + delta * tanh(mu(s)), is one network
(:func:`racer.models.residual.residual_student` makes it from a run's actor).

A checkpoint is a ``torch.save`` of ``{"format": "racer.student/1", "obs_dim": int,
"hidden": [int, ...], "state_dict": {...}, "aids": {...} | None, "preview": [m, ...], "lap_clock": bool,
"opponent_encoding": str, "opponent_motion": bool, "commands": str}``, with a residual ``"format":
"racer.student/2"`` and ``"residual": {"hidden": [int, ...], "delta": [steer, accel-brake], "state_dict":
{...}}``, a branched student's (one head per pass decision: :attr:`Student.branched`) ``"branched": True``
and a conditional one's ``"conditional": "branched" | "early" | "late"``;
loaded with ``weights_only=True``. ``aids`` holds the driving aids' settings the student
was trained through (an ``AidsConfig`` as a dict); ``preview``, ``lap_clock``,
``opponent_encoding``, ``opponent_motion`` and ``commands`` are its observation's layout
(:class:`racer.transforms.observation.ObservationLayout`, the run's
``transforms.*``; its stage is the one ``obs_dim`` fits; a checkpoint without
them reads no preview, the lap clock, ``"linear"``, no motion and no command): evaluation and residual training
drive it through the same ones. It is written atomically (fsynced, renamed
into place); in a folder written by :func:`racer.atomic.atomic_dir`
(a cached base) its manifest entry is checked on loading. A damaged or
foreign file raises ValueError naming it.
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torch import nn

from racer.atomic import atomic_path, read_manifest, verify_dir
from racer.keys import ACTION, OBSERVATION
from racer.models.conditional import ConditionalNet
from racer.models.expand import WidenedLinear, widen_inputs
from racer.models.layers import HIDDEN, mlp, trunk
from racer.transforms.aids import AidsConfig
from racer.transforms.observation import ObservationLayout

FORMAT = "racer.student/1"
RESIDUAL_FORMAT = "racer.student/2"  # a student with a residual head
#: A pass decision's classes, index = side + 1: 0 passing on the right, 1 no pass, 2 passing on the left
#: (:attr:`racer.teacher.traffic.Traffic.pass_side`).
PASS_SIDES = 3
MIXTURE_FORMAT = "racer.mixture/1"  # racer.models.mixture's checkpoint
CAMERA_FORMAT = "racer.camera_student/1"  # racer.models.camera_student's checkpoint
WRITTEN_BY = "give a student.pt written by racer.train +exp=bc|dagger|da_rb|dart|smile (or Student.save)"


class ResidualHead(nn.Module):
    """A residual SAC actor's mean as a fixed correction: ``delta * tanh(loc(trunk(observation)))``, ``batch + (2,)``.

    ``delta`` is the residual's bound per action (steer, accel-brake); the trunk and ``loc`` have the layout of
    :class:`racer.models.actor_critic.GaussianHeads`, whose weights they take.
    """

    def __init__(self, obs_dim: int, hidden: tuple[int, ...] = HIDDEN, delta=(0.15, 0.5)) -> None:
        super().__init__()
        self.hidden = tuple(hidden)
        self.trunk = trunk(obs_dim, self.hidden)
        self.loc = nn.Linear(self.hidden[-1], 2)
        self.register_buffer("delta", torch.as_tensor(delta, dtype=torch.float32))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.delta * torch.tanh(self.loc(self.trunk(observation)))


class Student(nn.Module):
    """Observation (``batch + (observation.size,)``) to action (``batch + (2,)``, in [-1, 1] through tanh).

    ``observation`` is the layout of what it reads (:class:`racer.transforms.observation.ObservationLayout`;
    default Table 1's stage 1), ``aids`` the driving aids (an ``AidsConfig`` as a dict) of the data it learnt from;
    ``residual`` a :class:`ResidualHead` added to its action (the sum clamped to [-1, 1], as the aids clamp it).

    ``branched``: the last layer gives a pass decision's :data:`PASS_SIDES` logits and one action per decision
    (:meth:`heads`); the action is the one of the decision it rates highest. Trained on an expert's pass
    decisions (``loss.pass_weight``), each head learns one way of driving behind a car (following, passing
    left, passing right) instead of their average.

    ``conditional``: one of :data:`racer.models.conditional.CONDITIONALS` (``branched``, ``early``, ``late``):
    the network is a :class:`racer.models.conditional.ConditionalNet` on an observation that ends with the
    high-level command (``observation.commands``), with a speed head (:meth:`speed`); None: the plain MLP.
    """

    in_keys = [OBSERVATION]  # what forward() and decide() take, in order (a CameraStudent's also its frames)

    def __init__(self, observation: ObservationLayout | None = None, hidden: tuple[int, ...] = HIDDEN,
                 aids: dict | None = None, residual: ResidualHead | None = None,
                 branched: bool = False, conditional: str | None = None) -> None:  # fmt: skip
        super().__init__()
        self.observation = observation or ObservationLayout()
        self.hidden = tuple(hidden)
        self.aids = aids
        self.branched = branched
        self.conditional = conditional
        if conditional is not None:
            if branched:
                raise ValueError("a student is branched by pass decisions (loss.pass_weight) or conditional on a "
                                 "high-level command (model=cil_*), not both")  # fmt: skip
            if not self.observation.commands:
                raise ValueError(f"a conditional student ({conditional}) reads the high-level command at the end of "
                                 "its observation: set transforms.commands=true")  # fmt: skip
            self.net = ConditionalNet(conditional, self.observation.size, self.observation.command_size, self.hidden)
        else:  # branched: each pass decision's logit and its 2-value action
            self.net = mlp(self.observation.size, PASS_SIDES * (1 + 2) if branched else 2, self.hidden)
        self.residual = residual

    @property
    def obs_dim(self) -> int:
        """Its input size: the values of its observation."""
        return self.observation.size

    def heads(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A branched student's pass-decision logits (``batch + (3,)``, :data:`PASS_SIDES`' order) and each
        decision's action (``batch + (3, 2)``, in [-1, 1]; without the residual)."""
        if not self.branched:
            raise ValueError("this student has one action head; heads() is for a branched one (branched=True)")
        out = self.net(observation)
        return out[..., :PASS_SIDES], torch.tanh(out[..., PASS_SIDES:].unflatten(-1, (PASS_SIDES, 2)))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.decide(observation)[0]

    def speed(self, observation: torch.Tensor) -> torch.Tensor:
        """A conditional student's predicted speed (km/h / 300), ``batch`` (:meth:`ConditionalNet.speed`)."""
        if self.conditional is None:
            raise ValueError("this student has no speed head; speed() is for a conditional one (model=cil_*)")
        return self.net.speed(observation)

    def decide(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The action (``batch + (2,)``) and the pass decision it drives by (int64 ``batch``: +1 left, -1 right,
        0 none; always 0 for a student with one action head)."""
        if self.branched:
            logits, actions = self.heads(observation)
            branch = logits.argmax(-1)
            action, side = branch_action(actions, branch), branch - 1
        else:
            action = torch.tanh(self.net(observation))
            side = torch.zeros(observation.shape[:-1], dtype=torch.int64)
        if self.residual is not None:
            action = (action + self.residual(observation)).clamp(-1.0, 1.0)
        return action, side

    def to_stage2(self, opponent_encoding: str = "linear") -> Student:
        """A copy that reads stage 2's observation (the opponent sectors inserted at index 32 under
        ``opponent_encoding``, zero weights: :mod:`racer.models.expand`); on an empty track it acts exactly as this
        stage-1 student does."""
        if self.observation.stage != 1:
            raise ValueError(f"this student reads stage {self.observation.stage} already; only a stage-1 student is "
                             "widened")  # fmt: skip
        if self.residual is not None:
            raise ValueError("this student carries a residual head, which is not widened: widen its base, or train "
                             "the residual at stage 2")  # fmt: skip
        if self.conditional is not None:
            raise ValueError("a conditional student is not widened to stage 2: train it at stage 2")
        out = copy.deepcopy(self)
        widen_inputs(out.net)
        out.observation = self.observation.widened(opponent_encoding)
        return out

    def _plain_state_dict(self) -> dict:
        """The state dict of a plain :func:`mlp` (a widened first layer merged into one Linear)."""
        if not isinstance(self.net, nn.Sequential) or not isinstance(self.net[0], WidenedLinear):
            return self.net.state_dict()
        net = copy.deepcopy(self.net)
        net[0] = net[0].merged()
        return net.state_dict()

    def save(self, path: str | Path) -> None:
        """Write the checkpoint atomically (a temporary file, fsynced, renamed into place). A widened student
        (:meth:`to_stage2`) is saved as a plain one of its input size (the same function up to float rounding)."""
        with atomic_path(Path(path)) as tmp:
            torch.save(self.payload(), tmp)

    def payload(self) -> dict:
        """The checkpoint's contents (the module docstring's format): what :meth:`save` writes and
        :meth:`from_payload` reads."""
        state = {f"net.{k}": v for k, v in self._plain_state_dict().items()}
        payload = {
            "format": FORMAT, "obs_dim": self.obs_dim, "hidden": list(self.hidden), "state_dict": state,
            "aids": self.aids, **layout_fields(self.observation),
        }  # fmt: skip
        if self.branched:
            payload["branched"] = True
        if self.conditional is not None:
            payload["conditional"] = self.conditional
        if self.residual is not None:
            head = self.residual
            weights = {k: v for k, v in head.state_dict().items() if k != "delta"}
            payload |= {"format": RESIDUAL_FORMAT, "residual": {"hidden": list(head.hidden),
                                                                "delta": head.delta.tolist(), "state_dict": weights}}  # fmt: skip
        return payload

    @classmethod
    def load(cls, path: str | Path) -> Student:
        """Read a checkpoint written by :meth:`save` (``weights_only=True``).

        Raises:
            FileNotFoundError: no file at ``path``.
            ValueError: the file is damaged or not a racer student checkpoint (the message names it).
        """
        path = Path(path)
        return cls.from_payload(read_checkpoint(path), path)

    @classmethod
    def from_payload(cls, payload: dict, path: str | Path = "the checkpoint") -> Student:
        """The student of a :meth:`payload` (``path`` names it in errors), in eval mode.

        Raises:
            ValueError: a mixture's payload, another format, or contents that do not fit the format.
        """
        if payload.get("format") == MIXTURE_FORMAT:
            raise ValueError(f"{path} is a mixture of students (loss=smile), not one student: race it with "
                             "policy=checkpoint (racer.models.load_policy); it cannot be a residual base")  # fmt: skip
        if payload.get("format") == CAMERA_FORMAT:
            raise ValueError(f"{path} is a camera student (racer.models.CameraStudent): race it with "
                             "policy=checkpoint (racer.models.load_policy); it cannot be a residual base")  # fmt: skip
        if payload.get("format") not in (FORMAT, RESIDUAL_FORMAT):
            raise ValueError(f"{path} is not a racer student checkpoint (expected format {FORMAT!r} or "
                             f"{RESIDUAL_FORMAT!r})")  # fmt: skip
        damaged = f"{path} is damaged or not a racer student checkpoint; {WRITTEN_BY}"
        try:
            layout = payload_layout(payload)
            residual = None
            if payload["format"] == RESIDUAL_FORMAT:
                spec = payload["residual"]
                residual = ResidualHead(layout.size, tuple(spec["hidden"]), tuple(spec["delta"]))
                residual.load_state_dict({**spec["state_dict"], "delta": residual.delta})
            model = cls(layout, tuple(payload["hidden"]), payload.get("aids"), branched=payload.get("branched", False),
                        conditional=payload.get("conditional"))
            model.net.load_state_dict({k.removeprefix("net."): v for k, v in payload["state_dict"].items()})
            model.residual = residual
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise ValueError(f"{damaged} (its contents do not fit the format {FORMAT!r}: {type(e).__name__})") from e
        return model.eval()


def layout_fields(layout: ObservationLayout) -> dict:
    """A checkpoint's fields of the observation layout (all but the stage, which its ``obs_dim`` gives)."""
    return {k: v for k, v in layout.to_dict().items() if k != "stage"}


def payload_layout(payload: dict) -> ObservationLayout:
    """The observation layout of a checkpoint's ``obs_dim`` and :func:`layout_fields` (a checkpoint without them
    reads no preview, the lap clock, ``"linear"``, no motion and no command). Raises KeyError without
    ``obs_dim``, ValueError for a layout that does not fit it."""
    return ObservationLayout.of_size(payload["obs_dim"], tuple(payload.get("preview", ())),
                                     payload.get("lap_clock", True), payload.get("opponent_encoding", "linear"),
                                     payload.get("opponent_motion", False), payload.get("commands", False))  # fmt: skip


def read_checkpoint(path: Path) -> dict:
    """A student (or mixture) checkpoint's dict, read with ``weights_only=True``; in a folder written by
    :func:`racer.atomic.atomic_dir` its manifest entry is checked first.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is damaged, or not a dict with a ``format`` (the message names it).
    """
    if not path.is_file():
        raise FileNotFoundError(f"no student checkpoint at {path}")
    damaged = f"{path} is damaged or not a racer student checkpoint; {WRITTEN_BY}"
    try:
        listed = path.name in read_manifest(path.parent)["files"]
    except FileNotFoundError:  # not in an atomic_dir folder: nothing to check it against
        listed = False
    if listed:
        verify_dir(path.parent, only=[path.name])
    with warnings.catch_warnings(record=True) as caught:  # (a garbage file's warnings would only confuse)
        warnings.simplefilter("always")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except (PermissionError, IsADirectoryError):
            raise
        except Exception as e:  # noqa: BLE001  (torch's own message advises the unsafe weights_only=False)
            raise ValueError(f"{damaged} (torch.load(weights_only=True) failed: {type(e).__name__})") from None
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if not isinstance(payload, dict) or "format" not in payload:
        raise ValueError(f"{path} is not a racer student checkpoint (expected a dict with a 'format')")
    return payload


def branch_action(actions: torch.Tensor, branch: torch.Tensor) -> torch.Tensor:
    """Each state's action of its ``branch`` (``batch``, integer indices into :data:`PASS_SIDES`) from a branched
    student's ``actions`` (``batch + (3, 2)``): ``batch + (2,)``."""
    index = branch.long().unsqueeze(-1).unsqueeze(-1).expand(*branch.shape, 1, actions.shape[-1])
    return actions.gather(-2, index).squeeze(-2)


def frame_keys(model: nn.Module) -> list:
    """The td entries a student reads besides ``"observation"``, in the order its ``forward`` takes them: a
    :class:`racer.models.CameraStudent`'s frames; none for a :class:`Student` or a plain module."""
    return list(getattr(model, "in_keys", [OBSERVATION]))[1:]


def student_inputs(model: nn.Module, td: TensorDictBase) -> tuple[torch.Tensor, ...]:
    """The entries of ``td`` that ``model``'s ``forward`` takes, in order: ``"observation"``, then its
    :func:`frame_keys`."""
    return tuple(td.get(k) for k in [OBSERVATION, *frame_keys(model)])


class StudentPolicy:
    """A :class:`Student` (or :class:`racer.models.CameraStudent`) as a policy: reads its ``in_keys``
    (``"observation"``, a camera student's frames too), writes ``"action"``, no gradients.

    ``aids`` are the driving aids it was trained through, ``observation`` the layout of what it reads, ``camera``
    a camera student's frames (:class:`racer.envs.torcs.camera.CameraConfig`, what evaluation renders; None
    for a student of the vector);
    ``pass_side`` a branched student's pass decision at its last call (:meth:`Student.decide`; None for a
    student with one action head), which race telemetry records as ``"policy_pass"``.
    """

    def __init__(self, model: Student) -> None:
        self.model = model.eval()
        self.aids = AidsConfig.from_dict(model.aids)
        self.observation = model.observation
        self.camera = getattr(model, "camera", None)
        self.pass_side: torch.Tensor | None = None

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        action, side = self.model.decide(*student_inputs(self.model, td))
        if self.model.branched:
            self.pass_side = side
        return td.set(ACTION, action)
