"""Networks: the MLP trunk with LayerNorm, the distilled student and SMILe's mixture of students."""

from racer.models.mixture import Mixture, MixturePolicy, load_policy, smile_weights
from racer.models.student import Student, StudentPolicy, mlp

__all__ = ["Mixture", "MixturePolicy", "Student", "StudentPolicy", "load_policy", "mlp", "smile_weights"]
