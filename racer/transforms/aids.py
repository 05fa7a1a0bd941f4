"""Driving aids: a policy's 2-dim action to the five-field SCR command (seed 004, section 3.3).

The policy emits ``"action"`` = (steer, accel-brake) in [-1, 1]^2. The aids
turn it into ``("command", accel | brake | steer | clutch | gear)``:

- Eq. 1, accel/brake split: accel = a_ab * kappa for a_ab >= 0, else 0;
  brake = max(0, -a_ab).
- Eq. 2, traction control: sigma = (w_RL + w_RR) - (w_FL + w_FR) (rad/s, rear
  minus front wheel spin); kappa = max(floor, sigma_0 / sigma) when
  sigma > sigma_0, else 1.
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
evaluation, scoring) builds its aids from; :func:`apply_aids` is the pure
function and :class:`DrivingAids` the TorchRL transform around it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from racer.keys import COMMAND, SCR

#: SCR rpm field per engine rpm: the field is rad/s x 10 (idle 5,000 rpm reads 5,236).
SCR_RPM_PER_RPM = 2.0 * math.pi / 60.0 * 10.0
ACTION = "action"


@dataclass(frozen=True)
class AidsConfig:
    """Every setting of the driving aids, with seed 004's values as defaults.

    Attributes:
        tcs_sigma0: rear-minus-front wheel spin (rad/s) where traction control starts (Eq. 2).
        tcs_floor: smallest throttle factor traction control applies.
        upshift_rpm, downshift_rpm: gearbox thresholds, true engine rpm.
        min_gear, max_gear: gear range the box uses (SCR accepts -1 .. 6 for car1-ow1 in practice).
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


def traction_factor(wheel_spin: torch.Tensor, cfg: AidsConfig) -> torch.Tensor:
    """Eq. 2 from ``wheelSpinVel`` (shape ``batch + (4,)``, rad/s; front pair first, rear pair last)."""
    sigma = wheel_spin[..., 2:4].sum(-1, keepdim=True) - wheel_spin[..., 0:2].sum(-1, keepdim=True)
    factor = (cfg.tcs_sigma0 / sigma.clamp(min=1e-6)).clamp(min=cfg.tcs_floor)
    return torch.where(sigma > cfg.tcs_sigma0, factor, torch.ones_like(sigma))


def gear_box(gear: torch.Tensor, scr_rpm: torch.Tensor, cfg: AidsConfig) -> torch.Tensor:
    """Next gear (int64) from the current gear and the SCR rpm field, both shaped ``batch + (1,)``."""
    rpm = scr_rpm / SCR_RPM_PER_RPM
    g = gear.round().long()
    up = (rpm > cfg.upshift_rpm) & (g < cfg.max_gear)
    down = (rpm < cfg.downshift_rpm) & (g > cfg.min_gear)
    g = torch.where(up, g + 1, torch.where(down, g - 1, g))
    return g.clamp(cfg.min_gear, cfg.max_gear)


def launch_steer(steer: torch.Tensor, scr: TensorDictBase, cfg: AidsConfig) -> torch.Tensor:
    """The launch assist: centring steer while slow in the first seconds, else ``steer``."""
    active = (scr.get("speedX") < cfg.launch_speed) & (scr.get("curLapTime") < cfg.launch_time)
    centring = (-cfg.launch_gain * scr.get("trackPos")).clamp(-cfg.launch_max_steer, cfg.launch_max_steer)
    return torch.where(active, centring, steer)


def abs_factor(brake: torch.Tensor, scr: TensorDictBase, cfg: AidsConfig) -> torch.Tensor:
    """Brake multiplier of the ABS (1 when off or not slipping)."""
    speed = scr.get("speedX") / 3.6  # m/s
    surface = scr.get("wheelSpinVel") * cfg.wheel_radius
    slip = ((speed - surface) / speed.clamp(min=1e-3)).amax(-1, keepdim=True)
    release = (brake > 0) & (scr.get("speedX") > cfg.abs_min_speed) & (slip > cfg.abs_slip)
    return torch.where(release, torch.full_like(brake, cfg.abs_release), torch.ones_like(brake))


def apply_aids(action: torch.Tensor, scr: TensorDictBase, cfg: AidsConfig) -> dict[str, torch.Tensor]:
    """The SCR command for ``action`` (``batch + (2,)``: steer, accel-brake) given the raw fields ``scr``.

    Returns float32 ``accel``, ``brake``, ``steer``, ``clutch`` and int64
    ``gear``, each shaped ``batch + (1,)``.
    """
    action = action.clamp(-1.0, 1.0)
    steer, ab = action[..., 0:1], action[..., 1:2]
    accel = torch.where(ab >= 0, ab * traction_factor(scr.get("wheelSpinVel"), cfg), torch.zeros_like(ab))
    brake = (-ab).clamp(min=0.0)
    if cfg.abs_enabled:
        brake = brake * abs_factor(brake, scr, cfg)
    return {
        "accel": accel,
        "brake": brake,
        "steer": launch_steer(steer, scr, cfg),
        "clutch": torch.zeros_like(accel),
        "gear": gear_box(scr.get("gear"), scr.get("rpm"), cfg),
    }


class DrivingAids(Transform):
    """TorchRL transform: the policy's ``"action"`` (2-dim) becomes the env's ``("command", ...)``.

    An inverse (action-side) transform: before each step it reads ``"action"``
    and the current raw fields ``("scr", ...)`` and writes the command. The
    transformed env's action spec is ``"action"``: Bounded(-1, 1, batch + (2,)).
    """

    def __init__(self, config: AidsConfig | None = None) -> None:
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[ACTION], out_keys_inv=[ACTION])
        self.config = config or AidsConfig()

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(ACTION, None)
        if action is None:
            raise KeyError(f"DrivingAids needs the policy's {ACTION!r} (steer, accel-brake) in [-1, 1]^2")
        if not torch.isfinite(action).all():
            raise ValueError(f"the policy's {ACTION!r} holds a non-finite value: {action.tolist()}")
        for name, value in apply_aids(action, tensordict.get(SCR), self.config).items():
            tensordict.set((COMMAND, name), value)
        return tensordict

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        batch = input_spec.shape
        input_spec["full_action_spec"] = Composite(
            {ACTION: Bounded(-1.0, 1.0, shape=batch + (2,), dtype=torch.float32)}, shape=batch
        )
        return input_spec
