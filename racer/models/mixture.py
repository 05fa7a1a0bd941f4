"""SMILe's stochastic mixture of students (seed 000; Ross and Bagnell 2010, Algorithm 4.1) and its checkpoint.

SMILe trains one student per iteration, each on the states its predecessor mixture visited, and mixes them:
after n iterations the driving policy is

    pi_n = (1 - alpha) pi_{n-1} + alpha pi^_n = (1 - alpha)^n pi* + sum_i alpha (1 - alpha)^(i - 1) pi^_(n + 1 - i)

(seed 000's Eq. 4, whose beta is SMILe's alpha, 0.2 in seed 000, with i counted back from the newest student:
the newest weighs alpha, each older one (1 - alpha) times the next). Without the expert the weights are renormalised to sum to 1 (what SMILe returns).
The mixture is stochastic: every call draws one member by its weight (torch's global generator, which the
run's or the race's seed sets) and acts as that student.

A checkpoint is a ``torch.save`` of ``{"format": "racer.mixture/1", "weights": [float, ...], "members":
[a student's payload (racer.models.student), ...]}``, the members oldest first; read with ``weights_only=True``
by :func:`load_policy`, which also reads a single student's checkpoint.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase

from racer.atomic import atomic_path
from racer.keys import ACTION, OBSERVATION
from racer.models.camera_student import CameraStudent
from racer.models.student import CAMERA_FORMAT, MIXTURE_FORMAT, Student, StudentPolicy, read_checkpoint
from racer.transforms.aids import AidsConfig


def smile_weights(n: int, alpha: float = 0.2, expert: bool = True) -> list[float]:
    """Seed 000's Eq. 4 after ``n`` >= 0 iterations: ``[w_expert, w_1, ..., w_n]`` with the students oldest first
    (``w_expert = (1 - alpha)^n``, student j of n weighs ``alpha (1 - alpha)^(n - j)``; they sum to 1); with
    ``expert=False`` the students' weights alone, renormalised (``n`` >= 1)."""
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"SMILe's alpha={alpha}: give the newest policy's share of the mixture, in (0, 1]")
    if n < (0 if expert else 1):
        raise ValueError(f"SMILe's weights after n={n} iterations: give n >= {0 if expert else 1}")
    students = [alpha * (1.0 - alpha) ** (n - j) for j in range(1, n + 1)]
    if expert:
        return [(1.0 - alpha) ** n] + students
    total = sum(students)
    return [w / total for w in students]


class Mixture:
    """Students (``members``, oldest first, one observation layout and one set of aids) mixed by ``weights``
    (one per member, >= 0, summing to 1)."""

    def __init__(self, members: list[Student], weights: list[float]) -> None:
        if not members or len(members) != len(weights):
            raise ValueError(f"a mixture of {len(members)} students with {len(weights)} weights: give one weight "
                             "per student, at least one")  # fmt: skip
        w = torch.as_tensor(weights, dtype=torch.float64)
        if not torch.isfinite(w).all() or (w < 0).any() or abs(float(w.sum()) - 1.0) > 1e-6:
            raise ValueError(f"mixture weights {list(weights)}: give finite weights >= 0 that sum to 1")
        first = members[0]
        for m in members[1:]:
            if m.observation != first.observation or m.aids != first.aids:
                raise ValueError("a mixture's students must read one observation and drive through one set of aids")
        self.members, self.weights = list(members), w.float()

    @property
    def observation(self):
        return self.members[0].observation

    @property
    def aids(self) -> dict | None:
        return self.members[0].aids

    def save(self, path: str | Path) -> None:
        """Write the checkpoint (the module docstring's format) atomically."""
        payload = {"format": MIXTURE_FORMAT, "weights": self.weights.tolist(),
                   "members": [m.payload() for m in self.members]}  # fmt: skip
        with atomic_path(Path(path)) as tmp:
            torch.save(payload, tmp)

    @classmethod
    def from_payload(cls, payload: dict, path: str | Path = "the checkpoint") -> Mixture:
        try:
            members = [Student.from_payload(p, path) for p in payload["members"]]
            return cls(members, list(payload["weights"]))
        except (KeyError, TypeError, AttributeError) as e:  # (AttributeError: a member that is no dict)
            raise ValueError(f"{path} is damaged or not a racer mixture checkpoint (its contents do not fit "
                             f"{MIXTURE_FORMAT!r}: {type(e).__name__})") from e


class MixturePolicy:
    """A :class:`Mixture` as a policy: each call draws a member by its weight (torch's global generator) and
    writes that student's ``"action"`` from ``"observation"``; no gradients. ``aids`` and ``observation`` are
    the members'; ``member`` the index drawn at the last call."""

    def __init__(self, mixture: Mixture) -> None:
        self.mixture = mixture
        for m in mixture.members:
            m.eval()
        self.aids = AidsConfig.from_dict(mixture.aids)
        self.observation = mixture.observation
        self.pass_side = None
        self.member: int | None = None

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        self.member = int(torch.multinomial(self.mixture.weights, 1))
        return td.set(ACTION, self.mixture.members[self.member](td.get(OBSERVATION)))


def load_policy(path: str | Path) -> StudentPolicy | MixturePolicy:
    """The policy of a student checkpoint (:class:`racer.models.StudentPolicy`; a camera student's too,
    :class:`racer.models.CameraStudent`) or of a SMILe mixture's (:class:`MixturePolicy`).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is damaged or neither kind of checkpoint (the message names it).
    """
    path = Path(path)
    payload = read_checkpoint(path)
    if payload.get("format") == MIXTURE_FORMAT:
        return MixturePolicy(Mixture.from_payload(payload, path))
    if payload.get("format") == CAMERA_FORMAT:
        return StudentPolicy(CameraStudent.from_payload(payload, path))
    return StudentPolicy(Student.from_payload(payload, path))


__all__ = ["Mixture", "MixturePolicy", "load_policy", "smile_weights"]
