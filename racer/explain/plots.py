"""The figures of ``python -m racer.explain``, each written atomically.

- :func:`beam_map`: the range finders' attribution weights as a heatmap (beam angle x distance along the
  lap) beside the lap on the track map (x-y from the track model), coloured by the weighted beam deviance;
- :func:`frame_bars`: one frame's attribution per named input;
- :func:`deviance_plot`: the deviance's distribution over the lap's frames (histogram and boxplot).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from racer.explain import ANGLES

__all__ = ["beam_map", "deviance_plot", "frame_bars"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    from racer.atomic import atomic_path

    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format="png")
    _plt().close(fig)
    return Path(path)


def beam_map(s: np.ndarray, weights: np.ndarray, deviance: np.ndarray, path: Path, model=None,
             title: str = "") -> Path:  # fmt: skip
    """Heatmap of ``weights`` (``(n, 19)``) against ``s`` (m along the lap) and, with a
    :class:`racer.track.TrackModel`, the lap's frames on its centre line coloured by ``deviance`` (deg)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2 if model is not None else 1, figsize=(13 if model is not None else 8, 4.5),
                             gridspec_kw={"width_ratios": [1.6, 1]} if model is not None else None, squeeze=False)  # fmt: skip
    ax = axes[0, 0]
    order = np.argsort(s)
    mesh = ax.pcolormesh(s[order], ANGLES, np.nan_to_num(weights[order]).T, shading="nearest", cmap="magma")
    fig.colorbar(mesh, ax=ax, label="attribution weight")
    ax.set(xlabel="distance along the lap, m", ylabel="range finder angle, deg (negative: left)", title=title)
    if model is not None:
        ax = axes[0, 1]
        x, y = model.centre_line()
        ax.plot(np.append(x, x[0]), np.append(y, y[0]), color="0.8", lw=6, zorder=0)
        at = (np.asarray(s) % model.length) / model.step
        px, py = np.interp(at, np.arange(len(x)), x), np.interp(at, np.arange(len(y)), y)
        dots = ax.scatter(px, py, c=deviance, s=4, cmap="viridis")
        fig.colorbar(dots, ax=ax, label="weighted beam deviance, deg")
        ax.set_aspect("equal")
        ax.set(title=f"{model.name}: deviance along the lap", xticks=[], yticks=[])
    return _save(fig, path)


def frame_bars(names: list[str], values: np.ndarray, path: Path, title: str = "") -> Path:
    """One frame's attribution per input (``values`` ``(obs_dim,)``), as horizontal bars."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 0.22 * len(names) + 1.2))
    ax.barh(range(len(names)), values, color=["C3" if v < 0 else "C0" for v in values])
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.invert_yaxis()
    ax.axvline(0, color="k", lw=0.5)
    ax.set(xlabel="attribution", title=title)
    return _save(fig, path)


def deviance_plot(deviance: np.ndarray, path: Path, title: str = "") -> Path:
    """Histogram and boxplot of the finite deviances (deg)."""
    plt = _plt()
    d = np.asarray(deviance)[np.isfinite(deviance)]
    fig, (h, b) = plt.subplots(1, 2, figsize=(9, 3.5), gridspec_kw={"width_ratios": [3, 1]})
    h.hist(d, bins=40, color="C0")
    h.set(xlabel="weighted beam deviance, deg", ylabel="frames", title=title)
    b.boxplot(d)
    b.set(xticks=[], ylabel="deg")
    return _save(fig, path)
