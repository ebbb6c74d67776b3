"""``MultiAgentPPO``: SB3's PPO with one policy per agent and any pattern of parameter sharing between them.

Built the way sb3-contrib builds its PPO variants: it subclasses ``PPO``, declares ``policy_aliases``,
swaps the rollout buffer in ``_setup_model`` and overrides only what differs: ``collect_rollouts`` and
``train`` pass the agent index of every row to the policy.

Action masks follow sb3-contrib's ``MaskablePPO``: when the env reports masks (detected once per env, after its first
reset in ``learn``; see :mod:`sb3_mapd.common.masking`), every rollout step reads them, samples under them, stores them in
the rollout buffer next to the agent identities, and ``train`` evaluates the stored actions under the stored masks.
Without masks nothing of this runs.

A centralised critic (``policy_kwargs=dict(centralised_critic=True)``, MAPPO's critic) reads the world state of every
slot's copy: the model sizes it from the env's ``state_space``, every rollout step reads ``get_states()`` and stores the
states next to the observations, truncated episodes are bootstrapped from the ``terminal_state`` of their last step,
and ``train`` evaluates the critic on the stored states (:mod:`sb3_mapd.envs.states`). Without it nothing of this runs.

Agents whose observation spaces differ train in the padded common space ``O_P`` (``make_vec_env(..., pad=True)``): the
model reads every agent's true observation shape from the vec env (:func:`resolve_observation_shapes`), hands it to
the policy and saves it, so ``predict`` and MAPD accept true-size observations after a reload too.
"""

from __future__ import annotations

import io
import math
import warnings
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import explained_variance, obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv
from torch.nn import functional as F

from sb3_mapd.common.buffers import MultiAgentRolloutBuffer
from sb3_mapd.common.masking import check_action_masks, reported_action_masks, vec_env_action_masks
from sb3_mapd.common.safe_load import (
    ModelArchive,
    ModelFileError,
    check_torch_entries,
    read_model_archive,
    safe_custom_objects,
)
from sb3_mapd.common.validation import checked_float, checked_int
from sb3_mapd.envs.slots import find_multi_agent_vec_env
from sb3_mapd.envs.states import state_dim_of, terminal_states, vec_env_states
from sb3_mapd.policies.policy import MultiAgentPolicy, SharingSpec, initial_assignments


def resolve_slot_agents(
    env: VecEnv | None, n_agents: int | None, agent_ids: Any = None
) -> tuple[int | None, np.ndarray | None]:
    """Number of agents and agent index of each slot, from the vec env or from explicit arguments.

    :param env: the (possibly wrapped) training vec env.
    :param n_agents: explicit number of agents, for a vec env not built by :func:`sb3_mapd.make_vec_env`.
    :param agent_ids: explicit agent index of each slot (default: SuperSuit order, ``slot % n_agents``).
    :return: ``(n_agents, slot_agent_ids [S])``; ``(n_agents, None)`` when there is no env yet.
    """
    found = find_multi_agent_vec_env(env) if env is not None else None
    if found is not None:
        if n_agents is not None and int(n_agents) != found.n_agents:
            raise ValueError(f"n_agents={n_agents} but the vec env holds {found.n_agents} agents")
        if agent_ids is not None and not np.array_equal(np.asarray(agent_ids), found.agent_ids):
            raise ValueError("agent_ids differ from the vec env's slot -> agent map; leave agent_ids unset")
        return found.n_agents, found.agent_ids.copy()
    if n_agents is None:
        if env is None:
            return None, None
        raise ValueError(
            f"the vec env ({type(env).__name__}) carries no agent information: build it with sb3_mapd.make_vec_env, "
            "or pass n_agents= (and agent_ids= if its slots are not in SuperSuit order, slot k = agent k % N)"
        )
    n_agents = checked_int("n_agents", n_agents)
    if env is None:
        return int(n_agents), None if agent_ids is None else np.asarray(agent_ids, dtype=np.int64)
    if agent_ids is None:
        if env.num_envs % n_agents != 0:
            raise ValueError(f"the vec env has {env.num_envs} slots, not a multiple of n_agents={n_agents}")
        agent_ids = np.arange(env.num_envs) % n_agents
    ids = np.asarray(agent_ids)
    if ids.shape != (env.num_envs,) or not np.issubdtype(ids.dtype, np.integer) or ids.min() < 0 or ids.max() >= n_agents:
        raise ValueError(f"agent_ids={ids.tolist()}: expected {env.num_envs} integers in [0, {n_agents})")
    return int(n_agents), ids.astype(np.int64)


