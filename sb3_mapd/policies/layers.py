"""Stacked parameter copies of a small MLP, applied to agent-major batches with one batched matmul per layer.

A layer group holds ``C`` parameter copies stacked on a leading axis (``weight [C, in, out]``) and an
agent -> copy assignment. Inputs are laid out agent-major, ``[N, B, in]`` (row ``n`` holds agent ``n``'s
inputs), so one ``torch.baddbmm`` with the gathered weights ``weight[assignment]`` (``[N, in, out]``) runs
every agent's own copy. Cost is O(N) in agents, never every agent's network on every agent's input.
Gathering makes a copy shared by agents i and j receive both their gradients; a copy no agent points at
receives a zero gradient.

Cheaper paths than the gather: an identity assignment (agent ``n`` on copy ``n``) uses the stacked weights as
they are; one copy for every agent runs one plain matmul over all rows; and an assignment made of runs of agents on one
copy whose lengths share a divisor ``g > 1`` (colors in index blocks, ``[0, 0, 0, 3, 3, 3]``) regroups the rows of
each ``g`` consecutive agents into one matrix, ``[N, B, in] -> [N / g, g B, in]``, and gathers only ``N / g`` copies,
or none when block ``k`` is on copy ``k`` of exactly ``N / g`` (stored rows of colors in index blocks).

Inside a layer group a layer holds only the copies in use (``stored_only``, see :mod:`sb3_mapd.policies.storage`):
its tensors then have one row per stored copy, and the group's :class:`GroupPlan` gives it the agents' rows instead of
their copy indices.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch as th
from torch import nn


class StackedLinear(nn.Module):
    """``C`` independent affine maps ``in -> out`` stored as one tensor.

    :param n_copies: number of parameter copies ``C``.
    :param in_features: input width.
    :param out_features: output width.
    """

    def __init__(self, n_copies: int, in_features: int, out_features: int):
        super().__init__()
        self.n_copies = n_copies
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(th.empty(n_copies, in_features, out_features))  # [C, in, out]
        self.bias = nn.Parameter(th.zeros(n_copies, out_features))  # [C, out]
        #: the tensors hold only the rows of the copies in use (set by the layer group), not all ``C`` copies
        self.stored_only = False
        #: (index, weight, bias, weight[index], bias[index]) of the last gather kept within :meth:`reusing_gathers`
        self._gather_cache: tuple[th.Tensor, ...] | None = None
        self._reuse_depth = 0
        self.reset_parameters(gain=math.sqrt(2))

    def reset_parameters(self, gain: float, same: bool = False) -> None:
        """Orthogonal weights (SB3's default initialisation) and zero biases.

        :param gain: orthogonal gain.
        :param same: give every copy the weights of copy 0.
        """
        with th.no_grad():
            for copy in range(self.n_copies):
                # nn.init.orthogonal_ works on [out, in]; store transposed as [in, out]
                weight = th.empty(self.out_features, self.in_features)
                nn.init.orthogonal_(weight, gain=gain)
                self.weight[copy].copy_(weight.T)
            if same:
                self.weight.copy_(self.weight[:1].expand_as(self.weight))
            self.bias.zero_()

    def forward(self, x: th.Tensor, copy_of_agent: th.Tensor | CopyPlan | GroupPlan) -> th.Tensor:
        """
        :param x: agent-major inputs ``[N, B, in]``.
        :param copy_of_agent: copy index of each agent ``[N]`` (long), its :class:`CopyPlan`, or the layer group's
            :class:`GroupPlan`.
        :return: ``[N, B, out]``.
        """
        if isinstance(copy_of_agent, GroupPlan):
            plan = copy_of_agent.rows if self.stored_only else copy_of_agent.copies
        elif isinstance(copy_of_agent, CopyPlan):
            plan = copy_of_agent
        else:
            plan = CopyPlan.of(copy_of_agent, self.n_copies)
        n, rows = x.shape[0], x.shape[1]
        if plan.identity:  # every agent on its own copy, copy n for agent n: no gather
            return th.baddbmm(self.bias.unsqueeze(1), x, self.weight)  # [N, B, out]
        if plan.single is not None:  # one copy for all: one plain matmul over every row
            flat = th.addmm(self.bias[plan.single], x.reshape(n * rows, self.in_features), self.weight[plan.single])
            return flat.view(n, rows, self.out_features)  # [N, B, out]
        if plan.block > 1:  # runs of g agents on one copy: g agents' rows in one matrix, N / g copies gathered
            g = plan.block
            x, index = x.reshape(n // g, g * rows, self.in_features), plan.block_copies  # [N / g, g B, in], [N / g]
            if plan.block_identity:  # block k on copy (row) k, as many blocks as copies: the copies as they are
                return th.baddbmm(self.bias.unsqueeze(1), x, self.weight).view(n, rows, self.out_features)  # [N, B, out]
        else:
            index = plan.copy_of_agent  # [N]
        weight, bias = self._gathered(index)  # [M, in, out], [M, out]
        return th.baddbmm(bias.unsqueeze(1), x, weight).view(n, rows, self.out_features)  # [N, B, out]

    def _gathered(self, index: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``weight[index]`` and ``bias[index]``.

        Within :meth:`reusing_gathers` and without autograd, the gathered tensors are kept while the index tensor and
        the parameter objects stay the same: in a rollout the same values are gathered once instead of at every env
        step. Whatever changes a layer's values in place (a division's copy, a ``load_state_dict``) goes through
        :mod:`sb3_mapd.policies.sharing`, which calls :meth:`forget_gathers`; a move of the stored copies replaces
        the parameter objects.

        :param index: copy (or stored row) of each agent or block ``[M]`` (long).
        :return: ``[M, in, out]`` and ``[M, out]``.
        """
        if not self._reuse_depth or th.is_grad_enabled():
            # index_select rather than advanced indexing: its backward (index_add_) sums the agents' gradients into
            # their copy in about half the time
            return self.weight.index_select(0, index), self.bias.index_select(0, index)
        weight, bias = self.weight, self.bias
        cached = self._gather_cache
        if cached is None or cached[0] is not index or cached[1] is not weight or cached[2] is not bias:
            cached = self._gather_cache = (index, weight, bias, weight.index_select(0, index), bias.index_select(0, index))
        return cached[3], cached[4]

    def forget_gathers(self) -> None:
        """Drop the gather kept by :meth:`reusing_gathers` (the layer's values were changed in place)."""
        self._gather_cache = None

    @contextmanager
    def reusing_gathers(self) -> Iterator[None]:
        """A block without optimizer steps (a rollout) in which a gather without autograd may be reused
        (:meth:`_gathered`). Blocks nest; the kept tensors are dropped when the outermost one ends."""
        self._reuse_depth += 1
        try:
            yield
        finally:
            self._reuse_depth -= 1
            if not self._reuse_depth:
                self._gather_cache = None

    def extra_repr(self) -> str:
        return f"n_copies={self.n_copies}, in_features={self.in_features}, out_features={self.out_features}"


class StackedMLP(nn.Module):
    """A chain of :class:`StackedLinear` layers with an activation between them.

    :param n_copies: number of parameter copies.
    :param sizes: layer widths, input first (``[in, h1, ..., out]``).
    :param activation_fn: activation class applied after each layer but the last unless ``activate_last``.
    :param activate_last: also apply the activation after the last layer.
    """

    def __init__(
        self,
        n_copies: int,
        sizes: Sequence[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        activate_last: bool = False,
    ):
        super().__init__()
        if len(sizes) < 2:
            raise ValueError(f"sizes={list(sizes)}: expected at least an input and an output width")
        self.layers = nn.ModuleList(StackedLinear(n_copies, i, o) for i, o in zip(sizes[:-1], sizes[1:]))
        self.activation = activation_fn()
        self.activate_last = activate_last
        self.out_features = int(sizes[-1])

    def forward(self, x: th.Tensor, copy_of_agent: th.Tensor | CopyPlan | GroupPlan) -> th.Tensor:
        """
        :param x: ``[N, B, in]``.
        :param copy_of_agent: ``[N]``, its :class:`CopyPlan`, or the layer group's :class:`GroupPlan`.
        :return: ``[N, B, out]``.
        """
        if not isinstance(copy_of_agent, CopyPlan | GroupPlan):
            copy_of_agent = CopyPlan.of(copy_of_agent, self.layers[0].n_copies)
        last = len(self.layers) - 1
        for index, layer in enumerate(self.layers):
            x = layer(x, copy_of_agent)
            if index < last or self.activate_last:
                x = self.activation(x)
        return x


@dataclass(frozen=True)
class CopyPlan:
    """How a layer reaches each agent's copy: directly (identity assignment), by broadcasting one copy, by gathering
    one copy per block of ``block`` consecutive agents, or by gathering one copy per agent. Built once per
    assignment (cached by the layer group).

    :param copy_of_agent: copy index of each agent ``[N]``.
    :param identity: agent ``n`` uses copy ``n`` and there are exactly ``N`` copies.
    :param single: the one copy every agent uses, or ``None``.
    :param block: ``g``, the largest number that divides the length of every run of consecutive agents on one copy
        (1 when some agent's neighbours both use other copies, and for the identity and single-copy plans).
    :param block_copies: the copy of each block of ``g`` agents ``[N / g]`` (``None`` when ``block`` is 1).
    :param block_identity: block ``k`` uses copy ``k`` and there are exactly ``N / g`` copies (the stored rows of
        colors in index blocks): the layer uses its tensors without a gather, bit for bit what the gather gives.
    """

    copy_of_agent: th.Tensor
    identity: bool
    single: int | None
    block: int = 1
    block_copies: th.Tensor | None = None
    block_identity: bool = False

    @classmethod
    def of(cls, copy_of_agent: th.Tensor, n_copies: int) -> CopyPlan:
        copy_of_agent = copy_of_agent.detach().clone()  # a snapshot: the group's assignment buffer changes in place
        n = copy_of_agent.shape[0]
        first = int(copy_of_agent[0])
        if bool((copy_of_agent == first).all()):
            return cls(copy_of_agent, identity=n == 1 and n_copies == 1, single=first)
        identity = n == n_copies and bool((copy_of_agent == th.arange(n, device=copy_of_agent.device)).all())
        if identity:
            return cls(copy_of_agent, identity=True, single=None)
        copies = copy_of_agent.cpu().numpy()  # [N]
        run_starts = np.flatnonzero(np.r_[True, copies[1:] != copies[:-1]])  # [R]
        block = int(np.gcd.reduce(np.diff(np.r_[run_starts, n])))
        if block == 1:
            return cls(copy_of_agent, identity=False, single=None)
        block_copies = copy_of_agent[::block].contiguous()  # [N / g]
        in_order = th.arange(n_copies, device=block_copies.device)  # [C]
        block_identity = n // block == n_copies and bool((block_copies == in_order).all())
        return cls(
            copy_of_agent, identity=False, single=None, block=block, block_copies=block_copies, block_identity=block_identity
        )


@dataclass(frozen=True)
class GroupPlan:
    """How the layers of one layer group reach each agent's copy: by copy index for layers that hold every copy, by
    row for layers that hold only the stored copies (``StackedLinear.stored_only``).

    :param copies: the plan over copy indices ``[0, C)``.
    :param rows: the plan over stored rows ``[0, S)`` (the same object as ``copies`` while every copy is stored).
    """

    copies: CopyPlan
    rows: CopyPlan


@dataclass(frozen=True)
class AgentMajorLayout:
    """How rows of a flat batch map into an agent-major padded batch ``[N, B_max, ...]``.

    Built once per forward pass and reused by every layer group: ``to_agent_major`` scatters rows so that
    agent ``n``'s rows fill ``[n, :count_n]`` (padding rows are zero and discarded on the way back).

    :param n_agents: number of agents ``N``.
    :param max_rows: ``B_max``, the largest number of rows of one agent.
    :param flat_index: position of each input row in the flattened ``[N * B_max]`` layout ``[B]`` (scatter kind).
    :param kind: ``"scatter"`` (general), ``"interleaved"`` or ``"blocked"`` (reshapes, no padding).
    """

    n_agents: int
    max_rows: int
    flat_index: th.Tensor | None
    kind: str = "scatter"

    @classmethod
    def from_agent_ids(cls, agent_ids: th.Tensor, n_agents: int) -> AgentMajorLayout:
        """
        :param agent_ids: agent index of each row ``[B]`` (long, in ``[0, N)``).
        :param n_agents: ``N``.

        Two layouts need no scatter: ``"interleaved"`` rows (vec-env slot order, row ``k`` is agent ``k % N``)
        and ``"blocked"`` rows (``B / N`` rows of agent 0, then of agent 1, ..., as
        :class:`sb3_mapd.common.buffers.MultiAgentRolloutBuffer` yields minibatches); both are reshapes.
        """
        n_rows = agent_ids.shape[0]
        if n_rows and n_rows % n_agents == 0:
            per_agent = n_rows // n_agents
            rows = th.arange(n_rows, device=agent_ids.device)  # [B]
            if bool((agent_ids == rows % n_agents).all()):
                return cls(n_agents=n_agents, max_rows=per_agent, flat_index=None, kind="interleaved")
            if bool((agent_ids == rows // per_agent).all()):
                return cls(n_agents=n_agents, max_rows=per_agent, flat_index=None, kind="blocked")
        counts = th.bincount(agent_ids, minlength=n_agents)  # [N]
        starts = th.cumsum(counts, 0) - counts  # [N]
        order = th.argsort(agent_ids, stable=True)  # [B]
        sorted_agents = agent_ids[order]  # [B]
        rank_in_agent = th.arange(n_rows, device=agent_ids.device) - starts[sorted_agents]  # [B]
        max_rows = int(counts.max().item()) if n_rows else 0
        flat_index = th.empty_like(agent_ids)
        flat_index[order] = sorted_agents * max_rows + rank_in_agent
        return cls(n_agents=n_agents, max_rows=max_rows, flat_index=flat_index)

    def to_agent_major(self, rows: th.Tensor) -> th.Tensor:
        """``[B, D]`` -> ``[N, B_max, D]``."""
        if self.kind == "interleaved":
            return rows.view(self.max_rows, self.n_agents, *rows.shape[1:]).transpose(0, 1)  # [N, B/N, D]
        if self.kind == "blocked":
            return rows.view(self.n_agents, self.max_rows, *rows.shape[1:])  # [N, B/N, D]
        padded = rows.new_zeros(self.n_agents * self.max_rows, *rows.shape[1:])  # [N * B_max, D]
        padded[self.flat_index] = rows
        return padded.view(self.n_agents, self.max_rows, *rows.shape[1:])

    def from_agent_major(self, padded: th.Tensor) -> th.Tensor:
        """``[N, B_max, D]`` -> ``[B, D]``."""
        if self.kind == "interleaved":
            return padded.transpose(0, 1).reshape(self.n_agents * self.max_rows, *padded.shape[2:])  # [B, D]
        if self.kind == "blocked":
            return padded.reshape(self.n_agents * self.max_rows, *padded.shape[2:])  # [B, D]
        return padded.reshape(self.n_agents * self.max_rows, *padded.shape[2:])[self.flat_index]
