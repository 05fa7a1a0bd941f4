"""The step between two env calls: a step's output becomes the next step's input.

    td = env.reset()
    while ...:
        td = env.step(policy(td))
        ...                      # read td["next"], store transitions
        td = advance(td)

:func:`advance` returns what TorchRL's ``step_mdp`` returns for racer's envs
(``td["next"]`` without the reward: observations, done flags, per-episode
totals) at a fraction of its cost: ``step_mdp`` walks every leaf of the step
(some 60 for a TorcsEnv through the transform stack) with a nested-key lookup
each, which took as long as a third of a training step.
"""

from __future__ import annotations

from tensordict import TensorDictBase

from racer.keys import NEXT, REWARD

__all__ = ["advance"]


def advance(td: TensorDictBase) -> TensorDictBase:
    """The next step's input from ``td``, the output of ``env.step``: its ``"next"`` entry without
    ``"reward"`` (a new TensorDict sharing the tensors). Unlike ``step_mdp`` it carries no other root
    entry over: a policy writes its outputs afresh on every step."""
    return td.get(NEXT).exclude(REWARD)
