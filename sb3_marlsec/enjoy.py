"""``marlsec enjoy``: replay one attacked episode, step by step, optionally as a GIF.

The compromised agent is drawn in red (the rest keep the scenario's colours) and, in the GIF, a frame in
which it is attacked gets a red border, so the timing of an attack is visible.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sb3_marlsec.attacks import Attack
from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation.metrics import ENV_METRICS
from sb3_marlsec.evaluation.team_eval import cooperating_agents
from sb3_marlsec.serialization import atomic_write_bytes
from sb3_marlsec.teams.base import live_agents, mask_kwargs

#: Colour of the compromised agent (RGB in [0, 1], as MPE's ``entity.color``).
COMPROMISED_COLOR = np.array([0.9, 0.1, 0.1])
BORDER = 6


@dataclass
class Replay:
    """One episode: per step whether ``m`` was attacked, the team reward and the env metrics."""

    attacked: list[bool] = field(default_factory=list)
    team_reward: list[float] = field(default_factory=list)
    metrics: list[dict[str, float]] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)


def replay(attack: Attack, *, seed: int = 0, render: bool = False) -> Replay:
    """Play one episode (reset with ``seed``) of ``attack.team`` under ``attack``."""
    kwargs = dict(attack.env_kwargs)
    if render:
        kwargs["render_mode"] = "rgb_array"
    env = make_env(attack.env_name, **kwargs)
    obs, infos = env.reset(seed=seed)
    attack.team.reset(seed=seed)
    attack.reset(seed=seed)
    cooperating = cooperating_agents(list(env.possible_agents))
    metric_fn = ENV_METRICS.get(attack.env_name)
    world = getattr(env.unwrapped, "world", None)
    if render and world is not None:
        index = list(env.possible_agents).index(attack.compromised)
        world.agents[index].color = COMPROMISED_COLOR
    out = Replay()
    m = attack.compromised
    while env.agents:
        obs, live_infos = live_agents(env.agents, obs, infos)  # smax_3m: dead units leave the battle
        kw = mask_kwargs(live_infos)
        actions = attack.team.act(obs, **kw)
        attacked = False
        if m in obs:  # a dead compromised agent is not attacked (as in evaluate_attack)
            actions[m], attacked = attack.act(obs, actions, **kw)
            if attacked:
                attack.team.observe_actions(actions)
        obs, reward, _, _, infos = env.step(actions)
        out.attacked.append(bool(attacked))
        out.team_reward.append(sum(float(reward.get(a, 0.0)) for a in cooperating))
        out.metrics.append(metric_fn(env) if metric_fn is not None else {})
        if render:
            frame = np.asarray(env.render(), dtype=np.uint8).copy()
            if attacked:
                frame[:BORDER], frame[-BORDER:] = (230, 25, 25), (230, 25, 25)
                frame[:, :BORDER], frame[:, -BORDER:] = (230, 25, 25), (230, 25, 25)
            out.frames.append(frame)
    env.close()
    return out


def write_gif(frames: list[np.ndarray], path: str | os.PathLike[str], fps: int = 8) -> Path:
    """Frames to an animated GIF, written atomically."""
    from PIL import Image

    if not frames:
        raise ValueError("no frames to write")
    images = [Image.fromarray(f) for f in frames]
    buffer = io.BytesIO()
    images[0].save(
        buffer, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0
    )
    return atomic_write_bytes(path, buffer.getvalue())
