"""Gradient clipping and the optimizer step over the parameter copies in use only, bit-identical to the full step.

Every layer group allocates ``C = N`` copies of its parameters (``[C, ...]``), but FPS uses one of them and MADPS a
few once it has fused. A copy no agent points at has a zero gradient (the layers gather the agents' copies) and zero
optimizer moments (:mod:`sb3_mapd.policies.sharing` clears them when the copy is left). For an optimizer to which a
zero gradient on a zero state is a fixed point (Adam, SGD with momentum, RMSprop, ...; not with weight decay, and not
Adamax, whose state becomes ``eps``) the full step leaves such a copy unchanged bit for bit, so it can be skipped.
:class:`UsedCopyStep` steps the optimizer over flat views of the used copies' elements instead, and scales only their
gradients when clipping. What keeps the result bit-identical to the step over every copy:

- **Vectorised body and scalar tail.** Elementwise CPU kernels run a vectorised loop and a scalar loop for the last
  elements, and the two round differently (the fused Adam kernel computes the first moment with one fused
  multiply-add in its body, not in its tail). A view starts at a multiple of :data:`ALIGNMENT` elements and ends at
  one or at the end of the tensor, so every element falls in the body or the tail exactly as in the full step; the
  extra elements a view covers belong to unused copies, which stay unchanged either way.
- **Thread splits.** torch splits a large elementwise kernel across threads at offsets that depend on the tensor's
  length, so a view would move the split points. Fused Adam / AdamW split on whole cache lines (multiples of the
  vector width), so their views are safe with any number of threads; any other optimizer is given views only with
  one torch thread or for tensors below torch's parallel grain (:data:`PARALLEL_GRAIN` elements).
- **The gradient norm** is computed over every copy exactly as ``torch.nn.utils.clip_grad_norm_`` does (a
  reduction's rounding depends on the length it runs over); only the scaling of the gradients, one exactly rounded
  multiplication per element, skips the zeros of unused copies.
- **Step counters.** The views of one parameter share its moments but not its per-parameter step counter, which
  advances once per step as before.
- **Checked, not assumed.** The optimizer's fixed point is probed once per optimizer class and hyper-parameters
  (:func:`zero_copy_fixed_point`), the unused copies' moments are checked to be zero once per assignment change, and
  a parameter whose state is not yet built (the first step) or is not shaped like it is stepped whole.

The zero gradient of unused copies is a property of the policy's losses (every layer gathers the agents' copies): a
loss that reaches every copy, such as an L2 penalty over all parameters, needs ``copy_aware_step=False``.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_mapd.policies.sharing import LayerGroup

#: Views start and end on multiples of this many elements (a multiple of every CPU vector width, up to 64 bytes of
#: 8-bit values, and of the fused Adam kernel's cache-line work unit).
ALIGNMENT = 64
#: torch's ``at::internal::GRAIN_SIZE``: elementwise kernels on fewer elements run on one thread.
PARALLEL_GRAIN = 32768
#: Elements of unused copies worth covering to save one more view (about the Python cost of a view in Adam steps).
VIEW_COST = 2048

Intervals = np.ndarray  # [K, 2] int64 element ranges [start, end) of a flattened parameter


def used_intervals(assignment: np.ndarray, n_copies: int, numel: int) -> Intervals | None:
    """The element ranges of a flattened ``[C, ...]`` parameter that cover its used copies, aligned for the kernels.

    :param assignment: copy index of each agent ``[N]``.
    :param n_copies: ``C``.
    :param numel: number of elements of the parameter (``C`` times the size of one copy).
    :return: ``[K, 2]`` ranges ``[start, end)``, starts at multiples of :data:`ALIGNMENT`, ends at one or at ``numel``,
        merged across gaps of unused copies smaller than :data:`VIEW_COST`; ``None`` when stepping the whole
        parameter costs no more (every copy used, or views covering most of it).
    """
    used = np.unique(assignment)  # [K] sorted copy indices
    if used.size == n_copies:
        return None
    size = numel // n_copies
    breaks = np.flatnonzero(np.diff(used) > 1)  # [R - 1] ends of runs of consecutive copies
    first = used[np.r_[0, breaks + 1]]  # [R]
    last = used[np.r_[breaks, used.size - 1]]  # [R]
    starts = first * size // ALIGNMENT * ALIGNMENT  # [R]
    ends = np.minimum(-(-(last + 1) * size // ALIGNMENT) * ALIGNMENT, numel)  # [R]
    new = np.r_[True, starts[1:] > ends[:-1] + VIEW_COST]  # [R] a range that does not merge into the previous one
    merged_starts = starts[new]  # [K]
    merged_ends = np.maximum.reduceat(ends, np.flatnonzero(new))  # [K]
    covered = int((merged_ends - merged_starts).sum())
    if covered + VIEW_COST * merged_starts.size >= numel:
        return None
    return np.stack([merged_starts, merged_ends], axis=1).astype(np.int64)


def _constructor_hyperparameters(optimizer_class: type[th.optim.Optimizer], group: Mapping[str, Any]) -> dict[str, Any]:
    """The hyper-parameters of a parameter group that the optimizer's constructor takes (``lr`` left out)."""
    signature = inspect.signature(optimizer_class)
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in signature.parameters.values())
    return {
        key: value
        for key, value in group.items()
        if key not in ("params", "lr") and (takes_any or key in signature.parameters)
    }


