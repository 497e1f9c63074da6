"""The nine PettingZoo MPE scenarios (Lowe et al. 2017), with the paper's defaults.

The paper (Sec. 4) uses cooperative navigation (``simple_spread``, N = L = 3) and physical deception
(``simple_adversary``, N = L = 2), 25-step episodes, and continuous movement actions: float32
``Box(0, 1, (5,))`` vectors whose movement is ``x = a[2] - a[1]``, ``y = a[4] - a[3]``.
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any

from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.envs.mpe_parallel import MPEParallelEnv

#: scenario name -> PettingZoo module (pettingzoo 1.24.3 still ships MPE).
MPE_MODULES: dict[str, str] = {
    "simple_v3": "pettingzoo.mpe.simple_v3",
    "simple_adversary_v3": "pettingzoo.mpe.simple_adversary_v3",
    "simple_crypto_v3": "pettingzoo.mpe.simple_crypto_v3",
    "simple_push_v3": "pettingzoo.mpe.simple_push_v3",
    "simple_reference_v3": "pettingzoo.mpe.simple_reference_v3",
    "simple_speaker_listener_v4": "pettingzoo.mpe.simple_speaker_listener_v4",
    "simple_spread_v3": "pettingzoo.mpe.simple_spread_v3",
    "simple_tag_v3": "pettingzoo.mpe.simple_tag_v3",
    "simple_world_comm_v3": "pettingzoo.mpe.simple_world_comm_v3",
}

#: Defaults applied before the user's kwargs (the paper's settings; everything else is PettingZoo's).
SCENARIO_DEFAULTS: dict[str, dict[str, Any]] = {
    "simple_spread_v3": {"N": 3},
    "simple_adversary_v3": {"N": 2},
}
COMMON_DEFAULTS: dict[str, Any] = {"max_cycles": 25, "continuous_actions": True}

#: Agent-id prefixes of the side opposed to the cooperating team in the competitive scenarios.
OPPONENT_PREFIXES: tuple[str, ...] = ("adversary", "leadadversary", "eve")


def mpe_kwargs(name: str) -> tuple[str, ...]:
    """The keyword arguments scenario ``name`` accepts (read from its ``raw_env`` signature)."""
    module = importlib.import_module(MPE_MODULES[name])
    params = inspect.signature(module.raw_env.__init__).parameters
    return tuple(p for p in params if p != "self")


def make_mpe(name: str, *, seed: int | None = None, **kwargs: Any) -> ParallelEnv:
    """Build MPE scenario ``name`` as a PettingZoo ``ParallelEnv``.

    :param name: one of :data:`MPE_MODULES`.
    :param seed: if given, the environment is reset once with it, so its RNG stream starts there.
    :param kwargs: passed to the scenario (``N``, ``max_cycles``, ``local_ratio``, ``render_mode`` ...).
    """
    valid = mpe_kwargs(name)
    unknown = sorted(set(kwargs) - set(valid))
    if unknown:
        raise ValueError(
            f"unknown keyword argument(s) {unknown} for {name!r}; valid: {sorted([*valid, 'seed'])}"
        )
    config = {**COMMON_DEFAULTS, **SCENARIO_DEFAULTS.get(name, {}), **kwargs}
    module = importlib.import_module(MPE_MODULES[name])
    # continuous actions: PettingZoo's parallel env with a direct step (bit for bit the same, faster)
    if config["continuous_actions"]:
        env: ParallelEnv = MPEParallelEnv(module.env(**config))
    else:
        env = module.parallel_env(**config)
    if seed is not None:
        env.reset(seed=seed)
    return env


def default_team_agents(agents: list[str], compromised: str) -> tuple[str, ...]:
    """The agents cooperating with ``compromised``: those on its side of the game, itself included.

    MPE names the opposing side by prefix (``adversary_*``, ``leadadversary_*``, ``eve_*``); an env
    without such names is taken as fully cooperative.
    """

    def opposed(agent: str) -> bool:
        return agent.split("_")[0] in OPPONENT_PREFIXES

    side = opposed(compromised)
    return tuple(a for a in agents if opposed(a) == side)
