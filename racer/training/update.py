"""One SAC gradient step, the trainer's and the benchmark's: sample, loss, backward, optimiser steps, target update.

    learner = SACUpdate(loss, optimisers, updater, batch_size=256)   # compile=False: today's numbers, bit for bit
    out = learner(buffer)                                             # the loss's outputs, tensors (no host sync)
    out = learner(buffer, demo=observations)                          # residual SAC: the anchor's D_demo

:class:`ReplaySampler` draws a batch from a
:class:`~torchrl.data.TensorDictReplayBuffer` on a tensor storage without the
buffer's Python sampling path: the indices come from the very call the
buffer's :class:`~torchrl.data.RandomSampler` makes (``torch.randint`` on the
storage's generator), each stored column is gathered with ``index_select``
into a batch TensorDict allocated once. The batch, and the random stream after
it, are the buffer's ``sample()`` exactly; a buffer of another kind (another
sampler, transforms, a list storage) is sampled through ``buffer.sample()``.

:class:`SACUpdate` runs the step:

- ``compile=False`` (default): TorchRL's loss as before, one backward over the
  summed losses, the given Adam optimisers, the Polyak update as one
  ``torch._foreach_lerp_`` over the target critics (the same arithmetic as
  :class:`~torchrl.objectives.SoftUpdate`). Parameters after N steps equal the
  old loop's bit for bit (``tests/test_losses.py``).
- ``compile=True``: the loss's forward (critics as TorchRL's vmapped ensemble)
  and its backward through ``torch.compile`` (inductor; on the CPU it emits
  C++). AOTAutograd's partitioner is told to recompute, not save, the
  forward's bool tensors (:func:`recompute_bool_masks`): it would save each
  ReLU's mask, and inductor's vectorised bool store is slow enough on the CPU
  (0.7 ms for a 256x256 mask here, a scalar loop takes 0.03 ms) to make the
  compiled step slower than the eager one. After two guarded calls dynamo's
  guards are skipped (see :meth:`SACUpdate._compile_context`).
  With fused Adam optimisers (``make_optimisers(..., fused=True)``) the three
  take one ``torch._fused_adam_`` call (:func:`fused_adam_step`). The first call
  compiles (10-30 s on this CPU); numbers then agree with the eager path
  to float rounding, not bit for bit (inductor draws from aten's random
  stream, ``fallback_random``). Where inductor cannot compile (no C++
  compiler), a warning says so and the learner goes on uncompiled.

``device`` is where the loss lives (``"cuda"`` for a GPU learner); batches are
gathered on the storage's device and copied there. The same code path runs on
the CPU.
"""

from __future__ import annotations

import contextlib
import warnings

import torch
from tensordict import TensorDict, TensorDictBase
from torch.optim import optimizer as _optimizer
from torchrl.data import TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.data.replay_buffers.storages import TensorStorage
from torchrl.objectives import SoftUpdate

from racer.keys import DEMO_OBSERVATION

INDEX = "index"  # the sampled indices, as TensorDictReplayBuffer.sample() sets them
GUARDED_CALLS = 2  # compiled calls with dynamo's guards after a retrace (the compile, then one check)
SUMMED = ("loss_actor", "loss_qvalue", "loss_alpha")  # the terms a step's backward may sum


