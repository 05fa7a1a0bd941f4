"""A distilled student that drives from the camera's frames (seed 001's CILRS inputs), and its checkpoint format.

    rgb    ("camera", "rgb")    uint8   batch + (H, W, 3)   /255, channels first
    depth  ("camera", "depth")  float32 batch + (H, W, 1)   window depth in [0, 1] (with ``env.camera.depth``)
    -> [RGB | RGBD] -> (RGBD only: 1x1 conv to 3 channels, seed 001's early fusion)
    -> seed 003's CNN (racer.models.cnn, 512 features)
    -> joined with the vector's features (Linear 128 + LayerNorm + ReLU on what ``vector`` names)
    -> Linear 256 + LayerNorm + ReLU -> Linear 2 -> tanh                         action batch + (2,)

``vector`` (:data:`CAMERA_VECTORS`) is what it reads of the observation vector besides its frames:
``"speed"`` (CILRS's measured speed, the observation's speedX: what one frame does not show), ``"observation"``
(the whole vector, seed 001's multimodal variant with the SCR sensors as the second modality) or ``"none"``.

A checkpoint is a ``torch.save`` of ``{"format": "racer.camera_student/1", "camera": {"width", "height", "view",
"depth"}, "vector": str, "cnn_norm": str, "obs_dim": int, "aids": {...} | None, "state_dict": {...}}`` plus the
observation layout's fields (as :mod:`racer.models.student`'s), read with ``weights_only=True`` through
:func:`racer.models.student.read_checkpoint`; ``camera`` is the frames it learnt from, which evaluation renders
for it (:func:`racer.evaluate.policy_inputs`).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from racer.atomic import atomic_path
from racer.envs.torcs.camera import CameraConfig
from racer.keys import CAMERA, DEPTH, OBSERVATION, RGB
from racer.models.cnn import CnnEncoder
from racer.models.conditional import SPEED_INDEX
from racer.models.layers import mlp
from racer.models.student import CAMERA_FORMAT as FORMAT
from racer.models.student import layout_fields, payload_layout
from racer.transforms.observation import ObservationLayout

#: What a camera student reads of the observation vector besides its frames (``model.camera_vector``).
CAMERA_VECTORS = ("speed", "observation", "none")
VECTOR_FEATURES = 128
HEAD = (256,)


class CameraStudent(nn.Module):
    """Observation and frames to action (``batch + (2,)``, in [-1, 1]); see the module docstring.

    Args:
        camera: the frames it reads (:class:`racer.envs.torcs.camera.CameraConfig`; with ``depth`` the RGBD early
            fusion).
        vector: one of :data:`CAMERA_VECTORS`.
        observation: the observation vector's layout (default Table 1's stage 1).
        aids: the driving aids of the data it learnt from (an ``AidsConfig`` as a dict).
        cnn_norm: the CNN's normalisation (:data:`racer.models.cnn.NORMS`).

    ``in_keys`` are the td entries :meth:`forward` takes, in order: ``"observation"``, ``("camera", "rgb")`` and
    with depth ``("camera", "depth")``.
    """

    branched = False
    conditional = None
    residual = None

    def __init__(self, camera: CameraConfig, vector: str = "speed", observation: ObservationLayout | None = None,
                 aids: dict | None = None, cnn_norm: str = "group") -> None:  # fmt: skip
        super().__init__()
        if vector not in CAMERA_VECTORS:
            raise ValueError(f"model.camera_vector={vector!r}: choose one of {CAMERA_VECTORS}")
        self.camera = camera
        self.vector = vector
        self.observation = observation or ObservationLayout()
        self.aids = aids
        self.cnn_norm = cnn_norm
        self.in_keys = [OBSERVATION, (CAMERA, RGB)] + ([(CAMERA, DEPTH)] if camera.depth else [])
        self.fuse = nn.Conv2d(4, 3, 1) if camera.depth else None  # seed 001: RGBD early fusion by a 1x1 conv
        self.encoder = CnnEncoder((3, camera.height, camera.width), norm=cnn_norm)
        width = self.encoder.features
        if vector != "none":
            n = 1 if vector == "speed" else self.observation.size
            self.vector_net = nn.Sequential(nn.Linear(n, VECTOR_FEATURES), nn.LayerNorm(VECTOR_FEATURES), nn.ReLU())
            width += VECTOR_FEATURES
        self.head = mlp(width, 2, HEAD)

    @property
    def obs_dim(self) -> int:
        """The observation vector's size (what ``observation`` must hold, whichever part it reads)."""
        return self.observation.size

    def frames(self, rgb: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        """The frames as :meth:`act` takes them, ``batch + (3, H, W)`` float (``(4, H, W)`` with depth): the RGB
        channels first in [0, 1], then the window depth in [0, 1].

        Raises:
            ValueError: frames of another size than it learnt from, or no depth for a student of RGBD.
        """
        expected = (self.camera.height, self.camera.width)
        if tuple(rgb.shape[-3:-1]) != expected:
            raise ValueError(f"the camera student learnt from {self.camera.width}x{self.camera.height} frames; got "
                             f"frames of {tuple(rgb.shape)}: render them with env.camera as it trained")  # fmt: skip
        image = rgb.movedim(-1, -3).float() / 255.0
        if self.fuse is None:
            return image
        if depth is None:
            raise ValueError("this camera student reads the depth buffer too: render with env.camera.depth=true")
        return torch.cat([image, depth.movedim(-1, -3).float()], dim=-3)

    def act(self, frames: torch.Tensor, observation: torch.Tensor) -> torch.Tensor:
        """The action, ``batch + (2,)``, of :meth:`frames`' output and the observation vector ``batch +
        (obs_dim,)``: the map Grad-CAM differentiates (:func:`racer.explain.camera.image_function`)."""
        if self.fuse is not None:
            batch = frames.shape[:-3]
            frames = self.fuse(frames.reshape(-1, *frames.shape[-3:])).reshape(*batch, 3, *frames.shape[-2:])
        features = [self.encoder(frames)]
        if self.vector == "speed":
            features.append(self.vector_net(observation[..., SPEED_INDEX : SPEED_INDEX + 1]))
        elif self.vector == "observation":
            features.append(self.vector_net(observation))
        return torch.tanh(self.head(torch.cat(features, dim=-1)))

    def forward(self, observation: torch.Tensor, rgb: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        return self.act(self.frames(rgb, depth), observation)

    def decide(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The action and the pass decision (always 0: one action head), as :meth:`racer.models.Student.decide`."""
        action = self(*inputs)
        return action, torch.zeros(action.shape[:-1], dtype=torch.int64)

    def to_stage2(self, opponent_encoding: str = "linear"):
        raise ValueError("a camera student is not widened to stage 2: train it at stage 2 (transforms.stage=2)")

    def save(self, path: str | Path) -> None:
        """Write the checkpoint atomically (a temporary file, fsynced, renamed into place)."""
        with atomic_path(Path(path)) as tmp:
            torch.save(self.payload(), tmp)

    def payload(self) -> dict:
        """The checkpoint's contents (the module docstring's format)."""
        c = self.camera
        return {"format": FORMAT, "camera": {"width": c.width, "height": c.height, "view": c.view, "depth": c.depth},
                "vector": self.vector, "cnn_norm": self.cnn_norm, "obs_dim": self.obs_dim, "aids": self.aids,
                "state_dict": self.state_dict(), **layout_fields(self.observation)}  # fmt: skip

    @classmethod
    def from_payload(cls, payload: dict, path: str | Path = "the checkpoint") -> CameraStudent:
        """The student of a :meth:`payload` (``path`` names it in errors), in eval mode.

        Raises:
            ValueError: another format, or contents that do not fit this one.
        """
        if payload.get("format") != FORMAT:
            raise ValueError(f"{path} is not a racer camera student checkpoint (expected format {FORMAT!r})")
        try:
            model = cls(CameraConfig.from_dict(payload["camera"]), payload["vector"], payload_layout(payload),
                        payload.get("aids"), payload["cnn_norm"])  # fmt: skip
            model.load_state_dict(payload["state_dict"])
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise ValueError(f"{path} is damaged or not a racer camera student checkpoint (its contents do not fit "
                             f"the format {FORMAT!r}: {type(e).__name__}); write one with racer.train "
                             "+exp=dagger_camera (or CameraStudent.save)") from e  # fmt: skip
        return model.eval()


__all__ = ["CAMERA_VECTORS", "CameraStudent", "FORMAT"]
