"""The distilled student network of seed 004 (Table 4) and its checkpoint format.

    32 -> 256 -> 256 -> 128 -> 2, LayerNorm and ReLU after every hidden layer, tanh output
    (108,674 parameters for a 32-dim input).

A checkpoint is a ``torch.save`` of ``{"format": "racer.student/1", "obs_dim": int,
"hidden": [int, ...], "state_dict": {...}, "aids": {...} | None, "preview": [m, ...], "lap_clock": bool,
"opponent_encoding": str, "opponent_motion": bool}``,
loaded with ``weights_only=True``. ``aids`` holds the driving aids' settings the student
was trained through (an ``AidsConfig`` as a dict), ``preview`` the track
preview's distances of its observation (``transforms.preview``; empty: Table 1
alone), ``lap_clock`` whether it reads Table 1's indices 29 and 30
(``transforms.lap_clock``) and ``opponent_encoding`` how its stage-2 observation
carries the opponent sectors (``transforms.opponent_encoding``; a checkpoint
without it reads ``"linear"``, Table 1's) and ``opponent_motion`` whether it
also reads their closing speeds (``transforms.opponent_motion``; without it,
False): evaluation and residual training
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
from racer.models.expand import OPPONENT_COLUMNS, WidenedLinear, widen_inputs
from racer.transforms.aids import AidsConfig
from racer.transforms.observation import SIZES, check_opponent_encoding, observation_size

FORMAT = "racer.student/1"
HIDDEN = (256, 256, 128)


def mlp(in_dim: int, out_dim: int, hidden: tuple[int, ...] = HIDDEN) -> nn.Sequential:
    """Linear layers with LayerNorm and ReLU after each hidden one; no output activation."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.LayerNorm(width), nn.ReLU()]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class Student(nn.Module):
    """Observation (``batch + (obs_dim,)``) to action (``batch + (2,)``, in [-1, 1] through tanh)."""

    def __init__(self, obs_dim: int = 32, hidden: tuple[int, ...] = HIDDEN, aids: dict | None = None,
                 preview: tuple[float, ...] = (), lap_clock: bool = True,
                 opponent_encoding: str = "linear", opponent_motion: bool = False) -> None:  # fmt: skip
        super().__init__()
        self.obs_dim, self.hidden = obs_dim, tuple(hidden)
        self.aids = aids  # the AidsConfig (as a dict) of the data it learnt from
        self.preview = tuple(float(d) for d in preview)  # m, the track preview's distances in its observation
        self.lap_clock = bool(lap_clock)  # whether its observation's indices 29 and 30 are live
        self.opponent_encoding = check_opponent_encoding(opponent_encoding)  # how stage 2 carries the sectors
        self.opponent_motion = bool(opponent_motion)  # whether it reads the sectors' closing speeds too
        if self._fitting_stage() is None:
            motion = " and the opponents' motion" if self.opponent_motion else ""
            raise ValueError(f"a student of {obs_dim} inputs with a {len(self.preview)}-value preview{motion} reads no "
                             f"stage of Table 1 ({SIZES})")  # fmt: skip
        self.net = mlp(obs_dim, 2, self.hidden)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(observation))

    @property
    def stage(self) -> int:
        """The stage of Table 1 its observation is (1: 32 values, 2: 68), before any opponents' motion and preview."""
        return self._fitting_stage()

    def _fitting_stage(self) -> int | None:
        """The stage whose observation, with this student's motion and preview, has ``obs_dim`` values (None: none)."""
        fits = [stage for stage in SIZES if (stage == 2 or not self.opponent_motion)
                and observation_size(stage, self.preview, self.opponent_motion) == self.obs_dim]  # fmt: skip
        return fits[0] if fits else None

    def to_stage2(self, opponent_encoding: str = "linear") -> Student:
        """A copy that reads stage 2's observation (the opponent sectors inserted at index 32 under
        ``opponent_encoding``, zero weights: :mod:`racer.models.expand`); on an empty track it acts exactly as this
        stage-1 student does."""
        if self.stage != 1:
            raise ValueError(f"this student reads stage {self.stage} already; only a stage-1 student is widened")
        out = copy.deepcopy(self)
        widen_inputs(out.net)
        out.obs_dim += OPPONENT_COLUMNS
        out.opponent_encoding = check_opponent_encoding(opponent_encoding)
        return out

    def _plain_state_dict(self) -> dict:
        """The state dict of a plain :func:`mlp` (a widened first layer merged into one Linear)."""
        if not isinstance(self.net[0], WidenedLinear):
            return self.state_dict()
        net = copy.deepcopy(self.net)
        net[0] = net[0].merged()
        return {f"net.{k}": v for k, v in net.state_dict().items()}

    def save(self, path: str | Path) -> None:
        """Write the checkpoint atomically (a temporary file, fsynced, renamed into place). A widened student
        (:meth:`to_stage2`) is saved as a plain one of its input size (the same function up to float rounding)."""
        payload = {
            "format": FORMAT, "obs_dim": self.obs_dim, "hidden": list(self.hidden), "state_dict": self._plain_state_dict(),
            "aids": self.aids, "preview": list(self.preview), "lap_clock": self.lap_clock,
            "opponent_encoding": self.opponent_encoding, "opponent_motion": self.opponent_motion,
        }  # fmt: skip
        with atomic_path(Path(path)) as tmp:
            torch.save(payload, tmp)

    @classmethod
    def load(cls, path: str | Path) -> Student:
        """Read a checkpoint written by :meth:`save` (``weights_only=True``).

        Raises:
            FileNotFoundError: no file at ``path``.
            ValueError: the file is damaged or not a racer student checkpoint (the message names it).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no student checkpoint at {path}")
        damaged = (f"{path} is damaged or not a racer student checkpoint; give a student.pt written by "
                   "racer.train +exp=bc|dagger|da_rb (or Student.save)")  # fmt: skip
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
        if not isinstance(payload, dict) or payload.get("format") != FORMAT:
            raise ValueError(f"{path} is not a racer student checkpoint (expected format {FORMAT!r})")
        try:
            model = cls(payload["obs_dim"], tuple(payload["hidden"]), payload.get("aids"), tuple(payload.get("preview", ())),
                        payload.get("lap_clock", True), payload.get("opponent_encoding", "linear"),
                        payload.get("opponent_motion", False))  # fmt: skip
            model.load_state_dict(payload["state_dict"])
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise ValueError(f"{damaged} (its contents do not fit the format {FORMAT!r}: {type(e).__name__})") from e
        return model.eval()


class StudentPolicy:
    """A :class:`Student` as a policy: reads ``"observation"``, writes ``"action"``, no gradients.

    ``aids`` are the driving aids it was trained through; ``stage``, ``preview`` (m; empty: none),
    ``lap_clock``, ``opponent_encoding`` and ``opponent_motion`` its observation's settings
    (:class:`racer.transforms.TransformsConfig`).
    """

    def __init__(self, model: Student) -> None:
        self.model = model.eval()
        self.aids = AidsConfig.from_dict(model.aids)
        self.preview = list(model.preview)
        self.lap_clock = model.lap_clock
        self.opponent_encoding = model.opponent_encoding
        self.opponent_motion = model.opponent_motion
        self.stage = model.stage

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        return td.set(ACTION, self.model(td.get(OBSERVATION)))