def resolve_observation_shapes(env: VecEnv | None, shapes: Any = None) -> list[tuple[int, ...]] | None:
    """Every agent's true observation shape when the vec env pads observations into a common space.

    :param env: the (possibly wrapped) training vec env, or ``None``
    :param shapes: shapes given explicitly (or saved with a model), one per agent, or ``None``
    :return: the vec env's record (:attr:`~sb3_mapd.envs.slots.MultiAgentSlots.observation_shapes`), else ``shapes``
    :raises ValueError: if ``shapes`` are given and differ from the record of an sb3_mapd vec env (or it records
        none: its agents all observe one space)
    """
    given = None if shapes is None else [tuple(int(size) for size in shape) for shape in shapes]
    found = find_multi_agent_vec_env(env) if env is not None else None
    recorded = None if found is None or found.observation_shapes is None else [tuple(s) for s in found.observation_shapes]
    if found is None:
        return given
    if given is not None and given != recorded:
        got = "no padding (every agent observes the same space)" if recorded is None else f"true shapes {recorded}"
        raise ValueError(
            f"observation_shapes={[list(s) for s in given]} (the model's agents' true observation shapes), but the vec env "
            f"records {got}: build the env as the model was trained, e.g. make_vec_env(..., pad=True)"
        )
    return recorded


def check_hyperparameters(kwargs: dict[str, Any]) -> None:
    """Check PPO's hyper-parameters with ``ValueError``s (SB3's own checks are ``assert``s, gone under ``python -O``).

    :param kwargs: PPO's hyper-parameters by name (absent keys are not checked); checked values are written back
        converted (``2.0`` -> ``2`` for an integer).
    :raises ValueError: naming the first bad value and what was expected.
    """
    for name, minimum in (("n_steps", 1), ("batch_size", 2), ("n_epochs", 1), ("stats_window_size", 1)):
        if name in kwargs:
            kwargs[name] = checked_int(name, kwargs[name], minimum=minimum)
    for name, low, high, exclusive in (
        ("gamma", 0.0, 1.0, False),
        ("gae_lambda", 0.0, 1.0, False),
        ("ent_coef", 0.0, None, False),
        ("vf_coef", 0.0, None, False),
        ("max_grad_norm", 0.0, None, True),
    ):
        if name in kwargs:
            kwargs[name] = checked_float(name, kwargs[name], low, high, exclusive_minimum=exclusive)
    for name, optional in (("learning_rate", False), ("clip_range", False), ("clip_range_vf", True), ("target_kl", True)):
        value = kwargs.get(name)
        if value is None and (optional or name not in kwargs):
            continue
        if callable(value) and name != "target_kl":
            continue  # a schedule: progress_remaining -> value
        kwargs[name] = checked_float(name, value, 0.0, exclusive_minimum=name != "learning_rate")  # lr 0 freezes
    if "normalize_advantage" in kwargs and not isinstance(kwargs["normalize_advantage"], bool | np.bool_):
        raise ValueError(f"normalize_advantage={kwargs['normalize_advantage']!r}: expected True or False")


def warn_untested_device(device: th.device | str) -> None:
    """Warn when CUDA is asked for: sb3_mapd has been tested on the CPU only.

    :param device: the ``device`` argument of :class:`MultiAgentPPO` (``"auto"`` asks for CUDA when a GPU is present).
    """
    cuda = th.device("cuda" if device == "auto" and th.cuda.is_available() else "cpu" if device == "auto" else device)
    if cuda.type != "cpu":
        warnings.warn(
            f"device={str(device)!r} gives {cuda.type}: sb3_mapd has not been tested on {cuda.type.upper()} (every test "
            "and benchmark runs on the CPU); results may differ from the CPU's. Pass device='cpu' (the default) to train "
            "on the CPU",
            UserWarning,
            stacklevel=3,
        )


