"""``MultiAgentPolicy``: an SB3 actor-critic whose agents each run their own copy of every layer group.

Actor: a *shallow* group (obs -> 64 -> 64) then a *deep* group (64 -> 64 -> action head); critic: its own
group (obs -> 64 -> 64 -> 1) whose assignment follows the deep group by default, as in the paper's reference
code. Every method takes the agent index of each observation row (``agent_ids``); rows are regrouped
agent-major once per call so each layer is one batched matmul over the agents' gathered copies.

Action masks (discrete actions only) ride along as ``action_masks`` (bool ``[B, A]``, True = available): the
distribution is then sb3-contrib's ``MaskableCategoricalDistribution``, whose masked actions have probability 0.
Without masks the policy takes SB3's ``CategoricalDistribution`` path unchanged.

A *centralised critic* (``centralised_critic=True``, MAPPO's critic) reads the world state of the row's env copy
(``states``, float32 ``[B, W]``: the env's ``state()``, :mod:`sb3_mapd.envs.states`) with the agent's one-hot id
appended, instead of the agent's own observation; the actor still reads only the observation. Its copies are shared
and divided like those of any other critic.

Agents whose observation spaces differ share one padded observation space ``O_P`` (SuperSuit's zero-padding at the
end, :mod:`sb3_mapd.envs.padding`); the policy then keeps every agent's true observation shape
(``observation_shapes``, saved with the model), so :meth:`MultiAgentPolicy.predict` and
:meth:`MultiAgentPolicy.agent_features` also take an agent's true-size observation and pad it into ``O_P``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.maskable.distributions import MaskableCategoricalDistribution
from stable_baselines3.common.distributions import CategoricalDistribution, DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_mapd.common.validation import checked_int
from sb3_mapd.envs.padding import Shape, pad_observation
from sb3_mapd.policies.layers import AgentMajorLayout, StackedLinear, StackedMLP
from sb3_mapd.policies.sharing import GROUP_NAMES, LayerGroup, ParameterSharing, validate_assignment

SHARING_MODES = ("nps", "fps", "fps_id", "madps")
INIT_MODES = ("identical", "different")
CRITIC_FOLLOWS = ("deep", "shallow", None)

SharingSpec = str | Mapping[str, Sequence[int] | np.ndarray]
#: Action masks as accepted by the policy: bool (or 0/1 integer) ``[B, A]``, True / 1 = the action is available.
MaskLike = th.Tensor | np.ndarray


def initial_assignments(sharing: SharingSpec, n_agents: int) -> dict[str, np.ndarray]:
    """Shallow and deep assignment arrays of a sharing mode name or an explicit mapping.

    :param sharing: ``"nps"`` (all independent), ``"fps"`` / ``"fps_id"`` (one copy for all), ``"madps"``
        (shallow shared, deep independent), or ``{"shallow": [...], "deep": [...], "critic": [...]}`` (critic
        optional). SePS clusters are set by :class:`sb3_mapd.seps.SePSCallback` on a model started with ``"fps"``
        (every group), or with ``"madps"`` and ``groups=["shallow"]`` (the zoo starts ``seps`` and ``seps_shallow``).
    :param n_agents: ``N``.
    :return: ``{"shallow": [N], "deep": [N]}`` and ``"critic"`` if given explicitly.
    """
    independent = np.arange(n_agents, dtype=np.int64)
    shared = np.zeros(n_agents, dtype=np.int64)
    if isinstance(sharing, str):
        modes = {
            "nps": (independent, independent),
            "fps": (shared, shared),
            "fps_id": (shared, shared),
            "madps": (shared, independent),
        }
        if sharing not in modes:
            raise ValueError(f"sharing={sharing!r}: expected one of {list(modes)} or a mapping of assignment arrays")
        shallow, deep = modes[sharing]
        return {"shallow": shallow.copy(), "deep": deep.copy()}
    if not isinstance(sharing, Mapping):
        raise ValueError(f"sharing={sharing!r}: expected a mode name {list(SHARING_MODES)} or a mapping of assignment arrays")
    unknown = set(sharing) - set(GROUP_NAMES)
    if unknown or not {"shallow", "deep"} <= set(sharing):
        raise ValueError(f"sharing keys {sorted(sharing)}: expected 'shallow' and 'deep' (and optionally 'critic')")
    return {name: validate_assignment(sharing[name], n_agents, n_agents, name) for name in sharing}


def checked_observation_shapes(
    shapes: Sequence[Sequence[int]] | None, n_agents: int, observation_space: spaces.Space
) -> tuple[Shape, ...] | None:
    """Validate the agents' true observation shapes of a padded observation space ``O_P``.

    :param shapes: one shape per agent, or ``None``
    :param n_agents: ``N``
    :param observation_space: the padded space ``O_P`` (a ``Box``)
    :return: the shapes as tuples, or ``None``
    :raises ValueError: naming the bad value: not ``N`` shapes, a shape of another rank than ``O_P``, larger than it,
        or shapes whose largest sizes are not ``O_P``'s shape
    """
    if shapes is None:
        return None
    padded = tuple(getattr(observation_space, "shape", None) or ())
    try:
        checked = tuple(tuple(int(size) for size in shape) for shape in shapes)
    except (TypeError, ValueError):
        raise ValueError(f"observation_shapes={shapes!r}: expected one shape (a list of ints) per agent") from None
    if len(checked) != n_agents:
        raise ValueError(f"observation_shapes has {len(checked)} shapes: expected one per agent ({n_agents})")
    for agent, shape in enumerate(checked):
        if len(shape) != len(padded) or any(size < 1 or size > p for size, p in zip(shape, padded)):
            raise ValueError(
                f"observation_shapes[{agent}]={shape}: expected a shape of rank {len(padded)} with positive sizes no "
                f"larger than the padded observation space {padded}"
            )
    if tuple(int(size) for size in np.max(checked, axis=0)) != padded:
        raise ValueError(
            f"observation_shapes={[list(s) for s in checked]}: their largest sizes {tuple(np.max(checked, axis=0).tolist())} "
            f"should make up the padded observation space {padded}"
        )
    return checked


class MultiAgentPolicy(ActorCriticPolicy):
    """Actor-critic policy with per-agent layer groups for ``N`` agents.

    :param observation_space: one agent's observation space (a ``Box``).
    :param action_space: one agent's action space (``Discrete`` or ``Box``).
    :param lr_schedule: learning-rate schedule.
    :param n_agents: number of agents ``N``.
    :param sharing: ``"nps" | "fps" | "fps_id" | "madps"`` or explicit assignment arrays (see
        :func:`initial_assignments`).
    :param init: ``"identical"``: all copies of a group start from identical weights (the paper's case study);
        ``"different"``: each copy is initialised independently.
    :param one_hot_id: append a one-hot agent id to the observation (default: only for ``"fps_id"``).
    :param shallow_arch: hidden widths of the shallow group (obs -> ...).
    :param deep_arch: hidden widths of the deep group before the action head.
    :param critic_arch: hidden widths of the critic (obs -> ... -> 1).
    :param critic_follows: ``"deep"`` (default), ``"shallow"`` or ``None`` (independent; starts as the deep
        assignment unless ``sharing`` gives ``"critic"``).
    :param activation_fn: activation between layers (ReLU, as the paper).
    :param ortho_init: orthogonal initialisation with SB3's gains (sqrt(2) hidden, 0.01 policy head, 1 value).
    :param log_std_init: initial log standard deviation for continuous actions (one per copy and action).
    :param centralised_critic: the critic reads the world state of each row's copy and the agent's one-hot id
        (``[W + N]``) instead of the observation (MAPPO); ``forward``, ``evaluate_actions`` and ``predict_values`` then
        take ``states [B, W]``. Needs ``state_dim``.
    :param state_dim: ``W``, the size of the world state (set by :class:`~sb3_mapd.MultiAgentPPO` from the env's
        ``state_space``); only with ``centralised_critic``.
    :param observation_shapes: every agent's true observation shape when ``observation_space`` is the padded common
        space ``O_P`` of agents whose spaces differ (``N`` shapes of the rank of ``observation_space``, none larger
        than it, their largest sizes making it up); ``None`` when every agent observes ``observation_space`` itself.
    :param kwargs: passed on to SB3's ``ActorCriticPolicy`` (optimizer class and kwargs, features extractor).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        n_agents: int = 1,
        sharing: SharingSpec = "nps",
        init: str = "identical",
        one_hot_id: bool | None = None,
        shallow_arch: Sequence[int] = (64, 64),
        deep_arch: Sequence[int] = (64,),
        critic_arch: Sequence[int] = (64, 64),
        critic_follows: str | None = "deep",
        activation_fn: type[nn.Module] = nn.ReLU,
        ortho_init: bool = True,
        log_std_init: float = 0.0,
        use_sde: bool = False,
        net_arch: Any = None,
        observation_shapes: Sequence[Sequence[int]] | None = None,
        centralised_critic: bool = False,
        state_dim: int | None = None,
        **kwargs: Any,
    ):
        n_agents = checked_int("n_agents", n_agents)
        if not isinstance(centralised_critic, bool | np.bool_):
            raise ValueError(f"centralised_critic={centralised_critic!r}: expected True or False")
        if centralised_critic:
            if state_dim is None:
                raise ValueError(
                    "centralised_critic=True needs state_dim, the size of the env's world state (MultiAgentPPO sets it "
                    "from the env's state_space)"
                )
            state_dim = checked_int("state_dim", state_dim)
        elif state_dim is not None:
            raise ValueError(f"state_dim={state_dim!r} is used only by a centralised critic: pass centralised_critic=True")
        if not isinstance(action_space, spaces.Discrete | spaces.Box):
            raise ValueError(f"action space {action_space} is not supported: expected Discrete or Box")
        if isinstance(action_space, spaces.Box) and len(action_space.shape) != 1:
            raise ValueError(f"Box action space of shape {action_space.shape} is not supported: expected a 1-D Box")
        if not isinstance(observation_space, spaces.Box):
            raise ValueError(f"observation space {observation_space} is not supported: expected a Box")
        if use_sde:
            raise ValueError("use_sde=True is not supported by MultiAgentPolicy: expected use_sde=False")
        if net_arch is not None:
            raise ValueError(f"net_arch={net_arch!r} is not used: set shallow_arch, deep_arch and critic_arch instead")
        if init not in INIT_MODES:
            raise ValueError(f"init={init!r}: expected one of {list(INIT_MODES)}")
        if critic_follows not in CRITIC_FOLLOWS:
            raise ValueError(f"critic_follows={critic_follows!r}: expected one of {list(CRITIC_FOLLOWS)}")
        for name, arch in (("shallow_arch", shallow_arch), ("deep_arch", deep_arch), ("critic_arch", critic_arch)):
            if any(int(width) < 1 for width in arch):
                raise ValueError(f"{name}={list(arch)}: expected positive layer widths")
        if len(shallow_arch) == 0:
            raise ValueError("shallow_arch=[]: expected at least one hidden layer in the shallow group")
        self.n_agents = int(n_agents)
        self.observation_shapes = checked_observation_shapes(observation_shapes, self.n_agents, observation_space)
        self.sharing_spec = sharing
        self._initial = initial_assignments(sharing, self.n_agents)
        self.init = init
        self.one_hot_id = bool(sharing == "fps_id") if one_hot_id is None else bool(one_hot_id)
        self.shallow_arch = [int(w) for w in shallow_arch]
        self.deep_arch = [int(w) for w in deep_arch]
        self.critic_arch = [int(w) for w in critic_arch]
        self.critic_follows = critic_follows
        self.centralised_critic = bool(centralised_critic)
        self.state_dim = state_dim
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            activation_fn=activation_fn,
            ortho_init=ortho_init,
            log_std_init=log_std_init,
            use_sde=False,
            **kwargs,
        )

    # -- construction
    def _build(self, lr_schedule: Schedule) -> None:
        n, act = self.n_agents, self.activation_fn
        in_dim = self.features_dim + (n if self.one_hot_id else 0)
        continuous = isinstance(self.action_dist, DiagGaussianDistribution)
        action_dim = int(self.action_space.shape[0]) if continuous else int(self.action_space.n)

        shallow = StackedMLP(n, [in_dim, *self.shallow_arch], act, activate_last=True)
        deep_modules: dict[str, nn.Module] = {}
        width = self.shallow_arch[-1]
        if self.deep_arch:
            deep_modules["body"] = StackedMLP(n, [width, *self.deep_arch], act, activate_last=True)
            width = self.deep_arch[-1]
        deep_modules["head"] = StackedLinear(n, width, action_dim)
        extras = {"log_std": nn.Parameter(th.full((n, action_dim), float(self.log_std_init)))} if continuous else None
        critic_in_dim = self.state_dim + n if self.centralised_critic else in_dim
        critic = StackedMLP(n, [critic_in_dim, *self.critic_arch, 1], act)

        critic_assignment = self._initial.get("critic")
        if critic_assignment is None:
            critic_assignment = self._initial["shallow" if self.critic_follows == "shallow" else "deep"]
        elif self.critic_follows is not None and not np.array_equal(critic_assignment, self._initial[self.critic_follows]):
            raise ValueError(
                f"critic assignment {critic_assignment.tolist()} differs from the {self.critic_follows} assignment it "
                f"follows ({self._initial[self.critic_follows].tolist()}); pass critic_follows=None for an independent critic"
            )
        # masked twin of the categorical action distribution (used only when action masks are given)
        self.masked_action_dist = None if continuous else MaskableCategoricalDistribution(action_dim)
        self.groups = nn.ModuleDict(
            {
                "shallow": LayerGroup({"body": shallow}, self._initial["shallow"]),
                "deep": LayerGroup(deep_modules, self._initial["deep"], extras),
                "critic": LayerGroup({"body": critic}, critic_assignment),
            }
        )
        self._initialise_weights()
        if self.optimizer_class is th.optim.Adam and not {"fused", "foreach"} & set(self.optimizer_kwargs):
            # one fused kernel over all stacked copies: half the time of the per-tensor loop torch picks on CPU
            self.optimizer_kwargs = {**self.optimizer_kwargs, "fused": True}
        for group in self.groups.values():  # the layers hold only the copies in use (sb3_mapd.policies.storage)
            group.store_copies_in_use()
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
        for group in self.groups.values():
            if group.storage is not None:
                group.storage.optimizer = self.optimizer

    def _initialise_weights(self) -> None:
        same = self.init == "identical"
        hidden_gain = math.sqrt(2) if self.ortho_init else 1.0
        for group in self.groups.values():
            for module in group.modules():
                if isinstance(module, StackedLinear):
                    module.reset_parameters(gain=hidden_gain, same=same)
        if self.ortho_init:
            self.groups["deep"].nets["head"].reset_parameters(gain=0.01, same=same)
            self.groups["critic"].nets["body"].layers[-1].reset_parameters(gain=1.0, same=same)

    @contextmanager
    def reusing_gathers(self) -> Iterator[None]:
        """A block without optimizer steps (a rollout) in which every layer reuses the copies it gathers without
        autograd while its parameters and its agents' copies stay the same (:meth:`StackedLinear.reusing_gathers`):
        the same values as gathering at every forward pass."""
        with ExitStack() as stack:
            for module in self.groups.modules():
                if isinstance(module, StackedLinear):
                    stack.enter_context(module.reusing_gathers())
            yield

    @property
    def sharing(self) -> ParameterSharing:
        """The sharing scheme: assignment arrays and the fuse / divide operations."""
        followers = {self.critic_follows: ("critic",)} if self.critic_follows else {}
        return ParameterSharing(self.groups, followers, lambda: getattr(self, "optimizer", None))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        for key in ("net_arch", "use_sde", "squash_output", "full_std", "use_expln"):
            data.pop(key, None)
        sharing = self.sharing_spec
        if not isinstance(sharing, str):
            sharing = {name: np.asarray(value).tolist() for name, value in sharing.items()}
        data.update(
            n_agents=self.n_agents,
            sharing=sharing,
            init=self.init,
            one_hot_id=self.one_hot_id,
            shallow_arch=self.shallow_arch,
            deep_arch=self.deep_arch,
            critic_arch=self.critic_arch,
            critic_follows=self.critic_follows,
        )
        if self.centralised_critic:
            data.update(centralised_critic=True, state_dim=self.state_dim)
        if self.observation_shapes is not None:
            data["observation_shapes"] = [list(shape) for shape in self.observation_shapes]
        return data

    # -- core computation
    def _agent_ids_for(self, n_rows: int, agent_ids: th.Tensor | np.ndarray | int | None) -> th.Tensor:
        """Agent index of each row: given, broadcast from one int, or SuperSuit slot order (row % N)."""
        if agent_ids is None:
            if n_rows % self.n_agents != 0:
                raise ValueError(
                    f"{n_rows} observation rows are not a whole number of the {self.n_agents} agents' slots: pass agent_ids"
                )
            return th.arange(n_rows, device=self.device) % self.n_agents
        raw = th.as_tensor(agent_ids, device=self.device)
        if raw.is_floating_point() or raw.is_complex() or raw.dtype == th.bool:
            raise ValueError(f"agent_ids={np.asarray(agent_ids).tolist()!r}: expected integer agent indices, got {raw.dtype}")
        ids = raw.long().reshape(-1)
        if ids.numel() == 1 and n_rows != 1:
            ids = ids.expand(n_rows)
        if ids.numel() != n_rows:
            raise ValueError(f"agent_ids has {ids.numel()} entries for {n_rows} observation rows")
        if n_rows and (int(ids.min()) < 0 or int(ids.max()) >= self.n_agents):
            raise ValueError(f"agent_ids {ids.unique().tolist()} out of range: expected 0 <= id < {self.n_agents}")
        return ids

    def _rows_of_agents(
        self, n_rows: int, agent_ids: th.Tensor | np.ndarray | int | None
    ) -> tuple[th.Tensor, AgentMajorLayout]:
        """Checked agent index of each row ``[B]`` and the agent-major layout of the rows.

        Rollouts pass one slot -> agent tensor at every step and the stratified buffer one agent-id tensor per
        minibatch size, so the last result is kept for that tensor and reused while its values are those it was
        checked with (compared, so that an in-place change is seen).
        """
        cache = self.__dict__.get("_rows_cache")
        if isinstance(agent_ids, th.Tensor):
            if (
                cache is not None
                and cache[0] is agent_ids
                and cache[1].shape == agent_ids.shape
                and cache[2].shape[0] == n_rows
                and th.equal(cache[1], agent_ids)
            ):
                return cache[2], cache[3]
        ids = self._agent_ids_for(n_rows, agent_ids)
        layout = AgentMajorLayout.from_agent_ids(ids, self.n_agents)
        if isinstance(agent_ids, th.Tensor):
            self.__dict__["_rows_cache"] = (agent_ids, agent_ids.detach().clone(), ids, layout)
        return ids, layout

    def _agent_inputs(self, obs: PyTorchObs, agent_ids: th.Tensor) -> th.Tensor:
        features = self.extract_features(obs, self.features_extractor)  # [B, D]
        if self.one_hot_id:
            features = th.cat([features, nn.functional.one_hot(agent_ids, self.n_agents).to(features.dtype)], dim=1)
        return features

    def _actor_heads(self, x: th.Tensor) -> tuple[th.Tensor, th.Tensor | None]:
        """Agent-major actor: ``x [N, B, D]`` -> action logits or means ``[N, B, A]`` and log std ``[N, 1, A]``."""
        shallow, deep = self.groups["shallow"], self.groups["deep"]
        latent = shallow.nets["body"](x, shallow.plan)  # [N, B, H]
        if "body" in deep.nets:
            latent = deep.nets["body"](latent, deep.plan)  # [N, B, H']
        out = deep.nets["head"](latent, deep.plan)  # [N, B, A]
        log_std = deep.extras["log_std"][deep.assignment].unsqueeze(1) if "log_std" in deep.extras else None  # [N, 1, A]
        return out, log_std

    def _states_for(self, states: th.Tensor | np.ndarray | None, n_rows: int) -> th.Tensor | None:
        """The world states of a batch as a float tensor ``[B, W]`` for a centralised critic, ``None`` otherwise.

        :raises ValueError: for missing states with a centralised critic, states given to a critic of observations, or
            states of a wrong shape
        """
        if not self.centralised_critic:
            if states is not None:
                raise ValueError("states were given but this policy's critic reads observations (centralised_critic=False)")
            return None
        if states is None:
            raise ValueError(
                f"this policy's critic is centralised: pass states=[{n_rows}, {self.state_dim}], the world state of each "
                "row's env copy"
            )
        tensor = th.as_tensor(states, device=self.device)
        if tensor.dim() == 1 and n_rows == 1:
            tensor = tensor.unsqueeze(0)
        if tuple(tensor.shape) != (n_rows, self.state_dim):
            raise ValueError(f"states of shape {tuple(tensor.shape)}: expected ({n_rows}, {self.state_dim}), one per row")
        return tensor.to(th.float32)  # [B, W]

    def _critic_inputs(self, states: th.Tensor, agent_ids: th.Tensor) -> th.Tensor:
        """A centralised critic's input: the world state and the agent's one-hot id, ``[B, W + N]``."""
        return th.cat([states, nn.functional.one_hot(agent_ids, self.n_agents).to(states.dtype)], dim=1)

    def _critic(self, x: th.Tensor) -> th.Tensor:
        critic = self.groups["critic"]
        return critic.nets["body"](x, critic.plan)  # [N, B, 1]

    def _masks_for(self, action_masks: MaskLike | None, n_rows: int) -> th.Tensor | None:
        """Action masks as a bool tensor ``[B, A]`` on the policy's device, checked for dtype and shape.

        :param action_masks: ``None``, or bool / integer masks ``[B, A]`` (``[A]`` for a single row)
        :param n_rows: ``B``, the number of observation rows
        :raises ValueError: for masks with a continuous action space, a float or other dtype, or a wrong shape
        """
        if action_masks is None:
            return None
        if self.masked_action_dist is None:
            raise ValueError(
                f"action masks were given but the action space is {self.action_space}: masks need a Discrete action space"
            )
        try:
            masks = th.as_tensor(action_masks, device=self.device)
        except (TypeError, ValueError, RuntimeError):
            dtype = getattr(action_masks, "dtype", type(action_masks).__name__)
            expected = "expected bool (or 0/1 integers), True = action available"
            raise ValueError(f"action_masks of dtype {dtype}: {expected}") from None
        if masks.dtype != th.bool:
            if masks.is_floating_point() or masks.is_complex():
                raise ValueError(
                    f"action_masks of dtype {masks.dtype}: expected bool (or 0/1 integers), True = action available"
                )
            masks = masks != 0
        n_actions = self.masked_action_dist.action_dim
        if masks.dim() == 1 and n_rows == 1:
            masks = masks.unsqueeze(0)  # [1, A]
        if tuple(masks.shape) != (n_rows, n_actions):
            raise ValueError(
                f"action_masks of shape {tuple(masks.shape)}: expected ({n_rows}, {n_actions}), one row of "
                f"{n_actions} actions per observation"
            )
        return masks  # [B, A]

    def _distribution(self, out: th.Tensor, log_std: th.Tensor | None, masks: th.Tensor | None = None) -> Distribution:
        """The action distribution of actor outputs ``[B, A]``; masked (sb3-contrib's) when ``masks [B, A]`` are given."""
        if masks is not None:
            distribution = self.masked_action_dist.proba_distribution(action_logits=out)
            distribution.apply_masking(masks)
            return distribution
        if isinstance(self.action_dist, CategoricalDistribution):
            return self.action_dist.proba_distribution(action_logits=out)
        return self.action_dist.proba_distribution(out, log_std.expand_as(out))

    def _flat_heads(
        self,
        obs: PyTorchObs,
        agent_ids: th.Tensor | np.ndarray | int | None,
        with_actor: bool = True,
        with_critic: bool = True,
        states: th.Tensor | np.ndarray | None = None,
    ) -> tuple[th.Tensor | None, th.Tensor | None, th.Tensor | None]:
        """Actor outputs ``[B, A]``, log std ``[B, A]`` and values ``[B, 1]`` for a flat batch (a centralised critic
        reads ``states [B, W]``)."""
        ids, layout = self._rows_of_agents(obs.shape[0], agent_ids)
        critic_states = self._states_for(states, obs.shape[0]) if with_critic else None
        x = layout.to_agent_major(self._agent_inputs(obs, ids))  # [N, B_max, D]
        out = log_std = values = None
        if with_actor:
            out_major, log_std_major = self._actor_heads(x)
            out = layout.from_agent_major(out_major)  # [B, A]
            if log_std_major is not None:
                log_std = layout.from_agent_major(log_std_major.expand_as(out_major))  # [B, A]
        if with_critic:
            if critic_states is not None:
                x = layout.to_agent_major(self._critic_inputs(critic_states, ids))  # [N, B_max, W + N]
            values = layout.from_agent_major(self._critic(x))  # [B, 1]
        return out, log_std, values

    # -- SB3 interface, with the agent index of each row
    def forward(
        self,
        obs: PyTorchObs,
        deterministic: bool = False,
        agent_ids: th.Tensor | np.ndarray | int | None = None,
        action_masks: MaskLike | None = None,
        states: th.Tensor | np.ndarray | None = None,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Actions, values and log-probabilities of the actions (SB3's ``forward``).

        :param action_masks: bool ``[B, A]`` (True = available), or ``None`` for no masking
        :param states: the world states ``[B, W]`` of the rows' copies, for a centralised critic only
        """
        masks = self._masks_for(action_masks, obs.shape[0])
        out, log_std, values = self._flat_heads(obs, agent_ids, states=states)
        distribution = self._distribution(out, log_std, masks)
        actions = distribution.get_actions(deterministic=deterministic)
        log_prob = distribution.log_prob(actions)
        actions = actions.reshape((-1, *self.action_space.shape))  # type: ignore[misc]
        return actions, values, log_prob

    def evaluate_actions(
        self,
        obs: PyTorchObs,
        actions: th.Tensor,
        agent_ids: th.Tensor | np.ndarray | int | None = None,
        action_masks: MaskLike | None = None,
        states: th.Tensor | np.ndarray | None = None,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """Values, log-probabilities and entropy of ``actions`` (SB3's ``evaluate_actions``).

        :param action_masks: bool ``[B, A]`` masks the actions were sampled under, or ``None``
        :param states: the world states ``[B, W]`` of the rows' copies, for a centralised critic only
        """
        masks = self._masks_for(action_masks, obs.shape[0])
        out, log_std, values = self._flat_heads(obs, agent_ids, states=states)
        distribution = self._distribution(out, log_std, masks)
        return values, distribution.log_prob(actions), distribution.entropy()

    def get_distribution(
        self,
        obs: PyTorchObs,
        agent_ids: th.Tensor | np.ndarray | int | None = None,
        action_masks: MaskLike | None = None,
    ) -> Distribution:
        """Each row's own agent's action distribution (masked when ``action_masks [B, A]`` are given)."""
        masks = self._masks_for(action_masks, obs.shape[0])
        out, log_std, _ = self._flat_heads(obs, agent_ids, with_critic=False)
        return self._distribution(out, log_std, masks)

    def predict_values(
        self,
        obs: PyTorchObs,
        agent_ids: th.Tensor | np.ndarray | int | None = None,
        states: th.Tensor | np.ndarray | None = None,
    ) -> th.Tensor:
        """The critic's values ``[B, 1]``; a centralised critic reads ``states [B, W]``."""
        _, _, values = self._flat_heads(obs, agent_ids, with_actor=False, states=states)
        return values

    def _predict(
        self,
        observation: PyTorchObs,
        deterministic: bool = False,
        agent_ids: th.Tensor | np.ndarray | int | None = None,
        action_masks: MaskLike | None = None,
    ) -> th.Tensor:
        return self.get_distribution(observation, agent_ids, action_masks).get_actions(deterministic=deterministic)

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        agent_ids: np.ndarray | int | None = None,
        action_masks: MaskLike | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for observations of the vec env (rows in slot order) or of given agents.

        :param observation: ``[B, D]`` rows of the vec env (agent ``row % N`` when ``agent_ids`` is None), or one
            observation ``[D]`` with ``agent_ids`` an int.
        :param agent_ids: agent index of each row (``[B]``) or one int for all rows: act as that agent.
        :param action_masks: available actions of each row, bool (or 0/1 integers) ``[B, A]`` (``[A]`` with one
            unbatched observation), e.g. ``env.get_action_masks()``; ``None`` samples from all actions.
        :return: actions and the (unused) state; for 0 rows, an empty array of actions ``[0, *action_shape]`` (``[0]``
            for discrete actions), whatever the action space.
        :raises ValueError: for observations holding NaN or infinite values, masks of a wrong shape or dtype, masks with
            values other than 0/1, a row that allows no action, or masks with a continuous action space
        """
        self.set_training_mode(False)
        if self.observation_shapes is not None:
            observation = self.padded_observation(observation, agent_ids)
        obs_tensor, vectorized = self.obs_to_tensor(observation)
        if not vectorized and agent_ids is None:
            raise ValueError("one unbatched observation needs agent_ids: the agent to act as")
        if vectorized and obs_tensor.shape[0] == 0:
            return np.zeros((0, *self.action_space.shape), dtype=self.action_space.dtype), state
        finite = th.isfinite(obs_tensor).reshape(obs_tensor.shape[0], -1).all(dim=1)  # [B]
        if not bool(finite.all()):
            row = int((~finite).nonzero()[0, 0])
            values = obs_tensor[row].reshape(-1)
            column = int((~th.isfinite(values)).nonzero()[0, 0])
            where = f"row {row}, entry {column}" if vectorized else f"entry {column}"
            raise ValueError(
                f"observation {where} is {float(values[column])}: expected finite values (NaN or infinite observations "
                "give no action distribution)"
            )
        masks = self._checked_user_masks(action_masks, obs_tensor.shape[0])
        with th.no_grad():
            actions = self._predict(obs_tensor, deterministic=deterministic, agent_ids=agent_ids, action_masks=masks)
        actions = actions.cpu().numpy().reshape((-1, *self.action_space.shape))  # type: ignore[misc]
        if isinstance(self.action_space, spaces.Box):
            actions = np.clip(actions, self.action_space.low, self.action_space.high)
        if not vectorized:
            actions = actions.squeeze(axis=0)
        return actions, state

    def _checked_user_masks(self, action_masks: MaskLike | None, n_rows: int) -> th.Tensor | None:
        """:meth:`_masks_for` plus the value checks of masks a user passes: 0/1 entries, an available action per row.

        :raises ValueError: naming the bad dtype, shape, value or row
        """
        if action_masks is None:
            return None
        masks = self._masks_for(action_masks, n_rows)  # [B, A]
        values = th.as_tensor(action_masks, device=self.device)
        if values.dtype != th.bool and bool(((values != 0) & (values != 1)).any()):
            raise ValueError(f"action_masks holds values {values.unique().tolist()}: expected only 0 and 1 (or bools)")
        empty = (~masks.any(dim=1)).nonzero()  # [K, 1] rows without an available action
        if empty.numel():
            raise ValueError(f"action_masks row {int(empty[0, 0])} allows no action: expected at least one True per row")
        return masks

    # -- agents whose observation spaces differ: the padded space O_P
    def padded_observation(self, observation: np.ndarray, agent_ids: np.ndarray | int | None = None) -> np.ndarray:
        """Observations in the padded space ``O_P``: given in it, or the true-size observations of ``agent_ids``
        zero-padded at the end as SuperSuit pads them. Without :attr:`observation_shapes`, ``observation`` itself.

        :param observation: ``[B, *O_P]`` / ``[*O_P]``, or ``[B, *shape_i]`` / ``[*shape_i]`` for agents whose true
            shape is ``shape_i``
        :param agent_ids: agent index of each row, or one int (needed for true-size observations)
        :return: the observations in ``O_P``
        :raises ValueError: for a true-size observation without ``agent_ids``, or a shape that is neither ``O_P`` nor
            the true shape of every agent in ``agent_ids``
        """
        if self.observation_shapes is None or isinstance(observation, dict):
            return observation
        obs = np.asarray(observation)
        padded = tuple(self.observation_space.shape)
        if obs.shape[obs.ndim - len(padded) :] == padded:
            return observation
        shape = obs.shape if obs.ndim == len(padded) else obs.shape[1:]
        known = sorted({tuple(s) for s in self.observation_shapes})
        if agent_ids is None:
            raise ValueError(
                f"observation of shape {shape}: expected the padded shape {padded}, or an agent's true shape (one of "
                f"{known}) with agent_ids"
            )
        ids = np.asarray(agent_ids).reshape(-1)
        if ids.dtype.kind not in "iu" or ids.size == 0 or ids.min() < 0 or ids.max() >= self.n_agents:
            raise ValueError(f"agent_ids={ids.tolist()!r}: expected integer agent indices in [0, {self.n_agents})")
        true_shapes = np.asarray(self.observation_shapes)  # [N, R]
        if len(shape) == true_shapes.shape[1]:
            wrong = np.unique(ids[(true_shapes[ids] != np.asarray(shape)).any(axis=1)]).tolist()  # agents of another shape
        else:
            wrong = np.unique(ids).tolist()
        if wrong:
            raise ValueError(
                f"observation of shape {shape} for agents {wrong}, whose true shape is "
                f"{tuple(self.observation_shapes[wrong[0]])}: expected an agent's true shape or the padded shape {padded}"
            )
        return pad_observation(obs, padded)

    def _pooled_in_padded_space(self, obs: th.Tensor | np.ndarray) -> th.Tensor | np.ndarray:
        """Pooled observations ``[M, *O_P]``, or ``[M, *shape_i]`` of an agent's true shape padded into ``O_P``.

        :raises ValueError: for a shape that is neither ``O_P`` nor an agent's true shape
        """
        padded = tuple(self.observation_space.shape)
        shape = tuple(obs.shape[1:])
        if shape == padded:
            return obs
        if shape not in {tuple(s) for s in self.observation_shapes}:
            known = sorted({tuple(s) for s in self.observation_shapes})
            raise ValueError(
                f"pooled observations of shape {tuple(obs.shape)}: expected [M, *{padded}] (the padded space) or "
                f"[M, *shape] with an agent's true shape (one of {known})"
            )
        widths = [p - t for t, p in zip(reversed(shape), reversed(padded))]  # last axis first, as F.pad reads them
        return nn.functional.pad(th.as_tensor(obs, dtype=th.float32), [w for width in widths for w in (0, width)])

    # -- every agent on one observation set (MAPD)
    def agent_features(self, obs: th.Tensor | np.ndarray, action_masks: MaskLike | None = None) -> th.Tensor:
        """Every agent's action distribution on every observation: the policy features MAPD encodes.

        :param obs: pooled observations ``[M, D]``; with :attr:`observation_shapes`, in the padded space ``O_P`` or of
            one agent's true shape ``[M, D_i]`` (zero-padded into ``O_P`` here, as SuperSuit pads).
        :param action_masks: available actions at each pooled observation, bool ``[M, A]`` (the mask the env
            reported with the observation; every agent is evaluated under it), or ``None``. Masked features are the
            probabilities of the masked distribution: unavailable actions at exactly 0, the rest renormalised.
        :return: ``[N, M, A]`` action probabilities (discrete) or ``[N, M, 2A]`` means and standard deviations
            (continuous).
        :raises ValueError: for masks of a wrong shape or dtype, or masks with a continuous action space
        """
        if self.observation_shapes is not None:
            obs = self._pooled_in_padded_space(obs)  # [M, *O_P]
        obs_tensor = th.as_tensor(obs, dtype=th.float32, device=self.device)
        masks = self._masks_for(action_masks, obs_tensor.shape[0])  # [M, A]
        with th.no_grad():
            features = self.extract_features(obs_tensor, self.features_extractor)  # [M, D]
            n, m = self.n_agents, features.shape[0]
            x = features.unsqueeze(0).expand(n, m, features.shape[1])  # [N, M, D]
            if self.one_hot_id:
                one_hot = th.eye(n, dtype=features.dtype, device=features.device)  # [N, N]
                x = th.cat([x, one_hot.unsqueeze(1).expand(n, m, n)], dim=2)  # [N, M, D + N]
            out, log_std = self._actor_heads(x.contiguous())  # [N, M, A], [N, 1, A]
            if log_std is None and masks is not None:
                distribution = self._distribution(out.reshape(n * m, -1), None, masks.repeat(n, 1))  # [N * M, A]
                return distribution.distribution.probs.reshape(out.shape)  # [N, M, A]
            if log_std is None:
                return th.softmax(out, dim=-1)
            return th.cat([out, log_std.exp().expand_as(out)], dim=-1)

    def untrained_features(self, n_obs: int, action_masks: MaskLike | None = None) -> th.Tensor:
        """The policy features of a policy that has learned nothing (an actor head whose output is 0), the reference
        from which MADPS measures how far the agents' policies have moved.

        Discrete actions: the uniform distribution over the available actions; continuous: mean 0 and the standard
        deviation ``exp(log_std_init)``. SB3's action head starts close to this (its last layer is initialised with
        gain 0.01).

        :param n_obs: ``M``, the number of pooled observations
        :param action_masks: available actions at each observation, bool ``[M, A]``, or ``None``
        :return: ``[1, M, P]`` features laid out as those of :meth:`agent_features`
        :raises ValueError: for masks of a wrong shape or dtype, or masks with a continuous action space
        """
        masks = self._masks_for(action_masks, n_obs)  # [M, A]
        if self.masked_action_dist is None:  # continuous
            action_dim = int(self.action_space.shape[0])
            mean = th.zeros((1, n_obs, action_dim), device=self.device)  # [1, M, A]
            return th.cat([mean, th.full_like(mean, math.exp(self.log_std_init))], dim=-1)  # [1, M, 2A]
        if masks is None:
            masks = th.ones((n_obs, self.masked_action_dist.action_dim), dtype=th.bool, device=self.device)  # [M, A]
        available = masks.float()  # [M, A]
        return (available / available.sum(dim=-1, keepdim=True).clamp(min=1.0)).unsqueeze(0)  # [1, M, A]