class ReplaySampler:
    """Batches of ``batch_size`` from a replay buffer, equal to its ``sample()``, gathered into one pre-allocated TensorDict.

    The returned TensorDict is the same object at every call, overwritten in
    place: read or clone it before the next call. The storage's columns are
    bound on first use and again whenever the buffer's storage changes (a new
    or reloaded buffer).
    """

    def __init__(self, batch_size: int, device: torch.device | str | None = None) -> None:
        self.batch_size = int(batch_size)
        self.device = None if device is None else torch.device(device)
        self._data = None  # the storage TensorDict the columns below were bound to
        self._columns: list[tuple[torch.Tensor, torch.Tensor]] = []
        self._batch: TensorDictBase | None = None
        self._index: torch.Tensor | None = None
        self._on_device: TensorDictBase | None = None

    @staticmethod
    def fast_path(buffer) -> bool:
        """Whether ``buffer`` samples as this class does: uniform with replacement from a 1-d tensor storage, no transforms."""
        storage = getattr(buffer, "_storage", None)
        return (
            isinstance(buffer, TensorDictReplayBuffer)
            and type(getattr(buffer, "_sampler", None)) is RandomSampler
            and isinstance(storage, TensorStorage)
            and storage.ndim == 1
            and len(buffer._transform) == 0
            and not getattr(buffer, "_prefetch", False)
            and isinstance(getattr(storage, "_storage", None), TensorDictBase)
        )

    def _bind(self, data: TensorDictBase) -> None:
        columns, batch = [], {}
        for key, column in data.items(include_nested=True, leaves_only=True):
            if key == INDEX:  # the writer's own column; the sample's "index" is the sampled indices
                continue
            plain = column.as_subclass(torch.Tensor) if type(column) is not torch.Tensor else column
            out = torch.empty((self.batch_size, *plain.shape[1:]), dtype=plain.dtype, device=plain.device)
            columns.append((plain, out))
            batch[key] = out
        source = columns[0][0].device if columns else torch.device("cpu")
        td = TensorDict(batch_size=[self.batch_size], device=source)
        for key, out in batch.items():
            td.set(key, out)
        self._index = torch.empty(self.batch_size, dtype=torch.long, device=source)
        td.set(INDEX, self._index)
        self._data, self._columns, self._batch = data, columns, td
        self._on_device = None
        if self.device is not None and self.device != self._index.device:
            self._on_device = td.to(self.device)

    def sample(self, buffer: TensorDictReplayBuffer) -> TensorDictBase:
        """One batch of ``buffer`` (on ``device`` if given)."""
        if not self.fast_path(buffer) or buffer._batch_size not in (None, self.batch_size):
            batch = buffer.sample(self.batch_size)
            return batch if self.device is None else batch.to(self.device)
        storage = buffer._storage
        if len(storage) == 0:
            raise RuntimeError("Cannot sample from an empty storage.")
        if storage._storage is not self._data:
            self._bind(storage._storage)
        index = storage._rand_given_ndim(self.batch_size)  # RandomSampler.sample's own draw
        self._index.copy_(index)
        for column, out in self._columns:
            torch.index_select(column, 0, index, out=out)
        if self._on_device is None:
            return self._batch
        return self._on_device.update_(self._batch)


def soft_update_pairs(updater: SoftUpdate) -> tuple[list[torch.Tensor], list[torch.Tensor], float]:
    """(targets, sources, weight) of ``updater``: ``torch._foreach_lerp_(targets, sources, weight)`` is its ``step()``.

    The tensors are the loss's own (``.data`` views), so an in-place ``load_state_dict`` keeps them valid.
    """
    loss = updater.loss_module
    targets, sources = [], []
    for key, distinct in updater._distinct_and_params.items():
        if not distinct:
            continue
        source_key = (key[0][len("target_") :], *key[1:])
        targets.append(getattr(loss, key[0]).get(key[1:]).data)
        sources.append(getattr(loss, source_key[0]).get(source_key[1:]).data)
    return targets, sources, 1 - updater.eps