def zero_copy_fixed_point(optimizer_class: type[th.optim.Optimizer], hyperparameters: Mapping[str, Any]) -> str | None:
    """Whether ``optimizer_class`` leaves a copy with zero gradient and zero state unchanged, checked on a probe.

    A probe parameter ``[2, D]`` gets random gradients on copy 0 and zero gradients on copy 1 for three steps; copy 1
    must keep its values bit for bit and every state tensor must stay zero there, and every state entry must be
    shaped like the parameter or be a scalar.

    :param optimizer_class: a ``torch.optim.Optimizer`` class.
    :param hyperparameters: its constructor keyword arguments (``lr`` is replaced by 0.01).
    :return: ``None`` if the copy stays unchanged, else why the optimizer must step over every copy.
    """
    name = getattr(optimizer_class, "__name__", repr(optimizer_class))
    generator = th.Generator().manual_seed(0)
    weight = nn.Parameter(th.randn(2, 3 * ALIGNMENT + 5, generator=generator))  # [2, D]; copy 1 plays an unused copy
    unused = weight.detach()[1].clone()  # [D]
    try:
        optimizer = optimizer_class([weight], **{**hyperparameters, "lr": 0.01})
        for _ in range(3):
            grad = th.zeros_like(weight)  # [2, D]
            grad[0] = th.randn(weight.shape[1], generator=generator)
            weight.grad = grad
            optimizer.step()
    except Exception as error:  # noqa: BLE001 - whatever fails here, the optimizer steps over every copy
        return f"{name} could not step a probe parameter ({type(error).__name__}: {error})"
    if not th.equal(weight.detach()[1], unused):
        return f"{name} changes a copy whose gradient and state are zero (weight decay?)"
    for key, value in optimizer.state[weight].items():
        if not isinstance(value, th.Tensor) or (value.numel() <= 1 and value.shape != weight.shape):
            continue
        if value.shape != weight.shape:
            return f"{name} keeps state {key!r} of shape {tuple(value.shape)}, not shaped like the parameter"
        if bool(value[1].any()):
            return f"{name} makes its state {key!r} nonzero at a copy whose gradient is zero"
    return None


