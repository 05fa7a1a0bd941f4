"""Networks: the MLP trunk with LayerNorm and the distilled student."""

from racer.models.student import Student, StudentPolicy, mlp

__all__ = ["Student", "StudentPolicy", "mlp"]
