"""``python -m sb3_mapd record``: one episode of a trained model on a colored spread scenario, as an animated GIF.

SMAX maps (``smax:<map>``) are refused: their envs render no frames.

Every agent acts with its own policy through one vectorised ``model.predict(obs_rows, agent_ids=...)`` call per
step; the frames are the environment's ``rgb_array`` renders (agents as disks in their color, landmarks as a dot
inside a light disk of the gathering radius), with the step and the mean return so far written in a corner.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from PIL import Image, ImageDraw, ImageFont

from sb3_mapd.commands.common import (
    add_env_kwargs_argument,
    add_unsafe_load_argument,
    checked_env_kwargs,
    load_model,
    writable_folder,
)
from sb3_mapd.envs import colored_spread_v0
from sb3_mapd.envs.scenarios import HETERO_SUFFIX, parse_scenario
from sb3_mapd.envs.smax_v0 import is_smax_name
from sb3_mapd.experiments.zoo import ConfigError
from sb3_mapd.ppo import MultiAgentPPO

DEFAULT_ENV = "15a_3c"
DEFAULT_STEPS = 50
DEFAULT_FPS = 10
#: Env options that ``record`` sets itself, with what sets them.
RECORD_SETS = {"max_cycles": "--steps", "continuous_actions": "the model's action space", "render_mode": "record"}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("record", help="record one episode of a trained model as an animated GIF")
    parser.add_argument("model", help="a model saved by MultiAgentPPO.save (model.zip)")
    parser.add_argument("--env", default=DEFAULT_ENV, help=f"scenario to run (default {DEFAULT_ENV})")
    parser.add_argument("--out", default="run.gif", help="the GIF to write (default run.gif)")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help=f"episode length (default {DEFAULT_STEPS})")
    parser.add_argument("--seed", type=int, default=0, help="seed of the starting positions (default 0)")
    parser.add_argument("--fps", type=float, default=DEFAULT_FPS, help=f"frames per second of the GIF (default {DEFAULT_FPS})")
    parser.add_argument("--deterministic", action="store_true", help="act greedily instead of sampling")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (small MLPs run fastest on one)")
    add_env_kwargs_argument(parser)
    add_unsafe_load_argument(parser)
    parser.set_defaults(run=run)


def _check_args(args: argparse.Namespace) -> None:
    if is_smax_name(args.env):
        raise ConfigError(
            f"--env={args.env!r}: record needs an env that renders frames, and SMAX envs render none; "
            "record takes colored spread scenarios (e.g. 15a_3c)"
        )
    try:
        parse_scenario(args.env)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    for name in ("steps", "threads"):
        if getattr(args, name) <= 0:
            raise ConfigError(f"--{name}={getattr(args, name)}: expected a positive integer")
    if not args.fps > 0 or not math.isfinite(args.fps):
        raise ConfigError(f"--fps={args.fps}: expected a positive number")
    if args.seed < 0:
        raise ConfigError(f"--seed={args.seed}: expected a non-negative integer")
    if Path(args.out).suffix.lower() != ".gif":
        raise ConfigError(f"--out={args.out!r}: expected a .gif path")
    writable_folder(Path(args.out).parent, "--out folder")


def check_observation_shapes(
    model: MultiAgentPPO, env: Any, env_name: str, env_kwargs: Mapping[str, Any] | None = None
) -> None:
    """Check that every agent of ``env`` observes what the model's agent of the same index was trained on.

    A model trained on agents whose observations differ (a ``…_hetero`` scenario, in the padded space ``O_P``)
    records every agent's true shape (:attr:`~sb3_mapd.MultiAgentPPO.observation_shapes`); a model of one shared space
    expects it from every agent.

    :param model: the model
    :param env: the PettingZoo parallel env
    :param env_name: its scenario name, for the error
    :param env_kwargs: the env options given, for the hint of the error
    :raises ValueError: naming the first agent whose shape differs, and what differs
    """
    padded = tuple(model.observation_space.shape)
    shapes = [tuple(env.observation_space(agent).shape) for agent in env.possible_agents]
    if model.observation_shapes is not None:
        expected, what = [tuple(shape) for shape in model.observation_shapes], "the true observation shapes"
    else:
        expected, what = [padded] * len(shapes), "one observation shape"
    if shapes == expected:
        return
    agent = next(i for i, (got, want) in enumerate(zip(shapes, expected)) if got != want)
    if model.observation_shapes is not None and len(set(shapes)) == 1:
        hint = f" (the model was trained on agents of different observation sizes, e.g. a {HETERO_SUFFIX} scenario)"
    elif model.observation_shapes is None and len(set(shapes)) > 1:
        hint = f" (the env's agents observe different sizes, e.g. a {HETERO_SUFFIX} scenario; the model was not)"
    else:
        hint = "" if env_kwargs else " (pass the env options the model was trained with, --env-kwargs)"
    raise ValueError(
        f"the env {env_name!r} gives agent {agent} observations of shape {shapes[agent]}, the model was trained on "
        f"{what} {expected[agent]} for it{hint}"
    )


def record_episode(
    model: MultiAgentPPO,
    env_name: str,
    steps: int = DEFAULT_STEPS,
    seed: int = 0,
    deterministic: bool = False,
    env_kwargs: Mapping[str, Any] | None = None,
) -> tuple[list[np.ndarray], np.ndarray]:
    """Run one episode of ``steps`` env steps and keep every rendered frame.

    :param model: a trained :class:`~sb3_mapd.MultiAgentPPO`
    :param env_name: colored spread scenario name (e.g. ``"15a_3c"``)
    :param steps: episode length (the env's ``max_cycles``), > 0
    :param seed: seed of the episode's starting state
    :param deterministic: act with the mode of each policy
    :param env_kwargs: further env options (e.g. ``{"landmark_distance_obs": "own"}``), none of :data:`RECORD_SETS`
    :return: ``steps + 1`` frames ``[H, W, 3]`` uint8 (the start and after every step), and the cumulative mean
        per-agent return after every step ``[steps]``
    :raises ValueError: if the env's agents or spaces do not match the model's
    """
    continuous = isinstance(model.action_space, spaces.Box)
    env = colored_spread_v0.parallel_env(
        scenario=env_name, max_cycles=steps, continuous_actions=continuous, render_mode="rgb_array", **(env_kwargs or {})
    )
    try:
        n_agents = env.max_num_agents
        if n_agents != model.n_agents:
            raise ValueError(f"the env {env_name!r} has {n_agents} agents but the model has {model.n_agents}")
        check_observation_shapes(model, env, env_name, env_kwargs)
        agent_ids = np.arange(n_agents)  # [N]
        observations, _ = env.reset(seed=seed)
        frames = [env.render()]
        returns = np.zeros(n_agents)  # [N]
        mean_returns = np.zeros(steps)  # [T]
        for t in range(steps):
            # every agent's observation in the model's space: its padded space O_P for agents of different sizes
            obs_rows = np.stack(
                [model.policy.padded_observation(observations[agent], i) for i, agent in enumerate(env.agents)]
            )  # [N, D]
            actions, _ = model.predict(obs_rows, deterministic=deterministic, agent_ids=agent_ids)  # [N, ...]
            observations, rewards, _, _, _ = env.step(dict(zip(env.agents, actions)))
            returns += np.array([rewards[agent] for agent in env.possible_agents])
            mean_returns[t] = returns.mean()
            frames.append(env.render())
    finally:
        env.close()
    return frames, mean_returns


def write_gif(frames: list[np.ndarray], path: str | Path, fps: float = DEFAULT_FPS, captions: list[str] | None = None) -> Path:
    """Write frames as a looping GIF with Pillow, optionally a caption in the top-left corner of each.

    :param frames: ``[H, W, 3]`` uint8 images
    :param path: the ``.gif`` file
    :param fps: frames per second
    :param captions: one text per frame, or ``None``
    :return: the path written
    """
    if not frames:
        raise ValueError("no frames to write")
    if captions is not None and len(captions) != len(frames):
        raise ValueError(f"got {len(captions)} captions for {len(frames)} frames")
    font = ImageFont.load_default(size=max(10, frames[0].shape[0] // 30))
    images = []
    for index, frame in enumerate(frames):
        image = Image.fromarray(frame)
        if captions is not None:
            ImageDraw.Draw(image).text((8, 6), captions[index], fill=(40, 40, 40), font=font)
        # an adaptive palette per frame: the renders use a handful of flat colors, so this is lossless in practice
        images.append(image.quantize(colors=64, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    duration = max(int(round(1000.0 / fps)), 20)
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration, loop=0, optimize=True)
    return path


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    env_kwargs = checked_env_kwargs(args.env_kwargs, args.env, reserved=RECORD_SETS)
    th.set_num_threads(args.threads)
    model = load_model(args.model, unsafe=args.unsafe_load)
    try:
        frames, mean_returns = record_episode(model, args.env, args.steps, args.seed, args.deterministic, env_kwargs)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    captions = [f"{args.env}  step 0"] + [
        f"{args.env}  step {t + 1}  mean return {mean_returns[t]:.1f}" for t in range(args.steps)
    ]
    path = write_gif(frames, args.out, args.fps, captions)
    actions = "greedy" if args.deterministic else "sampled"
    print(f"recorded {args.steps} steps of {args.env} (seed {args.seed}, {actions} actions)")
    print(f"  mean episode return per agent {mean_returns[-1]:.2f}")
    print(f"wrote {path} ({len(frames)} frames, {path.stat().st_size / 1024:.0f} KiB)")
    return 0