class UsedCopyStep:
    """Gradient clipping and optimizer steps of a policy over the used copies of its layer groups.

    :param groups: the policy's layer groups; parameters outside them are always stepped whole.
    """

    def __init__(self, groups: Mapping[str, LayerGroup]):
        self._groups = dict(groups)
        self._group_of = {id(parameter): group for group in self._groups.values() for parameter in group.parameters()}
        self._intervals: dict[int, tuple[tuple[int, int], dict[int, Intervals | None]]] = {}
        self._zero_checked: dict[int, tuple[Any, ...]] = {}
        self._probes: dict[tuple[type, str], str | None] = {}
        #: optimizer steps taken over the used copies only, and over every copy
        self.counts = {"used_copies": 0, "all_copies": 0}

    # -- planning
    def _group_intervals(self, group: LayerGroup) -> dict[int, Intervals | None]:
        """Element ranges of each parameter of ``group`` (by ``id``), rebuilt when its assignment changes."""
        key = (group.assignment.data_ptr(), group.assignment._version)
        cached = self._intervals.get(id(group))
        if cached is not None and cached[0] == key:
            return cached[1]
        assignment = group.assignment.detach().cpu().numpy()  # [N]
        intervals = {id(p): used_intervals(assignment, group.n_copies, p.numel()) for p in group.parameters()}
        self._intervals[id(group)] = (key, intervals)
        return intervals

    def _probe(self, optimizer: th.optim.Optimizer, group: Mapping[str, Any]) -> str | None:
        hyperparameters = _constructor_hyperparameters(type(optimizer), group)
        key = (type(optimizer), repr(sorted(hyperparameters.items())))
        if key not in self._probes:
            self._probes[key] = zero_copy_fixed_point(type(optimizer), hyperparameters)
        return self._probes[key]

    def plan(self, optimizer: th.optim.Optimizer) -> dict[int, Intervals] | None:
        """The parameters (by ``id``) to step over views, with their ranges; ``None`` to step everything whole.

        A parameter is stepped whole when all its copies are in use, when it has no gradient or no optimizer state
        yet, when its state holds a tensor neither shaped like it nor scalar, when its unused copies' moments are
        not zero, and, for optimizers other than fused Adam / AdamW, when torch runs several threads and the
        parameter is large enough to be split across them.
        """
        groups = {id(group): self._group_intervals(group) for group in self._groups.values()}
        if all(interval is None for intervals in groups.values() for interval in intervals.values()):
            return None
        kind = type(optimizer)
        threads = th.get_num_threads()
        plan: dict[int, Intervals] = {}
        for param_group in optimizer.param_groups:
            if self._probe(optimizer, param_group) is not None:
                continue
            fused_adam = kind in (th.optim.Adam, th.optim.AdamW) and bool(param_group.get("fused"))
            for parameter in param_group["params"]:
                group = self._group_of.get(id(parameter))
                intervals = None if group is None else groups[id(group)][id(parameter)]
                if intervals is None or parameter.grad is None or not parameter.is_contiguous():
                    continue
                split = not fused_adam and threads > 1 and parameter.numel() > PARALLEL_GRAIN  # thread splits would move
                if split or not parameter.grad.is_contiguous():
                    continue
                state = optimizer.state.get(parameter)
                if not state or not self._state_fits(parameter, state, intervals):
                    continue
                plan[id(parameter)] = intervals
        return plan or None

    def _state_fits(self, parameter: th.Tensor, state: Mapping[str, Any], intervals: Intervals) -> bool:
        """Every state tensor is shaped like ``parameter`` (contiguous) or scalar, and is zero at the unused copies
        (checked once per assignment and state storage)."""
        moments = []
        for value in state.values():
            if not isinstance(value, th.Tensor):
                continue
            if value.shape == parameter.shape and value.is_contiguous():
                moments.append(value)
            elif value.numel() > 1:
                return False
        key = (intervals.tobytes(), *(value.data_ptr() for value in moments))
        if self._zero_checked.get(id(parameter)) == key:
            return True
        covered = th.zeros(parameter.numel(), dtype=th.bool, device=parameter.device)  # [P]
        for start, end in intervals.tolist():
            covered[start:end] = True
        if any(bool(value.detach().reshape(-1)[~covered].any()) for value in moments):
            return False
        self._zero_checked[id(parameter)] = key
        return True

    @staticmethod
    def _views(parameter: th.Tensor, intervals: Intervals) -> list[th.Tensor]:
        """Flat views ``[end - start]`` of ``parameter``, each with the matching view of its gradient as ``.grad``."""
        flat = parameter.detach().view(-1)  # [P]
        grad = parameter.grad.view(-1)  # [P]
        views = []
        for start, end in intervals.tolist():
            view = flat[start:end]
            view.grad = grad[start:end]
            views.append(view)
        return views

    # -- clipping and stepping
    def clip_grad_norm_(self, parameters: Iterable[th.Tensor], max_norm: float, optimizer: th.optim.Optimizer) -> th.Tensor:
        """``torch.nn.utils.clip_grad_norm_(parameters, max_norm)``, scaling only the used copies' gradients.

        :param parameters: the policy's parameters, in the order the full clipping takes them.
        :param max_norm: largest total gradient norm.
        :param optimizer: the optimizer of the next step (its plan decides which gradients are read).
        :return: the total norm of all gradients, bit-identical to ``clip_grad_norm_``'s.
        """
        parameters = list(parameters)
        plan = self.plan(optimizer)
        if plan is None:
            return th.nn.utils.clip_grad_norm_(parameters, max_norm)
        with th.no_grad():
            total_norm = th.nn.utils.get_total_norm([p.grad for p in parameters if p.grad is not None])  # over every copy
            scaled: list[th.Tensor] = []
            for parameter in parameters:
                intervals = plan.get(id(parameter))
                scaled += [parameter] if intervals is None else self._views(parameter, intervals)
            th.nn.utils.clip_grads_with_norm_(scaled, max_norm, total_norm)
        return total_norm

    def step(self, optimizer: th.optim.Optimizer) -> None:
        """``optimizer.step()`` with each planned parameter replaced by views of its used copies' elements.

        The views share the parameter's moments (views of its state tensors) and get their own copy of its scalar
        state (the step counter); the first view's scalar state becomes the parameter's afterwards.
        """
        plan = self.plan(optimizer)
        if plan is None:
            optimizer.step()
            self.counts["all_copies"] += 1
            return
        saved_params = [param_group["params"] for param_group in optimizer.param_groups]
        stand_ins: list[tuple[th.Tensor, th.Tensor, int, int, bool, dict[str, Any]]] = []
        try:
            for param_group in optimizer.param_groups:
                params = []
                for parameter in param_group["params"]:
                    intervals = plan.get(id(parameter))
                    if intervals is None:
                        params.append(parameter)
                        continue
                    state = optimizer.state[parameter]
                    for index, (view, (start, end)) in enumerate(zip(self._views(parameter, intervals), intervals.tolist())):
                        view_state = {}
                        for key, value in state.items():
                            if isinstance(value, th.Tensor) and value.shape == parameter.shape:
                                view_state[key] = value.view(-1)[start:end]
                            elif index == 0:
                                view_state[key] = value
                            else:
                                view_state[key] = value.clone() if isinstance(value, th.Tensor) else value
                        optimizer.state[view] = view_state
                        stand_ins.append((parameter, view, start, end, index == 0, dict(view_state)))
                        params.append(view)
                param_group["params"] = params
            optimizer.step()
            self.counts["used_copies"] += 1
        finally:
            for param_group, params in zip(optimizer.param_groups, saved_params):
                param_group["params"] = params
            for parameter, view, start, end, first, given in stand_ins:
                self._write_back(optimizer, parameter, optimizer.state.pop(view, {}), given, start, end, first)

    @staticmethod
    def _write_back(
        optimizer: th.optim.Optimizer,
        parameter: th.Tensor,
        view_state: Mapping[str, Any],
        given: Mapping[str, Any],
        start: int,
        end: int,
        first: bool,
    ) -> None:
        """Bring state the optimizer replaced rather than updated in place back into the parameter's state."""
        state = optimizer.state[parameter]
        with th.no_grad():
            for key, value in view_state.items():
                if value is given.get(key):
                    continue
                if isinstance(value, th.Tensor) and value.shape == (end - start,) and parameter.dim() > 0:
                    if key not in state or not isinstance(state[key], th.Tensor) or state[key].shape != parameter.shape:
                        state[key] = th.zeros_like(parameter)
                    state[key].view(-1)[start:end].copy_(value)
                elif first:
                    state[key] = value
