"""Gradient clipping and the optimizer step over the parameter copies in use only, bit-identical to the full step.

A layer group has ``C = N`` copies of its parameters (``[C, ...]``), but FPS uses one of them and MADPS a few once it
has fused. Its layers with aligned rows hold only the copies in use (:mod:`sb3_mapd.policies.storage`) and are stepped
whole; this module handles the others (narrow heads, and every layer of widths that are no multiples of
:data:`ALIGNMENT`), which hold all ``C`` copies. A copy no agent points at has a zero gradient (the layers gather the
agents' copies) and zero optimizer moments (:mod:`sb3_mapd.policies.sharing` clears them when the copy is left). For
an optimizer to which a zero gradient on a zero state is a fixed point (Adam, SGD with momentum, RMSprop, ...; not with
weight decay, and not Adamax, whose state becomes ``eps``) the full step leaves such a copy unchanged bit for bit, so
it can be skipped. :class:`UsedCopyStep` steps the optimizer over flat views of the used copies' elements instead,
and scales only their gradients when clipping. What keeps the result bit-identical to the step over every copy:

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
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_mapd.policies.sharing import LayerGroup
from sb3_mapd.policies.storage import ALIGNMENT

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


@dataclass(frozen=True)
class _Planned:
    """A parameter stepped over views: flat ranges of it, views of it and views of its moments (one per range).

    The views stay valid while the parameter and its state keep their storage (the plan is rebuilt otherwise).
    """

    parameter: th.Tensor
    intervals: list[tuple[int, int]]
    views: list[th.Tensor]  # [end - start] each
    moments: list[dict[str, th.Tensor]]  # the state tensors shaped like the parameter, viewed like ``views``


class UsedCopyStep:
    """Gradient clipping and optimizer steps of a policy over the used copies of its layer groups.

    :param groups: the policy's layer groups; parameters outside them are always stepped whole.
    """

    def __init__(self, groups: Mapping[str, LayerGroup]):
        self._groups = list(groups.values())
        self._intervals: dict[int, tuple[tuple[int, int, int], dict[int, Intervals | None]]] = {}
        self._probes: dict[tuple[type, str], str | None] = {}
        self._plan: tuple[tuple[Any, ...], dict[int, _Planned]] | None = None
        self._whole: tuple[tuple[int, int, int], ...] | None = None  # the assignments under which every copy is in use
        self._pending: tuple[int, tuple[tuple[int, int, int], ...], list[_Planned]] | None = None
        #: optimizer steps taken over the used copies only, and over every copy
        self.counts = {"used_copies": 0, "all_copies": 0}

    # -- planning
    def _group_intervals(self, group: LayerGroup) -> dict[int, Intervals | None]:
        """Element ranges of each parameter of ``group`` (by ``id``), rebuilt when its assignment changes."""
        key = group.layout_key()
        cached = self._intervals.get(id(group))
        if cached is not None and cached[0] == key:
            return cached[1]
        assignment = group.assignment.detach().cpu().numpy()  # [N]
        stored = group.storage
        intervals = {
            # a stored-only parameter holds the used copies alone: stepped whole
            id(p): None if stored is not None and stored.holds(p) else used_intervals(assignment, group.n_copies, p.numel())
            for p in group.parameters()
        }
        self._intervals[id(group)] = (key, intervals)
        return intervals

    def _probe(self, optimizer: th.optim.Optimizer, param_group: Mapping[str, Any]) -> str | None:
        hyperparameters = _constructor_hyperparameters(type(optimizer), param_group)
        key = (type(optimizer), repr(sorted(hyperparameters.items())))
        if key not in self._probes:
            self._probes[key] = zero_copy_fixed_point(type(optimizer), hyperparameters)
        return self._probes[key]

    def _token(self, optimizer: th.optim.Optimizer, group_keys: tuple[tuple[int, int, int], ...]) -> tuple[Any, ...]:
        """What the plan depends on: assignments, thread count, hyper-parameters but the learning rate, and each
        parameter's storage and state (the dict and its size: state built, replaced by ``load_state_dict``, or grown)."""
        token: list[Any] = [id(optimizer), th.get_num_threads(), group_keys]
        for param_group in optimizer.param_groups:
            token.append(tuple((key, repr(value)) for key, value in param_group.items() if key not in ("params", "lr")))
            for parameter in param_group["params"]:
                state = optimizer.state.get(parameter)
                token.append((parameter.data_ptr(), id(state), 0 if state is None else len(state)))
        return tuple(token)

    def _group_keys(self) -> tuple[tuple[int, int, int], ...]:
        """Every group's :meth:`~sb3_mapd.policies.sharing.LayerGroup.layout_key` (this runs at every step)."""
        return tuple(group.layout_key() for group in self._groups)

    def plan(self, optimizer: th.optim.Optimizer) -> list[_Planned] | None:
        """The parameters to step over views of their used copies; ``None`` to step everything whole.

        A parameter is stepped whole when all its copies are in use, when it has no contiguous gradient or no
        optimizer state yet, when its state holds a tensor neither shaped like it nor scalar, when its unused copies'
        moments are not zero, and, for optimizers other than fused Adam / AdamW, when torch runs several threads and
        the parameter is large enough to be split across them. Rebuilt only when :meth:`_token` changes; with every
        copy in use (nps) this is a look-up of the cached ranges per layer group.
        """
        keys = self._group_keys()
        if keys == self._whole:
            return None  # every copy of every group in use (nps): nothing to plan
        if all(interval is None for group in self._groups for interval in self._group_intervals(group).values()):
            self._whole = keys
            return None
        token = self._token(optimizer, keys)
        if self._plan is None or self._plan[0] != token:
            self._plan = (token, self._build_plan(optimizer))
        planned = [entry for entry in self._plan[1].values() if _has_flat_grad(entry.parameter)]
        return planned or None

    def _build_plan(self, optimizer: th.optim.Optimizer) -> dict[int, _Planned]:
        groups = {id(group): self._group_intervals(group) for group in self._groups}
        if all(interval is None for intervals in groups.values() for interval in intervals.values()):
            return {}
        threads = th.get_num_threads()
        group_of = {id(parameter): group for group in self._groups for parameter in group.parameters()}
        plan: dict[int, _Planned] = {}
        for param_group in optimizer.param_groups:
            if self._probe(optimizer, param_group) is not None:
                continue
            fused_adam = type(optimizer) in (th.optim.Adam, th.optim.AdamW) and bool(param_group.get("fused"))
            for parameter in param_group["params"]:
                group = group_of.get(id(parameter))
                intervals = None if group is None else groups[id(group)][id(parameter)]
                if intervals is None or not parameter.is_contiguous():
                    continue
                if not fused_adam and threads > 1 and parameter.numel() > PARALLEL_GRAIN:
                    continue  # torch would split the kernel across threads elsewhere on a view
                state = optimizer.state.get(parameter)
                moments = self._moments(parameter, state, intervals)
                if moments is None:
                    continue
                ranges = [(start, end) for start, end in intervals.tolist()]
                flat = parameter.detach().view(-1)  # [P]
                plan[id(parameter)] = _Planned(
                    parameter=parameter,
                    intervals=ranges,
                    views=[flat[start:end] for start, end in ranges],
                    moments=[{key: value.view(-1)[start:end] for key, value in moments.items()} for start, end in ranges],
                )
        return plan

    @staticmethod
    def _moments(parameter: th.Tensor, state: Mapping[str, Any] | None, intervals: Intervals) -> dict[str, th.Tensor] | None:
        """The state tensors shaped like ``parameter``, if the state is built, every other tensor in it is scalar, and
        the moments are zero at the unused copies (outside ``intervals``); else ``None``."""
        if not state:
            return None
        moments = {}
        for key, value in state.items():
            if not isinstance(value, th.Tensor):
                continue
            if value.shape == parameter.shape and value.is_contiguous():
                moments[key] = value
            elif value.numel() > 1:
                return None
        outside = th.ones(parameter.numel(), dtype=th.bool, device=parameter.device)  # [P]
        for start, end in intervals.tolist():
            outside[start:end] = False
        if any(bool(value.detach().reshape(-1)[outside].any()) for value in moments.values()):
            return None
        return moments

    # -- clipping and stepping
    def clip_grad_norm_(self, parameters: Iterable[th.Tensor], max_norm: float, optimizer: th.optim.Optimizer) -> th.Tensor:
        """``torch.nn.utils.clip_grad_norm_(parameters, max_norm)``, scaling only the used copies' gradients.

        :param parameters: the policy's parameters, in the order the full clipping takes them.
        :param max_norm: largest total gradient norm.
        :param optimizer: the optimizer of the next step (its plan decides which gradients are read).
        :return: the total norm of all gradients, bit-identical to ``clip_grad_norm_``'s.
        """
        parameters = list(parameters)
        self._pending = None
        planned = self.plan(optimizer)
        if planned is None:
            return th.nn.utils.clip_grad_norm_(parameters, max_norm)
        by_id = {id(entry.parameter): entry for entry in planned}
        scaled: list[th.Tensor] = []
        with th.no_grad():
            total_norm = th.nn.utils.get_total_norm([p.grad for p in parameters if p.grad is not None])  # every copy
            for parameter in parameters:
                entry = by_id.get(id(parameter))
                scaled += [parameter] if entry is None else _with_grads(entry)
            th.nn.utils.clip_grads_with_norm_(scaled, max_norm, total_norm)
        # the step right after (same assignments, the gradients just clipped) reuses the plan and the gradient views
        self._pending = (id(optimizer), self._group_keys(), planned)
        return total_norm

    def step(self, optimizer: th.optim.Optimizer) -> None:
        """``optimizer.step()`` with each planned parameter replaced by views of its used copies' elements.

        The views share the parameter's moments (views of its state tensors) and get their own copy of its other state
        (the step counter); the first view's becomes the parameter's afterwards.
        """
        pending, self._pending = self._pending, None
        if pending is not None and pending[:2] == (id(optimizer), self._group_keys()) and all(map(_holds_grad, pending[2])):
            planned = pending[2]
        else:
            planned = self.plan(optimizer)
        if planned is None:
            optimizer.step()
            self.counts["all_copies"] += 1
            return
        by_id = {id(entry.parameter): entry for entry in planned}
        saved_params = [param_group["params"] for param_group in optimizer.param_groups]
        try:
            for param_group in optimizer.param_groups:
                params = []
                for parameter in param_group["params"]:
                    entry = by_id.get(id(parameter))
                    if entry is None:
                        params.append(parameter)
                        continue
                    state = optimizer.state[parameter]
                    for index, view in enumerate(_with_grads(entry)):
                        view_state = dict(entry.moments[index])
                        for key, value in state.items():
                            if key not in view_state:  # the step counter: the first view advances the parameter's own
                                view_state[key] = value if index == 0 or not isinstance(value, th.Tensor) else value.clone()
                        optimizer.state[view] = view_state
                        params.append(view)
                param_group["params"] = params
            optimizer.step()
            self.counts["used_copies"] += 1
        finally:
            for param_group, params in zip(optimizer.param_groups, saved_params):
                param_group["params"] = params
            for entry in planned:
                for index, view in enumerate(entry.views):
                    _write_back(optimizer.state[entry.parameter], optimizer.state.pop(view, {}), entry, index)
                _drop_grads(entry)