def check_multi_agent_archive(archive: ModelArchive, custom_objects: dict[str, Any] | None = None) -> None:
    """Check, from the JSON of a model file, that it is a saved :class:`MultiAgentPPO`.

    :param archive: the model file, read without unpickling
    :param custom_objects: objects the caller replaces (a given ``policy_class`` is not checked)
    :raises ModelFileError: naming what the file is instead (e.g. a single-agent SB3 model)
    """
    module, name = archive.policy_origin()
    policy = f"{module}.{name}" if module and name else module or "not recorded"
    n_agents = archive.data.get("n_agents")
    if module == "sb3_mapd.policies.policy" or "policy_class" in (custom_objects or {}):
        if isinstance(n_agents, int) and not isinstance(n_agents, bool) and n_agents > 0:
            return
        raise ModelFileError(f"{archive.name} is not a saved sb3_mapd model: it records n_agents={n_agents!r}")
    hint = " (a single-agent SB3 model: load it with its own algorithm, e.g. stable_baselines3.PPO.load)"
    raise ModelFileError(
        f"{archive.name} is not a saved sb3_mapd model: its policy is {policy}, not sb3_mapd's MultiAgentPolicy"
        f"{hint if isinstance(module, str) and module.startswith('stable_baselines3') else ''}"
    )


class NonFiniteTrainingError(RuntimeError):
    """A loss or a gradient norm became NaN or infinite during an update: training stopped before the step."""


