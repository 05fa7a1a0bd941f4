"""Curriculum by input-layer expansion: a stage-1 network (Table 1's 32 values, plus any preview) reads stage 2's
68 (the 36 opponent sectors inserted at index 32) and, on an empty track, acts exactly as before.

:class:`WidenedLinear` is a network's first layer with the new input columns
beside the old ones: ``y = old(x without the new columns) + new(x's new
columns)``, ``new`` zero-initialised. ``new``'s output is exactly 0 for any
finite input, and ``old`` sees the same values as before, so the widened
network's output equals the old one's to the last bit (a plain Linear with the
zero columns merged in would not: a longer dot product may round differently).
Fine-tuning trains both parts; :meth:`WidenedLinear.merged` gives the plain
Linear of the same function (for checkpoints).

:func:`widen_inputs` widens the first Linear of any network in place (a
student's trunk, a SAC or residual actor's, a critic's, whose input is the
observation followed by the action).
"""

from __future__ import annotations

import torch
from torch import nn

from racer.transforms.observation import SIZES

#: Where stage 2's opponent sectors sit in the observation, and how many there are.
OPPONENTS_AT = SIZES[1]
OPPONENT_COLUMNS = SIZES[2] - SIZES[1]


class WidenedLinear(nn.Module):
    """A Linear layer of ``old.in_features + count`` inputs whose columns ``at .. at + count - 1`` are new.

    Input ``(..., old.in_features + count)``, output ``(..., old.out_features)``. The new columns' weights start
    at zero (``new``, no bias), so at first the output is ``old``'s on the other columns, bit for bit.
    """

    def __init__(self, old: nn.Linear, at: int = OPPONENTS_AT, count: int = OPPONENT_COLUMNS) -> None:
        super().__init__()
        if not 0 <= at <= old.in_features:
            raise ValueError(f"at={at}: the new columns must go within the layer's {old.in_features} inputs")
        self.old, self.at, self.count = old, at, count
        self.new = nn.Linear(count, old.out_features, bias=False)
        nn.init.zeros_(self.new.weight)
        self.in_features, self.out_features = old.in_features + count, old.out_features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a, b = self.at, self.at + self.count
        kept = torch.cat([x[..., :a], x[..., b:]], dim=-1) if b < x.shape[-1] else x[..., :a]
        return self.old(kept) + self.new(x[..., a:b])

    def merged(self) -> nn.Linear:
        """The plain Linear of the same function (the same output up to float rounding)."""
        out = nn.Linear(self.in_features, self.out_features, bias=self.old.bias is not None)
        with torch.no_grad():
            w = self.old.weight
            out.weight.copy_(torch.cat([w[:, : self.at], self.new.weight, w[:, self.at :]], dim=1))
            if self.old.bias is not None:
                out.bias.copy_(self.old.bias)
        return out


def widen_inputs(net: nn.Module, at: int = OPPONENTS_AT, count: int = OPPONENT_COLUMNS) -> nn.Module:
    """Replace the first ``nn.Linear`` of ``net`` (in module order) by a :class:`WidenedLinear`; returns ``net``.

    Raises ValueError when ``net`` has no Linear layer.
    """
    for name, module in net.named_modules():  # preorder: the first Linear is the input layer
        if isinstance(module, WidenedLinear):
            raise ValueError("the network's first layer is widened already")
        if isinstance(module, nn.Linear):
            if not name:
                raise ValueError("net is a bare Linear: widen the network that holds it, or use WidenedLinear")
            parent, _, attr = name.rpartition(".")
            setattr(net.get_submodule(parent) if parent else net, attr, WidenedLinear(module, at, count))
            return net
    raise ValueError(f"{type(net).__name__} has no Linear layer to widen")


def empty_track_columns(obs: torch.Tensor, at: int = OPPONENTS_AT, count: int = OPPONENT_COLUMNS) -> torch.Tensor:
    """Stage-1 observations ``(..., n)`` as stage 2 reads them on an empty track: ``count`` columns of 1.0 (every
    opponent sector at its 200 m range, / 200) inserted at ``at``."""
    ones = torch.ones(*obs.shape[:-1], count, dtype=obs.dtype)
    return torch.cat([obs[..., :at], ones, obs[..., at:]], dim=-1)


__all__ = ["OPPONENTS_AT", "OPPONENT_COLUMNS", "WidenedLinear", "empty_track_columns", "widen_inputs"]