class SACUpdate:
    """One gradient step of a SAC or residual SAC loss: ``learner(buffer[, demo])`` -> the loss's output TensorDict.

    Args:
        loss: a :class:`racer.losses.SACLoss` or :class:`racer.losses.ResidualSACLoss` (on ``device``).
        optimisers: ``{"actor": ..., "critic": ..., ["alpha": ...]}`` (:func:`racer.training.builders.make_optimisers`);
            loss_alpha enters the backward only when an ``"alpha"`` optimiser is given.
        updater: the target critics' :class:`~torchrl.objectives.SoftUpdate` (:func:`racer.losses.soft_update`).
        batch_size: transitions per step.
        compile: ``torch.compile`` the loss's forward and backward (see the module's notes).
        mode: ``torch.compile``'s mode (``"reduce-overhead"``: CUDA graphs on a GPU; the same as the default on the CPU).
        device: where the loss lives; batches and demonstrations are moved there.

    Nothing in a step reads a value back to the host: the output's scalars stay
    tensors until a logger reads them, or :meth:`check_finite` does.
    """

    def __init__(
        self,
        loss,
        optimisers: dict[str, torch.optim.Optimizer],
        updater: SoftUpdate,
        batch_size: int,
        *,
        compile: bool = False,
        mode: str | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        self.loss, self.optimisers, self.updater = loss, dict(optimisers), updater
        self.batch_size = int(batch_size)
        self.device = torch.device(device)
        self.sampler = ReplaySampler(self.batch_size, self.device)
        # the terms a step's backward sums: loss_alpha only where alpha has an optimiser
        self.summed = tuple(k for k in SUMMED if k != "loss_alpha" or "alpha" in self.optimisers)
        self._opts = tuple(self.optimisers.values())
        self._targets, self._sources, self._tau = soft_update_pairs(updater)
        self._demo: torch.Tensor | None = None
        self._demo_src: torch.Tensor | None = None
        self._demo_batch: torch.Tensor | None = None
        self.compiled = bool(compile)
        self._forward = self._loss_forward
        if self.compiled:
            self._forward = torch.compile(self._loss_forward, mode=mode, dynamic=False)
        self._trace_key: tuple | None = None  # what the compiled forward was last traced for
        self._guarded_left = 0  # compiled calls left that evaluate dynamo's guards (and may compile)

    def _loss_forward(self, batch: TensorDictBase) -> tuple[torch.Tensor, TensorDictBase]:
        if torch.compiler.is_compiling():
            # the loss writes its td_error into the batch: on a copy, so the input keeps the keys it was traced with
            batch = batch.copy()
        out = self.loss(batch)
        return sum(out[k] for k in self.summed), out

    def _compile_context(self, batch: TensorDictBase):
        """The context of one step's forward and backward.

        Eager: none. Compiled: the first ``GUARDED_CALLS`` calls after a change of what the forward is traced
        for (the batch's keys, the loss's ``compile_key()``: the residual anchor on or off) run with dynamo's
        guards and :func:`recompute_bool_masks` (they may compile); the others skip the guards
        (``skip_guard_eval_unsafe``: about 8,000 guards over the loss's TensorDicts, 0.6-0.9 ms a call on the
        CPU), safe here because nothing else a trace depends on changes between steps: the same modules,
        parameters updated in place, batches of one shape.
        """
        if not self.compiled:
            return contextlib.nullcontext()
        compile_key = getattr(self.loss, "compile_key", None)
        key = (tuple(batch.keys(True, True)), compile_key() if compile_key is not None else None)
        if key != self._trace_key:
            self._trace_key, self._guarded_left = key, GUARDED_CALLS
        if self._guarded_left > 0:
            self._guarded_left -= 1
            import torch._functorch.config as functorch_config
            import torch._inductor.config as inductor_config

            stack = contextlib.ExitStack()
            stack.enter_context(functorch_config.patch(joint_custom_pass=recompute_bool_masks))
            # aten's random stream, the eager path's: compiled and eager steps agree to rounding
            stack.enter_context(inductor_config.patch(fallback_random=True))
            return stack
        return torch.compiler.set_stance(skip_guard_eval_unsafe=True)

    def _demo_sample(self, demo: torch.Tensor) -> torch.Tensor:
        if demo is not self._demo_src:
            self._demo_src = demo
            self._demo = demo.to(self.device)
            self._demo_batch = torch.empty((self.batch_size, *demo.shape[1:]), dtype=demo.dtype, device=self.device)
        index = torch.randint(len(self._demo), (self.batch_size,))  # the trainer's draw: after the buffer's
        return torch.index_select(self._demo, 0, index.to(self.device), out=self._demo_batch)

    def __call__(self, buffer: TensorDictReplayBuffer, demo: torch.Tensor | None = None) -> TensorDictBase:
        batch = self.sampler.sample(buffer)
        if demo is not None:
            batch.set(DEMO_OBSERVATION, self._demo_sample(demo))
        return self.step(batch)

    def retrace(self) -> None:
        """Evaluate dynamo's guards again for the next calls (compiled): after changing the loss other than through
        its parameters' values and ``set_step`` (modules swapped, parameters replaced, train/eval toggled)."""
        self._trace_key = None

    def _forward_backward(self, batch: TensorDictBase) -> TensorDictBase:
        with self._compile_context(batch):
            try:
                total, out = self._forward(batch)
            except RuntimeError as e:  # a trace no longer fits while guards were skipped: torch refuses, retrace
                if "skip_guard_eval_unsafe" not in str(e):
                    raise
                self.retrace()
                with torch.compiler.set_stance("default"), self._compile_context(batch):
                    total, out = self._forward(batch)
            for opt in self._opts:
                opt.zero_grad()
            total.backward()
        return out

    @staticmethod
    def check_finite(out: TensorDictBase, updates: int) -> None:
        """Raise if a loss term of ``out``, a step's output, is not finite (one read back to the host).

        Raises:
            ValueError: naming the terms and ``updates`` (the gradient steps so far). A step's weights are then no
                longer finite, so a caller raises before it checkpoints them.
        """
        terms = [k for k in SUMMED if k in out.keys()]
        if bool(torch.stack([out[k].detach() for k in terms]).isfinite().all()):
            return
        values = {k: float(out[k].detach()) for k in terms}
        raise ValueError(f"the SAC loss is not finite {values} at update {updates}: the weights are no longer finite, "
                         "so the run stops before it checkpoints them. Its last checkpoint holds the weights before "
                         "this; a new run with a smaller loss.lr, or rewards and observations checked for inf and NaN, "
                         "may avoid it")  # fmt: skip

    def step(self, batch: TensorDictBase) -> TensorDictBase:
        """One gradient step on ``batch`` (on ``device``); returns the loss's output."""
        try:
            out = self._forward_backward(batch)
        except torch._dynamo.exc.BackendCompilerFailed as e:  # no C++ compiler, an inductor bug: go on eagerly
            if not self.compiled:
                raise
            warnings.warn(f"SACUpdate: torch.compile failed, the learner goes on uncompiled: {str(e).splitlines()[0]}")
            self.compiled, self._forward = False, self._loss_forward
            out = self._forward_backward(batch)
        if not fused_adam_step(self._opts):
            for opt in self._opts:
                opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self._targets, self._sources, self._tau)
        return out