class MultiAgentPPO(PPO):
    """PPO over a multi-agent vec env where each agent runs its own copies of the policy's layer groups.

    Built like SB3's ``PPO(policy, env, ...)``: the same arguments in the same order with the same defaults (but
    ``device``, ``"cpu"`` here), then the multi-agent ones, by keyword. ``use_sde`` / ``sde_sample_freq`` (the policy
    has no state-dependent exploration) and ``rollout_buffer_class`` / ``rollout_buffer_kwargs`` (the
    :class:`~sb3_mapd.common.buffers.MultiAgentRolloutBuffer` is required) are not taken. Every hyper-parameter is checked
    with a ``ValueError`` naming it (:func:`check_hyperparameters`).

    :param policy: ``"MultiAgentPolicy"`` (alias ``"MlpPolicy"``) or the class.
    :param env: a vec env from :func:`sb3_mapd.make_vec_env` (or any vec env, with ``n_agents`` given); ``None``
        only to load a saved model.
    :param learning_rate: Adam's learning rate, or a schedule ``progress_remaining -> rate`` (>= 0; 0 freezes).
    :param n_steps: env steps of every slot per rollout (SB3's: the rollout holds ``n_steps * n_slots`` timesteps).
    :param batch_size: minibatch size, in rows of the rollout (>= 2).
    :param n_epochs: passes over the rollout per update (>= 1).
    :param gamma: discount factor, in [0, 1].
    :param gae_lambda: GAE's bias / variance trade-off, in [0, 1].
    :param clip_range: PPO's clipping parameter (> 0), or a schedule.
    :param clip_range_vf: clipping of the value function (> 0), a schedule, or ``None`` for no clipping.
    :param normalize_advantage: normalise the advantages of every minibatch.
    :param ent_coef: entropy coefficient of the loss (>= 0).
    :param vf_coef: value-function coefficient of the loss (>= 0).
    :param max_grad_norm: largest gradient norm, clipped to (> 0); over the copies in use.
    :param target_kl: stop an update's epochs early when the approximate KL exceeds ``1.5 * target_kl`` (> 0);
        ``None`` for no limit.
    :param stats_window_size: episodes averaged in the rollout logs (>= 1).
    :param tensorboard_log: TensorBoard folder, or ``None``.
    :param policy_kwargs: keyword arguments of the policy (``shallow_arch``, ``deep_arch``, ``critic_arch``,
        ``centralised_critic``, ``activation_fn``, ``optimizer_class``, ...); ``n_agents``, ``sharing`` and ``init`` come
        from the model, and with ``centralised_critic=True`` ``state_dim`` from the env's ``state_space``.
    :param verbose: 0 silent, 1 training information, 2 debug.
    :param seed: seed of the random generators (python, numpy, torch, the action space).
    :param device: ``"cpu"`` (default, the only device tested); ``"cuda"``, or ``"auto"`` on a machine with a GPU,
        runs there after a warning (:func:`warn_untested_device`).
    :param _init_setup_model: build the network now (``False`` when loading a model).
    :param sharing: the start of the sharing: ``"nps" | "fps" | "fps_id" | "madps"`` or explicit
        ``{"shallow": [...], "deep": [...]}``; SePS's clusters are set by a callback (``MADPSCallback(start=...)``,
        ``SePSCallback``).
    :param init: ``"identical"`` (independent copies start from identical weights) or ``"different"``.
    :param n_agents: number of agents, only for a vec env that does not carry it.
    :param agent_ids: agent index of each slot, only with ``n_agents`` and a non-SuperSuit slot order.
    :param use_masking: action masks in rollouts and updates: ``None`` (default) when the env reports them (asked
        once per env, after its first reset in ``learn``), ``True`` requires them, ``False`` ignores them. Masks need
        a ``Discrete`` action space.
    :param observation_shapes: every agent's true observation shape, only for a vec env that pads observations into a
        common space but does not record it (one from :func:`sb3_mapd.make_vec_env` with ``pad=True`` does).
    :raises ValueError: naming the first bad argument and what was expected.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MultiAgentPolicy": MultiAgentPolicy,
        "MlpPolicy": MultiAgentPolicy,
    }
    policy: MultiAgentPolicy
    rollout_buffer: MultiAgentRolloutBuffer

    def __init__(
        self,
        policy: str | type[MultiAgentPolicy],
        env: VecEnv | None,
        learning_rate: float | Schedule = 3e-4,
        n_steps: int = 2048,
        batch_size: int = 64,
        n_epochs: int = 10,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        clip_range: float | Schedule = 0.2,
        clip_range_vf: float | Schedule | None = None,
        normalize_advantage: bool = True,
        ent_coef: float = 0.0,
        vf_coef: float = 0.5,
        max_grad_norm: float = 0.5,
        target_kl: float | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
        *,
        sharing: SharingSpec = "nps",
        init: str = "identical",
        n_agents: int | None = None,
        agent_ids: Any = None,
        use_masking: bool | None = None,
        observation_shapes: Any = None,
    ):
        if use_masking is not None and not isinstance(use_masking, bool | np.bool_):
            raise ValueError(f"use_masking={use_masking!r}: expected None (when the env reports masks), True or False")
        self.use_masking = None if use_masking is None else bool(use_masking)
        self._action_masking: bool | None = None  # decided once per env, after its first reset
        if env is not None and not isinstance(env, VecEnv):
            raise ValueError(f"env is a {type(env).__name__}: expected an SB3 VecEnv, e.g. from sb3_mapd.make_vec_env")
        if sharing in ("seps", "seps_shallow"):
            raise ValueError(
                f"sharing={sharing!r}: SePS's clusters are a start of MADPS, set by its callback: use sharing='madps' and "
                f"pass sb3_mapd.MADPSCallback(start={'seps' if sharing == 'seps' else 'seps_shallow'!r}) to learn() (or "
                "sharing='fps' and sb3_mapd.seps.SePSCallback() for SePS itself)"
            )
        self.n_agents, self.slot_agent_ids = resolve_slot_agents(env, n_agents, agent_ids)
        self.observation_shapes = resolve_observation_shapes(env, observation_shapes)
        if self.n_agents is not None:
            initial_assignments(sharing, self.n_agents)  # fail now on a bad spec, not after the first rollout
        self.initial_sharing = sharing
        self.init = init
        hyperparameters = {
            "learning_rate": learning_rate,
            "n_steps": n_steps,
            "batch_size": batch_size,
            "n_epochs": n_epochs,
            "gamma": gamma,
            "gae_lambda": gae_lambda,
            "clip_range": clip_range,
            "clip_range_vf": clip_range_vf,
            "normalize_advantage": normalize_advantage,
            "ent_coef": ent_coef,
            "vf_coef": vf_coef,
            "max_grad_norm": max_grad_norm,
            "target_kl": target_kl,
            "stats_window_size": stats_window_size,
        }
        check_hyperparameters(hyperparameters)
        warn_untested_device(device)
        super().__init__(
            policy,
            env,
            **hyperparameters,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    @classmethod
    def load(  # type: ignore[override]
        cls,
        path: str | Path | io.BufferedIOBase,
        env: VecEnv | None = None,
        device: th.device | str = "cpu",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        *,
        safe: bool = True,
        **kwargs: Any,
    ) -> MultiAgentPPO:
        """SB3's ``load``, on the CPU by default, and by default without unpickling anything from the file.

        SB3 stores spaces, schedules, the policy class and numpy arrays in the ``data`` entry as pickles, which run any
        code a crafted file names. A safe load (the default) rebuilds them from their readable parts and the env
        (:mod:`sb3_mapd.common.safe_load`) and reads the parameters as plain tensors; a file with a pickled entry it
        cannot rebuild is refused with one line. What a safe load does not restore: the last observations (the next
        ``learn`` resets the env) and the rolling episode statistics.

        :param path: the saved model (``model.zip``)
        :param env: the env to continue on (``None``: predict only)
        :param device: ``"cpu"`` (default); asking for CUDA warns, see :func:`warn_untested_device`
        :param custom_objects: objects to replace on load, as in SB3 (used as given, also by a safe load)
        :param print_system_info: print the saved and the current system's versions
        :param force_reset: reset the env before the next ``learn``
        :param safe: ``False`` loads as SB3 does, unpickling the file's objects: load only files you trust
        :param kwargs: attributes to set on the loaded model, as in SB3
        :return: the model
        :raises ModelFileError: if the file is missing, not a complete zip file, or not a saved ``MultiAgentPPO``
            (e.g. a single-agent SB3 model)
        :raises UnsafeModelFileError: if a safe load would have to unpickle an entry of the file
        """
        archive = read_model_archive(path, kind="sb3_mapd model")
        check_multi_agent_archive(archive, custom_objects)
        if safe:
            check_torch_entries(archive)
            custom_objects = safe_custom_objects(archive, [MultiAgentPolicy], env, custom_objects)
        return super().load(
            archive.buffer(),
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )

    def _setup_model(self) -> None:
        if self.env is not None:
            self.n_agents, self.slot_agent_ids = resolve_slot_agents(self.env, self.n_agents)
        # the env's record, else the one given or saved with the model (JSON lists after a load)
        self.observation_shapes = resolve_observation_shapes(self.env, getattr(self, "observation_shapes", None))
        if self.n_agents is None or self.slot_agent_ids is None:
            raise ValueError("MultiAgentPPO needs an env with agent information before it can set up the model")
        if self.use_masking and not isinstance(self.action_space, spaces.Discrete):
            raise ValueError(f"use_masking=True but the action space is {self.action_space}: masks need Discrete actions")
        self._action_masking = None
        self.rollout_buffer_class = MultiAgentRolloutBuffer
        self.rollout_buffer_kwargs = {
            **(self.rollout_buffer_kwargs or {}),
            "slot_agent_ids": self.slot_agent_ids,
            "action_masks": bool(self.use_masking),
        }
        self.policy_kwargs = {
            **self.policy_kwargs,
            "n_agents": self.n_agents,
            "sharing": self.initial_sharing,
            "init": self.init,
        }
        if self.observation_shapes is not None:
            self.policy_kwargs["observation_shapes"] = [list(shape) for shape in self.observation_shapes]
        if self.policy_kwargs.get("centralised_critic"):
            state_dim = self.policy_kwargs.get("state_dim")  # saved with a model
            if self.env is not None:
                state_dim = self._checked_state_dim(self.env, state_dim)
            self.policy_kwargs["state_dim"] = state_dim
            self.rollout_buffer_kwargs["state_dim"] = state_dim
        super()._setup_model()

    @property
    def state_dim(self) -> int | None:
        """``W``, the size of the world state a centralised critic reads; ``None`` for a critic of observations."""
        return self.policy_kwargs.get("state_dim") if self.policy_kwargs.get("centralised_critic") else None

    @staticmethod
    def _checked_state_dim(env: VecEnv, expected: int | None) -> int:
        """:return: the size of the env's world state
        :raises ValueError: if the env declares none, or one of another size than ``expected``
        """
        state_dim = state_dim_of(env)
        if expected is not None and int(expected) != state_dim:
            raise ValueError(f"the env's world state has {state_dim} entries, the model's centralised critic reads {expected}")
        return state_dim

    def set_env(self, env: VecEnv, force_reset: bool = True) -> None:
        n_agents, slot_agent_ids = resolve_slot_agents(env, self.n_agents)
        if n_agents != self.n_agents:
            raise ValueError(f"the new env holds {n_agents} agents, the model was built for {self.n_agents}")
        resolve_observation_shapes(env, self.observation_shapes)
        if self.state_dim is not None:
            self._checked_state_dim(env, self.state_dim)
        super().set_env(env, force_reset=force_reset)
        self.slot_agent_ids = slot_agent_ids
        self._action_masking = None  # the new env is asked at the next learn
        self.rollout_buffer_kwargs = {**(self.rollout_buffer_kwargs or {}), "slot_agent_ids": slot_agent_ids}
        if self.rollout_buffer.n_envs != env.num_envs or not np.array_equal(
            self.rollout_buffer.slot_agent_ids, slot_agent_ids
        ):
            self._rebuild_rollout_buffer(self.rollout_buffer.stores_action_masks)

    def _rebuild_rollout_buffer(self, action_masks: bool) -> None:
        """A new rollout buffer for the current env, storing action masks or not."""
        self.rollout_buffer_kwargs = {**(self.rollout_buffer_kwargs or {}), "action_masks": action_masks}
        self.rollout_buffer = MultiAgentRolloutBuffer(
            self.n_steps,
            self.observation_space,
            self.action_space,
            device=self.device,
            gamma=self.gamma,
            gae_lambda=self.gae_lambda,
            n_envs=self.env.num_envs,
            slot_agent_ids=self.slot_agent_ids,
            action_masks=action_masks,
            state_dim=self.state_dim,
        )

    @property
    def action_masking(self) -> bool | None:
        """Whether rollouts on the current env use action masks (``None`` until ``learn`` has asked the env)."""
        return self._action_masking

    def _resolve_action_masking(self) -> None:
        """Ask the (reset) env once whether it reports action masks, per :attr:`use_masking`; size the buffer to it.

        :raises ValueError: with ``use_masking=True`` and an env without masks, for masks with a continuous action
            space, or for masks of the wrong shape
        """
        if self._action_masking is not None:
            return
        masks = None if self.use_masking is False else reported_action_masks(self.env)
        if masks is None and self.use_masking:
            try:
                vec_env_action_masks(self.env)
            except ValueError as error:
                raise ValueError(f"use_masking=True but the env reports no action masks ({error})") from None
            raise ValueError("use_masking=True but the env reports no action masks")
        if masks is not None:
            if not isinstance(self.action_space, spaces.Discrete):
                raise ValueError(
                    f"the env reports action masks but the action space is {self.action_space}: masks need Discrete "
                    "actions; pass use_masking=False to train without them"
                )
            check_action_masks(masks, self.env.num_envs, int(self.action_space.n))
        self._action_masking = masks is not None
        if self.rollout_buffer.stores_action_masks != self._action_masking:
            self._rebuild_rollout_buffer(self._action_masking)

    def _setup_learn(self, total_timesteps: int, *args: Any, **kwargs: Any) -> tuple[int, BaseCallback]:
        """SB3's set-up (which resets the env), then the action-mask detection on the reset env."""
        total_timesteps, callback = super()._setup_learn(total_timesteps, *args, **kwargs)
        self._resolve_action_masking()
        if self.state_dim is not None:
            states = vec_env_states(self.env)  # fail now, not after the first rollout step
            if states.shape != (self.env.num_envs, self.state_dim):
                expected = (self.env.num_envs, self.state_dim)
                raise ValueError(f"the env's states have shape {states.shape}: expected {expected}")
        return total_timesteps, callback

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        agent_ids: np.ndarray | int | None = None,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for vec-env observations (rows in slot order) or, with ``agent_ids``, as given agents.

        :param observation: ``[B, D]`` vec-env observations, or one ``[D]`` observation with ``agent_ids`` an int.
        :param agent_ids: agent index per row, or one int to act as that agent.
        :param action_masks: available actions per row, bool ``[B, A]`` (``[A]`` for one observation), e.g.
            ``env.get_action_masks()``; ``None`` samples from all actions.
        :raises ValueError: for masks of a wrong shape or dtype, or a row without an available action
        """
        return self.policy.predict(
            observation, state, episode_start, deterministic, agent_ids=agent_ids, action_masks=action_masks
        )

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        rollout_buffer: RolloutBuffer,
        n_rollout_steps: int,
    ) -> bool:
        """SB3's rollout loop with the agent index of each slot passed to the policy, and truncated episodes
        bootstrapped in one batched value call; with action masks (see :attr:`action_masking`), every step samples
        under the masks the env reports for the current observations and stores them; with a centralised critic, every
        step reads and stores the world states (the last step's ``terminal_state`` for a truncated episode). The
        policy's layers gather the agents' copies once for the rollout (:meth:`MultiAgentPolicy.reusing_gathers`), not at
        every step."""
        with self.policy.reusing_gathers():
            assert self._last_obs is not None, "No previous observation was provided"
            self._resolve_action_masking()
            masking = bool(self._action_masking)
            if masking and not getattr(rollout_buffer, "stores_action_masks", False):
                raise ValueError("the env reports action masks but the rollout buffer stores none: use learn()")
            n_actions = int(self.action_space.n) if masking else 0
            self.policy.set_training_mode(False)
            slot_agents = th.as_tensor(self.slot_agent_ids, device=self.device)  # [S]
            centralised = self.state_dim is not None
            action_masks = states = None
            n_steps = 0
            rollout_buffer.reset()
            callback.on_rollout_start()

            while n_steps < n_rollout_steps:
                if masking:
                    action_masks = check_action_masks(vec_env_action_masks(env), env.num_envs, n_actions)  # [S, A]
                if centralised:
                    states = vec_env_states(env)  # [S, W]
                with th.no_grad():
                    obs_tensor = obs_as_tensor(self._last_obs, self.device)  # [S, D]
                    actions, values, log_probs = self.policy(
                        obs_tensor, agent_ids=slot_agents, action_masks=action_masks, states=states
                    )
                actions = actions.cpu().numpy()
                clipped_actions = actions
                if isinstance(self.action_space, spaces.Box):
                    clipped_actions = np.clip(actions, self.action_space.low, self.action_space.high)

                new_obs, rewards, dones, infos = env.step(clipped_actions)
                self.num_timesteps += env.num_envs
                callback.update_locals(locals())
                if not callback.on_step():
                    return False
                self._update_info_buffer(infos, dones)
                n_steps += 1

                if isinstance(self.action_space, spaces.Discrete):
                    actions = actions.reshape(-1, 1)

                truncated = [
                    slot
                    for slot in np.flatnonzero(dones)
                    if infos[slot].get("terminal_observation") is not None and infos[slot].get("TimeLimit.truncated", False)
                ]
                if truncated:
                    terminal_obs = np.stack([infos[slot]["terminal_observation"] for slot in truncated])  # [T, D]
                    terminal_state = terminal_states(infos, truncated) if centralised else None  # [T, W]
                    with th.no_grad():
                        terminal_values = self.policy.predict_values(
                            obs_as_tensor(terminal_obs, self.device), agent_ids=slot_agents[truncated], states=terminal_state
                        )  # [T, 1]
                    rewards[truncated] += self.gamma * terminal_values.flatten().cpu().numpy()

                rollout_buffer.add(
                    self._last_obs,
                    actions,
                    rewards,
                    self._last_episode_starts,
                    values,
                    log_probs,
                    action_masks=action_masks,
                    states=states,
                )
                self._last_obs = new_obs
                self._last_episode_starts = dones

            with th.no_grad():
                last_states = vec_env_states(env) if centralised else None  # [S, W]
                values = self.policy.predict_values(
                    obs_as_tensor(new_obs, self.device), agent_ids=slot_agents, states=last_states
                )  # [S, 1]
            rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)
            callback.update_locals(locals())
            callback.on_rollout_end()
            return True

    def _check_finite(self, epoch: int, *quantities: th.Tensor) -> None:
        """Stop before an optimizer step that would write NaN or inf into the parameters."""
        values = th.stack([q.detach().reshape(()) for q in quantities])  # [4]
        if bool(th.isfinite(values).all()):
            return
        names = ("policy loss", "value loss", "entropy loss", "gradient norm")
        bad = next(i for i in range(len(names)) if not math.isfinite(float(values[i])))
        raise NonFiniteTrainingError(
            f"update {self._n_updates + 1} (epoch {epoch + 1}) at {self.num_timesteps} timesteps: the {names[bad]} is "
            f"{float(values[bad])}; the parameters were not changed by it. Rewards of very large scale or a too large "
            "learning rate usually cause it: normalise the rewards (VecNormalize) or lower learning_rate"
        )

    def learn(self, total_timesteps: int, *args: Any, **kwargs: Any) -> MultiAgentPPO:
        """SB3's ``learn``, with ``total_timesteps`` checked first (a positive integer, e.g. ``2_000_000`` or ``2e6``)."""
        if isinstance(total_timesteps, float) and total_timesteps.is_integer():
            total_timesteps = int(total_timesteps)
        return super().learn(checked_int("total_timesteps", total_timesteps), *args, **kwargs)

    def train(self) -> None:
        """PPO's clipped-surrogate update, with the agent index of every minibatch row passed to the policy."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)
        clip_range_vf = None if self.clip_range_vf is None else self.clip_range_vf(self._current_progress_remaining)

        entropy_losses, pg_losses, value_losses, clip_fractions, approx_kl_divs = [], [], [], [], []
        continue_training = True
        loss = th.zeros(())
        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            for batch in self.rollout_buffer.get(self.batch_size):
                actions = batch.actions.long().flatten() if isinstance(self.action_space, spaces.Discrete) else batch.actions
                values, log_prob, entropy = self.policy.evaluate_actions(
                    batch.observations,
                    actions,
                    agent_ids=batch.agent_ids,
                    action_masks=batch.action_masks,
                    states=batch.states,
                )
                values = values.flatten()  # [B]
                advantages = batch.advantages  # [B]
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)

                ratio = th.exp(log_prob - batch.old_log_prob)  # [B]
                policy_loss = -th.min(advantages * ratio, advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)).mean()
                if clip_range_vf is None:
                    values_pred = values
                else:
                    values_pred = batch.old_values + th.clamp(values - batch.old_values, -clip_range_vf, clip_range_vf)
                value_loss = F.mse_loss(batch.returns, values_pred)
                entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss

                pg_losses.append(policy_loss.item())
                value_losses.append(value_loss.item())
                entropy_losses.append(entropy_loss.item())
                clip_fractions.append(th.mean((th.abs(ratio - 1) > clip_range).float()).item())
                with th.no_grad():
                    log_ratio = log_prob - batch.old_log_prob
                    approx_kl_div = th.mean((th.exp(log_ratio) - 1) - log_ratio).cpu().numpy()
                    approx_kl_divs.append(approx_kl_div)
                if self.target_kl is not None and approx_kl_div > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_div:.2f}")
                    break

                self.policy.optimizer.zero_grad()
                loss.backward()
                grad_norm = th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self._check_finite(epoch, policy_loss, value_loss, entropy_loss, grad_norm)
                self.policy.optimizer.step()
            self._n_updates += 1
            if not continue_training:
                break

        explained_var = explained_variance(self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten())
        self.logger.record("train/entropy_loss", np.mean(entropy_losses))
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        self.logger.record("train/approx_kl", np.mean(approx_kl_divs))
        self.logger.record("train/clip_fraction", np.mean(clip_fractions))
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/explained_variance", explained_var)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)
        sharing = self.policy.sharing
        for group in sharing.group_names:
            self.logger.record(f"sharing/{group}_copies", sharing.n_copies(group))
