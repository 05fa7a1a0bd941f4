"""Networks: the MLP trunk with LayerNorm, the distilled student (of the vector or the camera's frames) and SMILe's
mixture of students."""

from racer.models.camera_student import CameraStudent
from racer.models.mixture import Mixture, MixturePolicy, load_policy, smile_weights
from racer.models.student import Student, StudentPolicy, mlp

__all__ = ["CameraStudent", "Mixture", "MixturePolicy", "Student", "StudentPolicy", "load_policy", "mlp", "smile_weights"]
