"""The command held for several ticks on a tick-by-tick env: a policy trained with ``env.action_repeat`` evaluated
tick by tick.

    TransformedEnv(TorcsEnv(...), Compose(HoldCommand(4), DrivingAids(...), ...))   # first: nearest the env

A run trained with ``env.action_repeat=K`` (:class:`racer.envs.TorcsEnvConfig`) chose a command every K ticks and
sent it K times. Its evaluations drive an env whose step is one tick (so their ticks, telemetry and time off the
track count ticks), and this transform sends what the training env sent: the command the stack makes at the
episode's first tick and every K-th after it, held for the K - 1 ticks between (their commands are computed and
dropped). The phase restarts at every reset.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from racer.keys import COMMAND

__all__ = ["HoldCommand", "check_hold"]


def check_hold(ticks) -> int:
    """``ticks`` as an int; ValueError naming it unless it is an integer >= 1."""
    if int(ticks) != ticks or ticks < 1:
        raise ValueError(f"transforms.hold_ticks={ticks}: give the ticks each command is held, an integer >= 1")
    return int(ticks)


class HoldCommand(Transform):
    """``("command", *)`` on the way to the env: the command of the episode's tick 0, K, 2K, ... sent for K ticks.

    Args:
        ticks: K, the ticks each command is held (1: every tick's own command).

    The batch's rows share one phase (racer's batched envs reset their rows together where a hold matters: a
    run's evaluation drives one car).
    """

    def __init__(self, ticks: int) -> None:
        super().__init__(in_keys_inv=[COMMAND], out_keys_inv=[COMMAND])
        self.ticks = check_hold(ticks)
        self._phase = 0
        self._held: TensorDictBase | None = None

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._phase == 0 or self._held is None:
            self._held = tensordict.get(COMMAND).clone()
        else:
            tensordict.set(COMMAND, self._held.clone())
        self._phase = (self._phase + 1) % self.ticks
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._phase, self._held = 0, None
        return tensordict_reset