def _has_flat_grad(parameter: th.Tensor) -> bool:
    return parameter.grad is not None and parameter.grad.is_contiguous()


def _holds_grad(entry: _Planned) -> bool:
    """Whether the views of ``entry`` hold views of the parameter's current gradient."""
    first = entry.views[0].grad
    return first is not None and entry.parameter.grad is not None and first._base is entry.parameter.grad


def _with_grads(entry: _Planned) -> list[th.Tensor]:
    """The views of ``entry``, each given the matching view of the parameter's current gradient as ``.grad`` (kept from
    the clipping until the step that follows it)."""
    if _holds_grad(entry):
        return entry.views
    grad = entry.parameter.grad.view(-1)  # [P]
    for view, (start, end) in zip(entry.views, entry.intervals):
        view.grad = grad[start:end]
    return entry.views


def _drop_grads(entry: _Planned) -> None:
    """Release the gradient views after the step (they would keep the whole gradient alive)."""
    for view in entry.views:
        view.grad = None


def _write_back(state: dict[str, Any], view_state: Mapping[str, Any], entry: _Planned, index: int) -> None:
    """Bring state the optimizer replaced rather than updated in place back into the parameter's state."""
    moments = entry.moments[index]
    start, end = entry.intervals[index]
    with th.no_grad():
        for key, value in view_state.items():
            if moments.get(key) is value or (index == 0 and state.get(key) is value):
                continue
            if isinstance(value, th.Tensor) and value.shape == (end - start,) and entry.parameter.numel() > 1:
                if not isinstance(state.get(key), th.Tensor) or state[key].shape != entry.parameter.shape:
                    state[key] = th.zeros_like(entry.parameter)
                state[key].view(-1)[start:end].copy_(value)
            elif index == 0:
                state[key] = value