def recompute_bool_masks(joint: torch.fx.GraphModule, joint_inputs) -> torch.fx.GraphModule:
    """AOTAutograd joint-graph pass: no bool tensor of the forward is saved for the backward, it is recomputed there.

    The partitioner would save each ReLU's mask (1 byte an element against 4 for the activation it comes
    from); inductor's vectorised store of a bool mask on the CPU costs 0.7 ms for 256x256 here (a scalar
    loop takes 0.03 ms), which made a compiled step slower than the eager one.
    """
    from torch.utils.checkpoint import CheckpointPolicy

    for node in joint.graph.nodes:
        val = node.meta.get("val")
        if (
            node.op == "call_function"
            and isinstance(val, torch.Tensor)
            and val.dtype == torch.bool
            and "recompute" not in node.meta
        ):
            node.meta["recompute"] = CheckpointPolicy.MUST_RECOMPUTE
    return joint


def fused_adam_step(optimisers) -> bool:
    """One ``torch._fused_adam_`` call for several fused Adam optimisers of equal hyperparameters; False (nothing
    done) where that does not hold or a state is not yet initialised: then step them one by one.

    The same kernel on the same tensors as each ``opt.step()`` (``tests/test_losses.py``), without three passes
    through ``Optimizer.step``'s Python (0.5 ms against 0.2 ms a step here).
    """
    params, grads, exp_avgs, exp_avg_sqs, steps = [], [], [], [], []
    hyper = None
    for opt in optimisers:
        if type(opt) is not torch.optim.Adam or opt._optimizer_step_pre_hooks or opt._optimizer_step_post_hooks:
            return False
        if _optimizer._global_optimizer_pre_hooks or _optimizer._global_optimizer_post_hooks:
            return False
        for group in opt.param_groups:
            h = (group["lr"], group["betas"], group["eps"], group["weight_decay"])
            flags = (group.get("fused"), group["amsgrad"], group["maximize"], group["capturable"], group["differentiable"],
                     group.get("decoupled_weight_decay", False))  # fmt: skip
            if flags != (True, False, False, False, False, False) or (hyper is not None and h != hyper):
                return False
            hyper = h
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = opt.state.get(p)
                if not state:  # the first step initialises it
                    return False
                params.append(p)
                grads.append(p.grad)
                exp_avgs.append(state["exp_avg"])
                exp_avg_sqs.append(state["exp_avg_sq"])
                steps.append(state["step"])
    if not params:
        return True
    if isinstance(hyper[0], torch.Tensor) or len({(p.device, p.dtype) for p in params}) != 1:
        return False
    lr, (beta1, beta2), eps, weight_decay = hyper
    with torch.no_grad():
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=lr, beta1=beta1,
                           beta2=beta2, weight_decay=weight_decay, eps=eps, maximize=False, grad_scale=None,
                           found_inf=None)  # fmt: skip
    return True
