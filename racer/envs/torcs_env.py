"""``TorcsEnv``: a TorchRL environment over one real headless TORCS instance.

Keys (batch size ``[]``; every leaf has shape ``(n,)``):

Observation
    ``("scr", NAME)``      raw SCR sensor fields, float32, in the standard
                           server's units (see ``protocol.SENSOR_FIELDS``):
                           angle (1, rad), curLapTime (1, s), damage (1),
                           distFromStart (1, m), distRaced (1, m), fuel (1, l),
                           gear (1), lastLapTime (1, s), opponents (36, m),
                           racePos (1), rpm (1, engine rad/s x 10), speedX/Y/Z
                           (1 each, km/h), track (19, m), trackPos (1),
                           wheelSpinVel (4, rad/s), z (1, m), focus (5, m).
    ``"end_reason"``       int64 (1): :class:`EndReason` code, 0 while running.
    ``"stale_ticks"``      int64 (1): ticks the server simulated on a stale
                           command during this step (always 0 when synchronous).
    ``"lap_time"``         float32 (1): seconds of the lap completed at this
                           step, 0 otherwise.
Per-episode totals (laps, best lap, stale ticks, return) come from the
:class:`racer.transforms.EpisodeStats` transform.
Action (the SCR command)
    ``("command", "accel")``, ``"brake"``, ``"clutch"``: float32 in [0, 1];
    ``("command", "steer")``: float32 in [-1, 1], +1 full left;
    ``("command", "gear")``: int64 in [-1, 7]. Optionally
    ``("command", "focus")``: degrees in [-90, 90] to ask for focus beams.
Reward ``"reward"`` (1): seed 004's Eq. 3-4 (:mod:`racer.envs.reward`).
Done ``"done"``, ``"terminated"``, ``"truncated"`` (1): failures terminate,
time limits and the end of the race truncate (:mod:`racer.envs.termination`).

A policy's 2-dim action reaches the command through the driving-aids transform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from racer.envs.reward import reward as compute_reward
from racer.envs.termination import EndReason, TerminationConfig, TerminationTracker
from racer.envs.torcs import protocol
from racer.envs.torcs.client import RaceOver, ScrClient, ServerLost
from racer.envs.torcs.instance import SYNC, RaceConfig, TorcsCrashed, TorcsInstance

COMMAND_FIELDS = ("accel", "brake", "steer", "clutch", "gear")
_SIZES = list(protocol.SENSOR_FIELDS.values())
_NAMES = list(protocol.SENSOR_FIELDS)
_BOUNDS = {"angle": (-math.pi, math.pi), "track": (-1.0, 200.0), "opponents": (0.0, 200.0), "focus": (-1.0, 200.0)}


@dataclass
class TorcsEnvConfig:
    """Everything a :class:`TorcsEnv` needs.

    Attributes:
        race: the race (track, car, laps, fuel/damage factors, opponents).
        port: UDP port of the SCR driver; distinct per instance.
        timeout_us: server reply timeout, µs of wall time; 0 = synchronous
            (training default), 10000 = league conditions.
        bind: address the server binds.
        termination: thresholds of the episode-ending predicates.
        on_crash: ``"raise"`` stops with :class:`TorcsCrashed`; ``"restart"``
            ends the episode (SERVER_LOST) and starts TORCS again at reset.
        server_timeout: s without a message before the server counts as lost.
        angles: the 19 range-finder angles, degrees, negative to the left.
    """

    race: RaceConfig = field(default_factory=RaceConfig)
    port: int = 3001
    timeout_us: int = SYNC
    bind: str = "127.0.0.1"
    termination: TerminationConfig = field(default_factory=TerminationConfig)
    on_crash: str = "raise"
    server_timeout: float = 2.0
    angles: tuple[float, ...] = protocol.DEFAULT_ANGLES


_REWARD_FIELDS = {name: protocol.SENSOR_SLICES[name] for name in ("angle", "damage", "distRaced", "speedX", "track", "trackPos")}


def _reward_view(flat: np.ndarray) -> dict[str, np.ndarray]:
    """The fields the reward reads, as views of a flat sensor vector."""
    return {name: flat[s] for name, s in _REWARD_FIELDS.items()}


def _scalar(spec_cls, dtype, **kw):
    return spec_cls(shape=(1,), dtype=dtype, **kw)


class TorcsEnv(EnvBase):
    """TorchRL environment over real headless TORCS; see the module docstring for keys.

    Args:
        config: a :class:`TorcsEnvConfig`; keyword arguments override its fields
            (``TorcsEnv(port=3002, timeout_us=10000)``).

    TORCS starts lazily at the first ``reset()``; ``close()`` stops it.
    ``reset()`` restarts the race at the grid (same first observation every time).
    """

    def __init__(self, config: TorcsEnvConfig | None = None, **overrides) -> None:
        super().__init__(device="cpu", batch_size=torch.Size([]))
        cfg = config or TorcsEnvConfig()
        for k, v in overrides.items():
            if not hasattr(cfg, k):
                raise TypeError(f"TorcsEnv got an unknown option {k!r}; options: {list(TorcsEnvConfig.__annotations__)}")
            setattr(cfg, k, v)
        if cfg.on_crash not in ("raise", "restart"):
            raise ValueError(f"on_crash={cfg.on_crash!r}: use 'raise' or 'restart'")
        self.config = cfg
        self.instance = TorcsInstance(race=cfg.race, port=cfg.port, timeout_us=cfg.timeout_us, bind=cfg.bind)
        self.client: ScrClient | None = None
        self.tracker = TerminationTracker(cfg.termination)
        self._in_race = False
        self._make_specs()

    # -- specs ---------------------------------------------------------------

    def _make_specs(self) -> None:
        scr = {}
        for name, n in protocol.SENSOR_FIELDS.items():
            if name in _BOUNDS:
                scr[name] = Bounded(*_BOUNDS[name], shape=(n,), dtype=torch.float32)
            else:
                scr[name] = Unbounded(shape=(n,), dtype=torch.float32)
        self.observation_spec = Composite(
            scr=Composite(scr),
            end_reason=_scalar(Unbounded, torch.int64),
            stale_ticks=_scalar(Unbounded, torch.int64),
            lap_time=_scalar(Unbounded, torch.float32),
        )
        unit = dict(shape=(1,), dtype=torch.float32)
        self.action_spec = Composite(
            command=Composite(
                accel=Bounded(0.0, 1.0, **unit),
                brake=Bounded(0.0, 1.0, **unit),
                steer=Bounded(-1.0, 1.0, **unit),
                clutch=Bounded(0.0, 1.0, **unit),
                gear=Bounded(-1, 7, shape=(1,), dtype=torch.int64),
            )
        )
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
        )

    # -- lifecycle -----------------------------------------------------------

    def _connect(self) -> np.ndarray:
        """Start (or restart) TORCS and identify; returns the first sensor vector."""
        if self.instance.running:
            self.instance.restart_process()
        else:
            self.instance.start()
        if self.client is None:
            host = "127.0.0.1" if self.config.bind in ("0.0.0.0", "") else self.config.bind
            self.client = ScrClient(
                self.config.port, host, angles=self.config.angles, server_timeout=self.config.server_timeout
            )
        try:
            return self.client.identify(deadline=10.0)
        except ServerLost as e:
            self.instance.check_health()  # a precise error when TORCS died (busy port, bad race)
            raise TorcsCrashed(f"{e}; TORCS log {self.instance.log_path}:\n{self.instance.log_tail()}") from None

    def _new_race(self) -> np.ndarray:
        if self.client is None or not self.instance.running:
            return self._connect()
        try:
            if self._in_race:
                return self.client.restart()
            return self.client.identify(deadline=2.0)  # the next race of the file waits for us
        except ServerLost:
            return self._connect()  # the race file ran out of races, or TORCS died between episodes

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        flat = self._new_race()
        self._in_race = True
        self.tracker.reset()
        self._obs = flat.copy()
        self._prev_steer = 0.0
        return self._output(self._obs, EndReason.NONE, reward=None, lap_time=0.0, stale=0)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cmd = self._command(tensordict)
        prev = self._obs
        stale_before = self.client.stale_ticks
        try:
            flat = self.client.exchange(cmd)
        except RaceOver:
            self._in_race = False
            return self._output(prev, EndReason.RACE_OVER, reward=0.0, lap_time=0.0, stale=0)
        except ServerLost as e:
            self._in_race = False
            if self.config.on_crash == "raise":
                raise TorcsCrashed(
                    f"{e}. TORCS log {self.instance.log_path}:\n{self.instance.log_tail()}\n"
                    "Pass on_crash='restart' to end the episode and restart TORCS instead."
                ) from None
            return self._output(prev, EndReason.SERVER_LOST, reward=0.0, lap_time=0.0, stale=0)
        cur = flat.copy()
        stale = self.client.stale_ticks - stale_before
        f = protocol.SENSOR_SLICES
        lap_time = None
        if cur[f["curLapTime"]][0] < prev[f["curLapTime"]][0] and cur[f["lastLapTime"]][0] > 0:
            lap_time = float(cur[f["lastLapTime"]][0])
        r = compute_reward(_reward_view(cur), _reward_view(prev), cmd.steer, self._prev_steer, lap_time)
        reason = self.tracker.update(
            cur[f["trackPos"]][0], cur[f["angle"]][0], cur[f["damage"]][0], cur[f["distRaced"]][0]
        )
        self._obs = cur
        self._prev_steer = cmd.steer
        return self._output(cur, reason, reward=r, lap_time=lap_time or 0.0, stale=stale)

    def _command(self, td: TensorDictBase) -> protocol.Command:
        command = td.get("command", None)
        if command is None:
            raise KeyError(
                f"the action lacks the 'command' entry; TorcsEnv takes the SCR command {COMMAND_FIELDS} under "
                "'command' (use the driving-aids transform to map a 2-dim policy action to it)"
            )
        values = {}
        for name in COMMAND_FIELDS:
            v = command.get(name, None)
            if v is None:
                raise KeyError(f"the action lacks ('command', {name!r}); TorcsEnv needs all of {COMMAND_FIELDS}")
            x = v.item()
            if not math.isfinite(x):
                raise ValueError(
                    f"action ('command', {name!r}) is {x}; the policy produced a non-finite value "
                    "(check the policy's weights and inputs for NaN)"
                )
            values[name] = x
        focus = command.get("focus", None)
        return protocol.Command(
            accel=min(max(values["accel"], 0.0), 1.0),
            brake=min(max(values["brake"], 0.0), 1.0),
            steer=min(max(values["steer"], -1.0), 1.0),
            clutch=min(max(values["clutch"], 0.0), 1.0),
            gear=int(round(values["gear"])),
            focus=focus.item() if focus is not None else 360.0,
        )

    def _output(self, flat: np.ndarray, reason: EndReason, reward, lap_time: float, stale: int) -> TensorDictBase:
        done = reason != EndReason.NONE
        truncated = done and reason.truncates
        fields = torch.from_numpy(flat.astype(np.float32)).split(_SIZES)
        ints = torch.tensor([int(reason), stale]).split(1)
        floats = torch.tensor([lap_time, reward or 0.0], dtype=torch.float32).split(1)
        flags = torch.tensor([done, done and not truncated, truncated]).split(1)
        out = {
            "scr": TensorDict._new_unsafe(dict(zip(_NAMES, fields)), batch_size=torch.Size([])),
            "end_reason": ints[0],
            "stale_ticks": ints[1],
            "lap_time": floats[0],
            "done": flags[0],
            "terminated": flags[1],
            "truncated": flags[2],
        }
        if reward is not None:
            out["reward"] = floats[1]
        return TensorDict._new_unsafe(out, batch_size=torch.Size([]))

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        """Skip EnvBase's per-step completion of missing done keys and reward reshapes.

        :meth:`_output` always writes the reward and every done key in their
        spec shapes, so the generic pass (a walk over the done spec on every
        step, a large share of the step's cost) has nothing to do. With
        ``run_type_checks`` on, EnvBase's checking version runs instead.
        """
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    def _set_seed(self, seed: int | None) -> None:
        """TORCS physics is deterministic: there is nothing to seed."""

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Stop TORCS (by its own process group) and release the socket."""
        if self.client is not None:
            self.client.close()
            self.client = None
        self.instance.close()
        super().close(raise_if_closed=raise_if_closed)
