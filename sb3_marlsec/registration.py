"""The gymnasium factory of ``G_m``: ``gymnasium.make("sb3_marlsec/CompromisedAgent-v0", ...)`` calls
:func:`make_compromised_env` with plain data (importing :mod:`sb3_marlsec` registers the id)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from sb3_marlsec.blackbox import Surrogate, SurrogateTeam, default_surrogate_path
from sb3_marlsec.blackbox.surrogate import surrogate_objective
from sb3_marlsec.envs import make_env
from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv
from sb3_marlsec.wrappers.objectives import check_recovered_reward
from sb3_marlsec.wrappers.timing import StrategicTiming


def make_compromised_env(
    env_name: str,
    team: Any,
    compromised: str,
    *,
    objective: Any = "zero_sum",
    box: str = "white",
    attack_rate: float = 1.0,
    timing: str = "bernoulli",
    team_agents: Sequence[str] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    render_mode: str | None = None,
    surrogate: Any = None,
    recovered_reward: str = "base",
) -> CompromisedAgentEnv:
    """Build ``G_m`` from plain data, for ``gymnasium.make``.

    :param env_name: a name :func:`~sb3_marlsec.envs.make_env` accepts.
    :param team: a zoo id such as ``"zoo:maddpg/simple_spread_v3"``, a saved team's path, a
        ``marlsec train-team`` checkpoint, or a ``Team``.
    :param compromised: the compromised agent's id.
    :param env_kwargs: passed to ``make_env``.
    :param render_mode: passed to ``make_env`` (gymnasium's ``render_mode``).
    :param surrogate: ``box="black"`` with ``objective="zero_sum"`` or ``"counterfactual"``: the
        :class:`~sb3_marlsec.blackbox.Surrogate` (or its path: ``marlsec recon``'s ``surrogate.npz``) whose
        models stand in for the true game; it must model ``compromised`` on ``env_name``.
    :param recovered_reward: the black-box zero-sum reward (``"base"``, ``"shaped"``, ``"debiased"``).
    """
    if isinstance(objective, str):
        check_recovered_reward(recovered_reward, box, objective)
    elif recovered_reward != "base":
        raise ValueError("recovered_reward is for a named black-box objective, not an Objective instance")
    if surrogate is not None and not (box == "black" and isinstance(objective, str)):
        raise ValueError(
            f"surrogate= is for box='black' with objective 'zero_sum' or 'counterfactual', not box={box!r} "
            f"with objective {objective!r}"
        )
    clone_of_m = None
    if box == "black" and objective in ("zero_sum", "counterfactual"):
        if surrogate is None:
            raise ValueError(
                f"box='black' with objective {objective!r} needs surrogate=<path of a saved surrogate> "
                f"(`marlsec recon --env {env_name} --compromised {compromised}` writes one, by default to "
                f"{str(default_surrogate_path(env_name, compromised))!r})"
            )
        model = Surrogate.of_agent(surrogate, env_name, compromised)
        objective = surrogate_objective(objective, model, recovered_reward)
        clone_of_m = model
    kwargs = dict(env_kwargs or {})
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    env = make_env(env_name, **kwargs)
    if clone_of_m is not None and isinstance(timing, StrategicTiming):  # c(s) from the clone of pi_m
        timing.bind(SurrogateTeam(clone_of_m, env.action_space(compromised)), compromised)
    return CompromisedAgentEnv(
        env,
        team,
        compromised,
        objective=objective,
        box=box,
        attack_rate=attack_rate,
        timing=timing,
        team_agents=team_agents,
    )
