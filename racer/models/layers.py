"""The layers every racer network is built of: seed 004's MLP (Table 4: LayerNorm and ReLU after every hidden
layer) and its trunk."""

from __future__ import annotations

from torch import nn

HIDDEN = (256, 256, 128)


def mlp(in_dim: int, out_dim: int, hidden: tuple[int, ...] = HIDDEN) -> nn.Sequential:
    """Linear layers with LayerNorm and ReLU after each hidden one; no output activation."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.LayerNorm(width), nn.ReLU()]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


def trunk(in_dim: int, hidden: tuple[int, ...] = HIDDEN) -> nn.Sequential:
    """:func:`mlp` to ``hidden[-1]`` features with LayerNorm and ReLU on its output too: the SAC actor's trunk."""
    net = mlp(in_dim, hidden[-1], hidden[:-1])
    net.append(nn.LayerNorm(hidden[-1]))
    net.append(nn.ReLU())
    return net


__all__ = ["HIDDEN", "mlp", "trunk"]
