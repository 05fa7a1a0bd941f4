"""The ``model`` group: the networks' shape (:mod:`racer.models.actor_critic`, :mod:`racer.models.ppo`) and a
distilled student's kind; its options are :data:`MODELS`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass
class ModelConfig:
    """Actor and critics: hidden layer widths, LayerNorm after every hidden layer (seed 004, Table 4);
    ``distribution``: ppo's action head (:data:`racer.models.ppo.DISTRIBUTIONS`: normal, tanh_normal,
    truncated_normal, beta); ``conditional``: a distilled student's conditional network
    (:data:`racer.models.conditional.CONDITIONALS`: branched, early, late; needs ``transforms.commands=true``),
    None the plain MLP; ``cnn_norm``: the normalisation of a camera policy's CNN (:data:`racer.models.cnn.NORMS`,
    ``transforms.image=true``, or a camera student's); ``camera_vector``: a distilled student of the camera's
    frames (:class:`racer.models.CameraStudent`, needs ``env.camera``) and what it reads of the observation vector
    besides them (:data:`racer.models.camera_student.CAMERA_VECTORS`: speed, observation, none), None a student
    of the vector alone; ``share_cnn``: a camera PPO's value network is one linear layer on its actor's CNN
    features (:func:`racer.models.ppo.make_shared_value`: one CNN, run once per minibatch for both losses, as
    SB3's CnnPolicy shares its features extractor), instead of its own CNN."""

    hidden: tuple[int, ...] = (256, 256, 128)
    distribution: str = "beta"
    conditional: Optional[str] = None
    cnn_norm: str = "group"
    camera_vector: Optional[str] = None
    share_cnn: bool = False


#: The ``model`` group's options: ``mlp`` (the default), seeds 001/002's conditional networks and the camera
#: student (the frame fused with the whole SCR vector, seed 001's multimodal variant; ``model.camera_vector=speed``
#: is CILRS's frame and measured speed).
MODELS = {
    "mlp": ModelConfig(),
    "cil_branched": ModelConfig(conditional="branched"),
    "cil_early": ModelConfig(conditional="early"),
    "cil_late": ModelConfig(conditional="late"),
    "camera": ModelConfig(camera_vector="observation"),
}
