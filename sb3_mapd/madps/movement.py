"""How far the agents' policies have moved from a policy that has learned nothing: the evidence a MADPS round waits for.

A distance below ε1 between two agents is evidence that they do one job only if their policies could have been ε1
apart. Two policies that are each at most ``m`` from a common start are at most ``2 m`` apart (MAPD's triangle
inequality), so before the agents have moved ``ε1 / 2`` from where they started, every pair is closer than ε1 whatever
the agents learn to do, and a round would fuse them all. With ``init="identical"`` that is what a fixed warmup gives on
a task where the policies sharpen slowly (SMAX: every MAPD between the agents of ``3s5z_vs_3s6z`` is 0.001–0.006 over
the first 150,000 env steps, and so is each agent's distance from its start).

The movement of agent ``i`` is the MAPD between its policy and the *untrained policy* (an actor head whose output is
0: uniform over the available actions, or mean 0 and the initial standard deviation; what SB3's action head starts
close to), measured as a round measures: on the MAPD window's pooled observations, with one CVAE fitted on the
features of the ``N`` agents and of the untrained policy, of the MAPD callback's settings. The measurement draws its
pooled subset from a generator of its own, and the CVAE fit forks torch's random state, so a movement check changes
neither the rounds' measurements nor the training.
"""

from __future__ import annotations

import numpy as np
import torch as th

from sb3_mapd.mapd.callback import MAPDCallback
from sb3_mapd.mapd.window import measure_window
from sb3_mapd.policies.policy import MultiAgentPolicy


def policy_movement(mapd: MAPDCallback, policy: MultiAgentPolicy, seed: int) -> np.ndarray:
    """Each agent's MAPD from the untrained policy, on the pooled observations of ``mapd``'s window.

    :param mapd: the MAPD callback whose window, CVAE settings and pooled-set size are used
    :param policy: the multi-agent policy
    :param seed: seed of the pooled subset
    :return: ``[N]`` distances
    :raises ValueError: when the window is empty
    """
    if mapd.n_stored == 0:
        raise ValueError("the MAPD window is empty: a movement check needs at least one recorded step")

    def features(obs: np.ndarray, masks: np.ndarray | None = None) -> th.Tensor:
        agents = policy.agent_features(obs, action_masks=masks)  # [N, M, P]
        return th.cat([agents, policy.untrained_features(obs.shape[0], masks)], dim=0)  # [N + 1, M, P]

    window = mapd.stored_window(customized=False)
    result, _ = measure_window(window, features, None, mapd.config, mapd.n_samples, np.random.default_rng(seed))
    n = policy.n_agents
    return result.matrix[:n, n].astype(np.float64)  # [N]
