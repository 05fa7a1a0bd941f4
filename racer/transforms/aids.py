"""Driving aids: a policy's 2-dim action to the five-field SCR command (seed 004, section 3.3).

The policy emits ``"action"`` = (steer, accel-brake) in [-1, 1]^2. The aids
turn it into ``("command", accel | brake | steer | clutch | gear)``:

- Eq. 1, accel/brake split: accel = a_ab * kappa for a_ab >= 0, else 0;
  brake = max(0, -a_ab).
- Eq. 2, traction control: sigma = (w_RL + w_RR) - (w_FL + w_FR) (rad/s, rear
  minus front wheel spin: the driven pair less the free one; a front-driven car
  reads front minus rear, a four-wheel-driven one all four wheels less what they
  would turn at the car's speed, 4 speedX / ``wheel_radius``);
  kappa = max(floor, sigma_0 / sigma) when sigma > sigma_0, else 1.
- Gearbox on engine speed: up above ``upshift_rpm``, down below
  ``downshift_rpm``, within [min_gear, max_gear]; from neutral or reverse it
  engages ``min_gear``. Thresholds are true engine rpm; the SCR ``rpm`` field
  is the engine's rad/s x 10 and is converted (``SCR_RPM_PER_RPM``).
- Launch assist: while speedX < ``launch_speed`` km/h and curLapTime <
  ``launch_time`` s, the steer is replaced by clip(-gain * trackPos, -max, max),
  steering toward the track axis (trackPos > 0 is left of it, steer > 0 left).
- Optional ABS: while braking above ``abs_min_speed``, a wheel whose surface
  speed (spin x ``wheel_radius``) lags the car by more than ``abs_slip`` of its
  speed scales the brake by ``abs_release``.

:class:`AidsConfig` is the one configuration every path (collection, training,
evaluation, scoring) builds its aids from; :func:`aids_command` is the pure
function (NumPy), :func:`apply_aids` its tensor form and :class:`DrivingAids`
the TorchRL transform around it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from racer.protocol import SCR_RPM_PER_RPM  # re-exported: SCR rpm field per engine rpm
from racer.keys import ACTION, COMMAND, SCR


DRIVEN = ("rear", "front", "all")


@dataclass(frozen=True)
class AidsConfig:
    """Every setting of the driving aids, with seed 004's values as defaults.

    Attributes:
        tcs_sigma0: driven-minus-free wheel spin (rad/s) where traction control starts (Eq. 2).
        driven: ``"rear"``, ``"front"`` or ``"all"``: the wheels the engine drives (traction control's sigma).
        tcs_floor: smallest throttle factor traction control applies.
        upshift_rpm, downshift_rpm: gearbox thresholds, true engine rpm.
        min_gear, max_gear: gear range the box uses (car1-ow1 has 7 forward ratios; seed 004's box used 6).
        launch_gain: centring steer per unit of trackPos.
        launch_max_steer: bound of the centring steer.
        launch_speed: km/h below which the launch assist may act.
        launch_time: s of curLapTime (from the green light) during which it may act.
        abs_enabled: switch the ABS on.
        abs_slip: wheel slip (fraction of the car's speed) that releases the brake.
        abs_release: factor applied to the brake on release.
        abs_min_speed: km/h below which the ABS stays off.
        wheel_radius: m, for the wheels' surface speed (car1-ow1: about 0.33).
    """

    tcs_sigma0: float = 5.0
    tcs_floor: float = 0.1
    driven: str = "rear"
    upshift_rpm: float = 17800.0
    downshift_rpm: float = 9000.0
    min_gear: int = 1
    max_gear: int = 6
    launch_gain: float = 0.30
    launch_max_steer: float = 0.4
    launch_speed: float = 40.0
    launch_time: float = 3.0
    abs_enabled: bool = False
    abs_slip: float = 0.2
    abs_release: float = 0.5
    abs_min_speed: float = 20.0
    wheel_radius: float = 0.33

    def __post_init__(self) -> None:
        if not self.downshift_rpm < self.upshift_rpm:
            raise ValueError(
                f"downshift_rpm={self.downshift_rpm} must be below upshift_rpm={self.upshift_rpm} (true engine rpm)"
            )
        if not 1 <= self.min_gear <= self.max_gear:
            raise ValueError(f"gear range [{self.min_gear}, {self.max_gear}] must satisfy 1 <= min_gear <= max_gear")
        if self.driven not in DRIVEN:
            raise ValueError(f"driven={self.driven!r} must be one of {DRIVEN} (the wheels the engine drives)")
        if not 0 < self.tcs_floor <= 1:
            raise ValueError(f"tcs_floor={self.tcs_floor} must lie in (0, 1]")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict | None) -> AidsConfig:
        """The inverse of :meth:`to_dict`; None (e.g. a checkpoint without aids) gives the defaults."""
        return cls().with_overrides(**(values or {}))

    def with_overrides(self, **overrides) -> AidsConfig:
        """A copy with ``overrides`` applied; an unknown name is an error that lists the known ones."""
        unknown = sorted(set(overrides) - {f.name for f in fields(self)})
        if unknown:
            raise ValueError(f"unknown driving-aids setting(s) {unknown}; known: {[f.name for f in fields(self)]}")
        return replace(self, **overrides)


# The aids compute in NumPy: on one car's handful of values a NumPy op costs a
# fraction of a torch op, and every path runs them once per tick. Fields are
# float32 arrays shaped ``batch + (n,)``, as under ``("scr", NAME)``.


def clip(x: np.ndarray, low: float, high: float) -> np.ndarray:
    """``x`` limited to [low, high] (cheaper than ``np.clip`` on a few values)."""
    return np.minimum(np.maximum(x, low), high)


def numpy_fields(scr: TensorDictBase, names) -> dict[str, np.ndarray]:
    """The named ``("scr", NAME)`` tensors of a (CPU) TensorDict as NumPy arrays, sharing their memory."""
    return {name: scr.get(name).detach().cpu().numpy() for name in names}


def traction_factor(wheel_spin: np.ndarray, cfg: AidsConfig, speed_x: np.ndarray | None = None) -> np.ndarray:
    """Eq. 2 from ``wheelSpinVel`` (shape ``batch + (4,)``, rad/s; front pair first, rear pair last) and, for a
    four-wheel-driven car, ``speedX`` (km/h, ``batch + (1,)``)."""
    front, rear = wheel_spin[..., 0:2].sum(-1, keepdims=True), wheel_spin[..., 2:4].sum(-1, keepdims=True)
    if cfg.driven == "rear":
        sigma = rear - front
    elif cfg.driven == "front":
        sigma = front - rear
    else:
        if speed_x is None:
            raise ValueError("traction control of a four-wheel-driven car needs speedX")
        sigma = front + rear - 4.0 * (speed_x / 3.6) / cfg.wheel_radius
    # sigma_0 / sigma as reciprocal times sigma_0: the rounding torch's scalar / tensor has, which the
    # recorded figures were measured with (true division moves lap times by a few ms)
    factor = np.maximum(np.reciprocal(np.maximum(sigma, 1e-6)) * cfg.tcs_sigma0, cfg.tcs_floor)
    return np.where(sigma > cfg.tcs_sigma0, factor, np.ones_like(sigma))


def gear_box(gear: np.ndarray, scr_rpm: np.ndarray, cfg: AidsConfig) -> np.ndarray:
    """Next gear (int64) from the current gear and the SCR rpm field, both shaped ``batch + (1,)``."""
    rpm = scr_rpm / SCR_RPM_PER_RPM
    g = np.rint(gear).astype(np.int64)
    up = (rpm > cfg.upshift_rpm) & (g < cfg.max_gear)
    down = (rpm < cfg.downshift_rpm) & (g > cfg.min_gear)
    g = np.where(up, g + 1, np.where(down, g - 1, g))
    return clip(g, cfg.min_gear, cfg.max_gear)


def launch_steer(steer: np.ndarray, scr: Mapping[str, np.ndarray], cfg: AidsConfig) -> np.ndarray:
    """The launch assist: centring steer while slow in the first seconds, else ``steer``."""
    active = (scr["speedX"] < cfg.launch_speed) & (scr["curLapTime"] < cfg.launch_time)
    centring = clip(-cfg.launch_gain * scr["trackPos"], -cfg.launch_max_steer, cfg.launch_max_steer)
    return np.where(active, centring, steer)


def abs_factor(brake: np.ndarray, scr: Mapping[str, np.ndarray], cfg: AidsConfig) -> np.ndarray:
    """Brake multiplier of the ABS (1 when off or not slipping)."""
    speed = scr["speedX"] / 3.6  # m/s
    surface = scr["wheelSpinVel"] * cfg.wheel_radius
    slip = ((speed - surface) / np.maximum(speed, 1e-3)).max(-1, keepdims=True)
    release = (brake > 0) & (scr["speedX"] > cfg.abs_min_speed) & (slip > cfg.abs_slip)
    return np.where(release, np.full_like(brake, cfg.abs_release), np.ones_like(brake))


def aids_command(action: np.ndarray, scr: Mapping[str, np.ndarray], cfg: AidsConfig) -> dict[str, np.ndarray]:
    """The SCR command for ``action`` (float32, ``batch + (2,)``: steer, accel-brake) given the raw
    fields ``scr`` (a mapping of NumPy arrays). Returns float32 ``accel``, ``brake``, ``steer``,
    ``clutch`` and int64 ``gear``, each shaped ``batch + (1,)``."""
    action = clip(action, -1.0, 1.0)
    steer, ab = action[..., 0:1], action[..., 1:2]
    accel = np.where(ab >= 0, ab * traction_factor(scr["wheelSpinVel"], cfg, scr["speedX"]).astype(ab.dtype), np.zeros_like(ab))
    brake = np.maximum(-ab, 0.0)
    if cfg.abs_enabled:
        brake = brake * abs_factor(brake, scr, cfg).astype(brake.dtype)
    return {
        "accel": accel,
        "brake": brake,
        "steer": launch_steer(steer, scr, cfg).astype(steer.dtype),
        "clutch": np.zeros_like(accel),
        "gear": gear_box(scr["gear"], scr["rpm"], cfg),
    }


AIDS_FIELDS = ("wheelSpinVel", "speedX", "curLapTime", "trackPos", "gear", "rpm")


def apply_aids(action: torch.Tensor, scr: TensorDictBase, cfg: AidsConfig) -> dict[str, torch.Tensor]:
    """:func:`aids_command` on tensors: ``action`` (``batch + (2,)``) and the ``("scr", ...)`` TensorDict
    (CPU) in, float32 ``accel``, ``brake``, ``steer``, ``clutch`` and int64 ``gear`` tensors out."""
    command = aids_command(action.detach().cpu().to(torch.float32).numpy(), numpy_fields(scr, AIDS_FIELDS), cfg)
    return {name: torch.from_numpy(value) for name, value in command.items()}


class DrivingAids(Transform):
    """TorchRL transform: the policy's ``"action"`` (2-dim) becomes the env's ``("command", ...)``.

    An inverse (action-side) transform: before each step it reads ``"action"``
    and the current raw fields ``("scr", ...)`` and writes the command. The
    transformed env's action spec is ``"action"``: Bounded(-1, 1, batch + (2,)).
    ``config`` may be a sequence with one AidsConfig per car of a race env (batch
    ``(cars,)``): car ``i`` drives through ``config[i]``, so policies trained
    through different aids share a race.
    """

    def __init__(self, config: AidsConfig | Sequence[AidsConfig] | None = None) -> None:
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[ACTION], out_keys_inv=[ACTION])
        self.config = tuple(config) if isinstance(config, (list, tuple)) else (config or AidsConfig())

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(ACTION, None)
        if action is None:
            raise KeyError(f"DrivingAids needs the policy's {ACTION!r} (steer, accel-brake) in [-1, 1]^2")
        want = tuple(tensordict.batch_size) + (2,)
        if tuple(action.shape) != want:
            raise ValueError(
                f"the policy's {ACTION!r} has shape {tuple(action.shape)}; the env's action spec is {want} "
                "(steer, accel-brake in [-1, 1]; values beyond are clamped)"
            )
        if not torch.isfinite(action).all():
            raise ValueError(f"the policy's {ACTION!r} holds a non-finite value: {action.tolist()}")
        scr = tensordict.get(SCR, None)
        if scr is None:
            raise KeyError(
                f"DrivingAids reads the tick's raw fields {SCR!r} beside {ACTION!r}; step the TensorDict the env "
                "returned (from reset() or the last step), with the action set on it"
            )
        if isinstance(self.config, AidsConfig):
            command = apply_aids(action, scr, self.config)
        else:
            if tensordict.batch_size[:1] != (len(self.config),):
                raise ValueError(f"DrivingAids holds the aids of {len(self.config)} cars; the env's batch is "
                                 f"{tuple(tensordict.batch_size)} (give one AidsConfig per car of the race)")  # fmt: skip
            cars = [apply_aids(action[i], scr[i], cfg) for i, cfg in enumerate(self.config)]
            command = {name: torch.stack([car[name] for car in cars]) for name in cars[0]}
        for name, value in command.items():
            tensordict.set((COMMAND, name), value)
        return tensordict

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        batch = input_spec.shape
        input_spec["full_action_spec"] = Composite(
            {ACTION: Bounded(-1.0, 1.0, shape=batch + (2,), dtype=torch.float32)}, shape=batch
        )
        return input_spec
