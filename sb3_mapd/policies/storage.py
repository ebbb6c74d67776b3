"""Stored copies: the layers of a layer group hold only the rows of the copies in use.

A layer group has ``C = N`` copies of its parameters, enough for independent agents, but FPS uses one of them and
MADPS a few once it has fused. :class:`CopyStorage` keeps, for every :class:`~sb3_mapd.policies.layers.StackedLinear`
of a group, only the rows of the copies some agent points at (the *stored* copies, in increasing copy order); the
values of the other copies are kept aside, unchanged, and come back when a copy is taken into use again. Gradients,
gradient clipping and the optimizer's stock ``step()`` then cover ``S`` rows instead of ``C``: an FPS policy trains
one copy, not ``N`` copies of which ``N - 1`` receive zero gradients.

A copy no agent points at is frozen: it keeps its values whatever the optimizer (with weight decay too), and its
optimizer moments are dropped when it is let go, so it starts again from zero moments when an agent is divided onto
it. :mod:`sb3_mapd.policies.sharing` moves the rows (and the moments with them) whenever an assignment changes;
``state_dict`` always holds every copy, so a saved policy does not depend on which copies were stored.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import torch as th
from torch import nn

from sb3_mapd.policies.layers import StackedLinear

#: the tensors of a stored-only layer
TENSOR_NAMES = ("weight", "bias")


class CopyStorage:
    """The stored copies of one layer group's stored-only layers, and the moves between them and every copy.

    A move replaces each parameter by a new ``nn.Parameter`` with the new rows (in its module and in the optimizer's
    parameter groups and state), so that autograd never sees a parameter change shape: a graph built before a move
    keeps the old parameters.

    :param layers: the group's layers that hold only the stored copies (each gets ``stored_only = True``).
    :param n_copies: ``C``, the copies of the group.
    """

    def __init__(self, layers: Sequence[StackedLinear], n_copies: int):
        self.layers = list(layers)
        self.n_copies = int(n_copies)
        for layer in self.layers:
            layer.stored_only = True
        #: every copy's values ``[C, ...]`` per (layer, tensor name); the rows of stored copies are refreshed on a move
        self._every_copy = {(index, name): p.detach().clone() for index, name, p in self._slots()}
        #: the copy held in each row ``[S]`` (increasing)
        self.stored = th.arange(self.n_copies)
        #: bumped by every change of the stored copies (plans and steps built on the rows are rebuilt)
        self.version = 0
        #: the optimizer whose parameters and moments move with the rows (set by the policy once it exists)
        self.optimizer: th.optim.Optimizer | None = None
        self._depth = 0  # nesting of every_copy_stored blocks

    def _slots(self) -> Iterator[tuple[int, str, nn.Parameter]]:
        for index, layer in enumerate(self.layers):
            for name in TENSOR_NAMES:
                yield index, name, getattr(layer, name)

    @property
    def parameters(self) -> list[nn.Parameter]:
        """The stored-only parameters (the current objects: a move replaces them)."""
        return [parameter for _, _, parameter in self._slots()]

    def holds(self, parameter: th.Tensor) -> bool:
        """Whether ``parameter`` is one of the stored-only parameters."""
        return any(parameter is p for p in self.parameters)

    def rows_of(self, copies: th.Tensor) -> th.Tensor:
        """:return: the row of each of ``copies`` (long, same shape). :raises KeyError: if one of them is not stored."""
        stored = self.stored.to(copies.device)
        row_of_copy = th.full((self.n_copies,), -1, dtype=th.long, device=copies.device)  # [C]
        row_of_copy[stored] = th.arange(stored.numel(), device=copies.device)
        rows = row_of_copy[copies]
        if bool((rows < 0).any()):
            missing = sorted(set(copies[rows < 0].tolist()))
            raise KeyError(f"copies {missing} are not stored (stored: {self.stored.tolist()})")
        return rows

    def every_copy(self, parameter: th.Tensor) -> th.Tensor:
        """:return: a new tensor ``[C, ...]`` with every copy's values of a stored-only ``parameter``."""
        key = next((index, name) for index, name, p in self._slots() if p is parameter)
        values = self._every_copy[key].to(parameter.device, copy=True)  # [C, ...]
        values[self.stored.to(parameter.device)] = parameter.detach()
        return values

    def store(self, copies: th.Tensor | Sequence[int]) -> None:
        """Hold exactly ``copies``: rows of copies kept keep their values and moments, a copy taken in gets its kept
        values and zero moments, the values of a copy let go are kept aside and its moments dropped.

        :param copies: the copies to hold (any order, repeats allowed).
        """
        device = self.layers[0].weight.device  # the policy may have been moved (``policy.to``) since the last move
        self.stored = self.stored.to(device)
        copies = th.unique(th.as_tensor(copies, dtype=th.long, device=device))  # [S'] sorted
        if th.equal(copies, self.stored):
            return
        replaced: dict[int, nn.Parameter] = {}  # id(old) -> new
        for index, name, old in self._slots():
            every = self._every_copy[(index, name)] = self._every_copy[(index, name)].to(device)  # [C, ...]
            every[self.stored] = old.detach()
            new = nn.Parameter(every.index_select(0, copies), requires_grad=old.requires_grad)  # [S', ...]
            setattr(self.layers[index], name, new)
            replaced[id(old)] = new
            if self.optimizer is None:
                continue
            state = self.optimizer.state.pop(old, None)
            if state is None:
                continue
            for key, value in state.items():
                if isinstance(value, th.Tensor) and value.shape == old.shape:
                    moments = value.new_zeros(every.shape)  # [C, ...]: zero at copies not stored
                    moments[self.stored] = value
                    state[key] = moments.index_select(0, copies)  # [S', ...]
            self.optimizer.state[new] = state
        if self.optimizer is not None:
            for param_group in self.optimizer.param_groups:
                param_group["params"] = [replaced.get(id(p), p) for p in param_group["params"]]
        self.stored = copies
        self.version += 1

    @contextmanager
    def every_copy_stored(self, assignment: th.Tensor) -> Iterator[None]:
        """Within the block every copy is held (rows are copy indices, as without stored copies); afterwards only
        the copies ``assignment`` points at then. Blocks nest: only the outermost one moves rows."""
        if self._depth == 0:
            self.store(th.arange(self.n_copies))
        self._depth += 1
        try:
            yield
        finally:
            self._depth -= 1
            if self._depth == 0:
                self.store(assignment)


def every_copy_optimizer_state(optimizer: th.optim.Optimizer, storages: Sequence[CopyStorage | None]) -> dict[str, Any]:
    """``optimizer.state_dict()`` with the moments of stored-only parameters laid out over every copy (zero at the
    copies not stored), as an optimizer over layers that hold every copy keeps them: for comparing the two layouts.

    :param optimizer: the policy's optimizer.
    :param storages: the stored copies of the policy's layer groups (``None`` for a group without).
    :return: the state dict, its stored-only moments ``[C, ...]``.
    """
    state = optimizer.state_dict()
    params = [p for param_group in optimizer.param_groups for p in param_group["params"]]
    for storage in storages:
        if storage is None:
            continue
        for parameter in storage.parameters:
            index = next(i for i, p in enumerate(params) if p is parameter)
            for key, value in state["state"].get(index, {}).items():
                if isinstance(value, th.Tensor) and value.shape == parameter.shape:
                    every = value.new_zeros((storage.n_copies, *value.shape[1:]))  # [C, ...]
                    every[storage.stored] = value
                    state["state"][index][key] = every
    return state
