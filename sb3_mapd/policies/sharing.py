"""Agent -> copy assignments of the layer groups of a policy, and the fuse / divide operations on them.

Every layer group (``"shallow"``, ``"deep"``, ``"critic"``) has ``N`` parameter copies (enough for fully
independent agents) and an assignment ``[N]``: agents with the same entry share that copy. The assignment
is a registered buffer of the group module, so it is saved and loaded with the policy's ``state_dict``. The layers
hold only the copies in use (:mod:`sb3_mapd.policies.storage`); the operations here see every copy, as they run with
every copy stored and the group stores the copies in use again afterwards.

Optimizer rule (Adam and any optimizer whose per-parameter state holds tensors shaped like the parameter):

- **divide** copies the parameters *and* the optimizer moments of the copy the agent leaves into the fresh
  copy, so right after a division both copies are identical in every respect and move apart only as their
  gradients differ.
- a copy that no agent points at any more (after a **fuse**, or a reassignment) has its optimizer moments
  cleared, and the layers stop holding it: it receives no updates until an agent is divided onto it again. (A
  parameter that keeps every copy, such as a continuous policy's ``log_std``, sees a zero gradient on an unused
  copy, and with zero moments Adam's update ``m / (sqrt(v) + eps)`` there is exactly zero.)
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager, nullcontext
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_mapd.common.validation import checked_int
from sb3_mapd.policies.layers import CopyPlan, GroupPlan, StackedLinear
from sb3_mapd.policies.storage import CopyStorage

GROUP_NAMES = ("shallow", "deep", "critic")


class LayerGroup(nn.Module):
    """Modules whose parameters all carry a leading copy axis ``C``, plus the agent -> copy assignment.

    After :meth:`store_copies_in_use` its layers hold only the copies in use (:mod:`sb3_mapd.policies.storage`);
    its ``state_dict`` still has every copy, so saved policies do not depend on it.

    :param modules: the group's stacked modules (every parameter shaped ``[C, ...]``).
    :param assignment: initial copy index of each agent ``[N]``.
    :param extra_parameters: further stacked parameters (e.g. a per-copy ``log_std`` ``[C, A]``).
    """

    def __init__(
        self,
        modules: Mapping[str, nn.Module],
        assignment: Sequence[int] | np.ndarray,
        extra_parameters: Mapping[str, nn.Parameter] | None = None,
    ):
        super().__init__()
        self.nets = nn.ModuleDict(modules)
        self.extras = nn.ParameterDict(extra_parameters or {})
        self.register_buffer("assignment", th.as_tensor(np.asarray(assignment), dtype=th.long).clone())
        n_copies = {p.shape[0] for p in self.parameters()}
        if len(n_copies) != 1:
            raise ValueError(f"parameters of a layer group must share one leading copy axis, got sizes {sorted(n_copies)}")
        self.n_copies = n_copies.pop()
        #: the stored copies of the layers (``None``: every layer holds every copy)
        self.storage: CopyStorage | None = None
        self._plan: GroupPlan | None = None
        self._plan_storage_version = -1
        self.register_load_state_dict_post_hook(_store_after_load)

    @property
    def n_agents(self) -> int:
        return int(self.assignment.shape[0])

    def store_copies_in_use(self) -> None:
        """From now on the layers hold only the copies the assignment points at (call it before the optimizer exists;
        the policy then sets ``storage.optimizer``, whose moments move with the rows)."""
        layers = [module for module in self.nets.modules() if isinstance(module, StackedLinear)]
        if self.storage is not None or not layers:
            return
        self.storage = CopyStorage(layers, self.n_copies)
        self.storage.store(self.assignment)

    @contextmanager
    def every_copy_stored(self) -> Iterator[None]:
        """A context in which every layer holds every copy (rows are copy indices); afterwards only the copies in use.
        The values may change inside it (a division's copy), so the layers' kept gathers are dropped at its end."""
        try:
            with nullcontext() if self.storage is None else self.storage.every_copy_stored(self.assignment):
                yield
        finally:
            self.forget_gathers()

    def forget_gathers(self) -> None:
        """Drop the gathers the layers keep within a rollout (:meth:`StackedLinear.reusing_gathers`)."""
        for module in self.nets.modules():
            if isinstance(module, StackedLinear):
                module.forget_gathers()

    @property
    def plan(self) -> GroupPlan:
        """How the layers reach each agent's copy, rebuilt only when the assignment (compared with the one the plan was
        built for, so an in-place write is seen too), its device or the stored copies change."""
        assignment = self._buffers["assignment"]  # [N]; read directly: this runs at every forward pass
        storage = self.storage
        storage_version = -1 if storage is None else storage.version
        built_for = None if self._plan is None else self._plan.copies.copy_of_agent
        if (
            built_for is None
            or storage_version != self._plan_storage_version
            or built_for.device != assignment.device
            or not th.equal(built_for, assignment)
        ):
            copies = CopyPlan.of(assignment, self.n_copies)
            rows = copies
            if storage is not None:
                if not bool(th.isin(assignment, storage.stored.to(assignment.device)).all()):  # written in place
                    storage.store(assignment)
                if storage.stored.numel() < self.n_copies:
                    rows = CopyPlan.of(storage.rows_of(assignment), storage.stored.numel())
            self._plan = GroupPlan(copies=copies, rows=rows)
            self._plan_storage_version = -1 if storage is None else storage.version  # after a store above, its new one
        return self._plan

    def state_dict(self, *args: Any, destination: Any = None, prefix: str = "", keep_vars: bool = False) -> Any:
        """``nn.Module.state_dict`` with every copy of the stored-only layers (the layout without stored copies)."""
        state = super().state_dict(*args, destination=destination, prefix=prefix, keep_vars=keep_vars)
        if self.storage is not None:
            for name, parameter in self.named_parameters():
                if self.storage.holds(parameter):
                    state[prefix + name] = self.storage.every_copy(parameter)
        return state

    def _load_from_state_dict(self, state_dict: Mapping[str, Any], prefix: str, *args: Any) -> None:
        # every copy held while the layers below load (a state dict has every copy); the post-load hook stores again
        if self.storage is not None:
            self.storage.store(th.arange(self.n_copies))
        super()._load_from_state_dict(state_dict, prefix, *args)


def _store_after_load(group: LayerGroup, incompatible_keys: Any) -> None:
    """After a ``load_state_dict``: hold only the copies of the loaded assignment again (the values changed in place)."""
    if group.storage is not None:
        group.storage.store(group.assignment)
    group.forget_gathers()


class ParameterSharing:
    """Public handle on a policy's sharing scheme: ``policy.sharing``.

    ``sharing.shallow``, ``sharing.deep`` and ``sharing.critic`` are copies of the assignment arrays (numpy
    int, length ``N``). :meth:`fuse` and :meth:`divide` change them together with the parameters and the
    optimizer state. Groups listed as followers of another (by default the critic follows the deep group)
    mirror every operation on it, so their assignments stay equal.

    :param groups: the layer groups by name.
    :param followers: ``{leader: (follower, ...)}``.
    :param optimizer_getter: returns the optimizer holding the groups' parameters (or ``None`` before it exists).
    """

    def __init__(
        self,
        groups: Mapping[str, LayerGroup],
        followers: Mapping[str, Sequence[str]],
        optimizer_getter: Callable[[], th.optim.Optimizer | None],
    ):
        self._groups = dict(groups)
        self._followers = {leader: tuple(names) for leader, names in followers.items()}
        self._optimizer_getter = optimizer_getter

    # -- reading
    @property
    def group_names(self) -> tuple[str, ...]:
        return tuple(self._groups)

    @property
    def n_agents(self) -> int:
        return next(iter(self._groups.values())).n_agents

    def assignment(self, group: str) -> np.ndarray:
        """Copy index of each agent in ``group`` (a copy, ``[N]`` int64)."""
        return self._group(group).assignment.detach().cpu().numpy().copy()

    @property
    def shallow(self) -> np.ndarray:
        return self.assignment("shallow")

    @property
    def deep(self) -> np.ndarray:
        return self.assignment("deep")

    @property
    def critic(self) -> np.ndarray:
        return self.assignment("critic")

    def n_copies(self, group: str) -> int:
        """Number of distinct copies in use in ``group``."""
        return int(np.unique(self.assignment(group)).size)

    def as_dict(self) -> dict[str, np.ndarray]:
        return {name: self.assignment(name) for name in self._groups}

    def __repr__(self) -> str:
        body = ", ".join(f"{name}={self.assignment(name).tolist()}" for name in self._groups)
        return f"ParameterSharing({body})"

    # -- changing
    def fuse(self, group: str, agent: int, copy: int) -> None:
        """Point ``agent`` at ``copy`` in ``group`` (and in its followers).

        :param group: layer group name.
        :param agent: agent index.
        :param copy: a copy already used by another agent of the group.
        """
        layer_group = self._leader_group(group)
        agent = self._check_agent(layer_group, agent)
        copy = checked_int("copy", copy, minimum=0)
        users = np.flatnonzero(self.assignment(group) == copy)
        if copy < 0 or copy >= layer_group.n_copies or users[users != agent].size == 0:
            raise ValueError(
                f"copy={copy} of group {group!r} is used by no other agent; fuse onto a copy in use: "
                f"{sorted(set(self.assignment(group).tolist()) - {int(self.assignment(group)[agent])})}"
            )
        with self._every_copy_stored(group):
            for name in (group, *self._followers.get(group, ())):
                self._reassign(self._group(name), agent, int(copy))

    def divide(self, group: str, agent: int) -> int:
        """Give ``agent`` a fresh copy in ``group`` (and its followers), copying the parameters and optimizer
        moments of the copy it leaves.

        :param group: layer group name.
        :param agent: an agent that shares its copy with at least one other agent.
        :return: the index of the new copy (the lowest unused one).
        """
        layer_group = self._leader_group(group)
        agent = self._check_agent(layer_group, agent)
        assignment = self.assignment(group)
        source = int(assignment[agent])
        if np.count_nonzero(assignment == source) < 2:
            raise ValueError(f"agent {agent} is alone on copy {source} of group {group!r}: there is nothing to divide")
        free = np.setdiff1d(np.arange(layer_group.n_copies), assignment)
        target = int(free[0])
        for name in self._followers.get(group, ()):
            if np.any(self.assignment(name) == target):
                raise ValueError(
                    f"group {name!r} follows {group!r} but no longer mirrors it ({self.assignment(name).tolist()} vs "
                    f"{assignment.tolist()}): copy {target} is in use there"
                )
        with self._every_copy_stored(group):
            for name in (group, *self._followers.get(group, ())):
                follower = self._group(name)
                follower_source = int(follower.assignment[agent])
                self._copy_slot(follower, follower_source, target)
                self._reassign(follower, agent, target)
        return target

    def set_assignment(self, group: str, assignment: Sequence[int] | np.ndarray) -> None:
        """Replace the whole assignment of ``group`` (and its followers), e.g. with a SePS clustering.

        Parameters are not moved: agents pointed at a copy use its current parameters. Copies left unused have
        their optimizer moments cleared.
        """
        self._leader_group(group)
        names = (group, *self._followers.get(group, ()))
        new = {
            name: validate_assignment(assignment, self._group(name).n_agents, self._group(name).n_copies, name)
            for name in names
        }
        with self._every_copy_stored(group):
            for name in names:
                layer_group = self._group(name)
                layer_group.assignment.copy_(th.as_tensor(new[name]))
                self._clear_unused(layer_group)

    @contextmanager
    def changing(self) -> Iterator[None]:
        """A block of several changes (a MADPS round): the layer groups hold every copy until it ends, so the stored
        rows move once for the block instead of once per change. The result is the same either way."""
        with ExitStack() as stack:
            for layer_group in self._groups.values():
                stack.enter_context(layer_group.every_copy_stored())
            yield

    # -- internals
    @contextmanager
    def _every_copy_stored(self, group: str) -> Iterator[None]:
        """Every copy held in ``group`` and its followers while their assignments change (rows are copy indices)."""
        with ExitStack() as stack:
            for name in (group, *self._followers.get(group, ())):
                stack.enter_context(self._group(name).every_copy_stored())
            yield

    def _group(self, name: str) -> LayerGroup:
        if name not in self._groups:
            raise ValueError(f"unknown layer group {name!r}; expected one of {list(self._groups)}")
        return self._groups[name]

    def _leader_group(self, name: str) -> LayerGroup:
        """The group ``name`` if it may be changed directly: a follower only moves with the group it mirrors."""
        for leader, followers in self._followers.items():
            if name in followers:
                raise ValueError(
                    f"group {name!r} follows {leader!r} and moves with it: change {leader!r} instead, or build the policy "
                    f"with critic_follows=None to manage {name!r} on its own"
                )
        return self._group(name)

    @staticmethod
    def _check_agent(group: LayerGroup, agent: int) -> int:
        agent = checked_int("agent", agent, minimum=0)
        if agent >= group.n_agents:
            raise ValueError(f"agent={agent} out of range: expected 0 <= agent < {group.n_agents}")
        return agent

    def _reassign(self, group: LayerGroup, agent: int, copy: int) -> None:
        group.assignment[agent] = copy
        self._clear_unused(group)

    def _clear_unused(self, group: LayerGroup) -> None:
        optimizer = self._optimizer_getter()
        if optimizer is None:
            return
        in_use = th.zeros(group.n_copies, dtype=th.bool, device=group.assignment.device)
        in_use[group.assignment] = True
        unused = ~in_use  # [C]
        for parameter in group.parameters():
            for value in optimizer.state.get(parameter, {}).values():
                if isinstance(value, th.Tensor) and value.shape == parameter.shape:
                    value[unused] = 0.0

    def _copy_slot(self, group: LayerGroup, source: int, target: int) -> None:
        optimizer = self._optimizer_getter()
        with th.no_grad():
            for parameter in group.parameters():
                parameter[target] = parameter[source]
                if optimizer is None:
                    continue
                for value in optimizer.state.get(parameter, {}).values():
                    if isinstance(value, th.Tensor) and value.shape == parameter.shape:
                        value[target] = value[source]


def validate_assignment(assignment: Sequence[int] | np.ndarray, n_agents: int, n_copies: int, name: str) -> np.ndarray:
    """Check an assignment array: length ``n_agents``, integer copy indices in ``[0, n_copies)``.

    :return: the assignment as int64 ``[N]``.
    """
    array = np.asarray(assignment)
    if array.ndim != 1 or array.shape[0] != n_agents:
        raise ValueError(
            f"{name} assignment {array.tolist()} has shape {array.shape}: expected ({n_agents},), one copy per agent"
        )
    if not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"{name} assignment {array.tolist()} must hold integer copy indices")
    if array.size and (array.min() < 0 or array.max() >= n_copies):
        raise ValueError(f"{name} assignment {array.tolist()} has copy indices out of range: expected 0 <= copy < {n_copies}")
    return array.astype(np.int64)
