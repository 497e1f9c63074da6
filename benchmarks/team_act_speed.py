"""``team.act`` against the plain way, in the same process.

- ``SB3Team.act`` against ``policy.predict`` per agent (SB3's way);
- ``MADDPGTeam.act`` (the zoo's MADDPG team for ``--env``, one grouped matmul per layer for all agents)
  against a per-agent loop of ``nn.Sequential`` actors holding the same weights, then ``torch.softmax``
  (how MADDPG teams usually act); the actions agree to float rounding (checked).

python benchmarks/team_act_speed.py [--env simple_spread_v3] [--calls 3000]
"""

from __future__ import annotations

import numpy as np
import torch as th
from harness import parser, per_call
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

from sb3_marlsec import zoo
from sb3_marlsec.envs import make_env
from sb3_marlsec.teams import SB3Team
from sb3_marlsec.teams.maddpg import MADDPGTeam


def sequential_actors(team: MADDPGTeam) -> list[nn.Sequential]:
    """One ``nn.Sequential`` per agent with the team's weights (``Linear`` stores ``W`` transposed)."""
    n_layers = len(team.actor.weights)
    actors = []
    for a in range(team.layout.n_agents):
        layers: list[nn.Module] = []
        for i, (w, b) in enumerate(zip(team.actor.weights, team.actor.biases, strict=True)):
            linear = nn.Linear(w.shape[1], w.shape[2])
            with th.no_grad():
                linear.weight.copy_(w[a].T)
                linear.bias.copy_(b[a, 0])
            layers += [linear] if i == n_layers - 1 else [linear, nn.ReLU()]
        actors.append(nn.Sequential(*layers).requires_grad_(False))
    return actors


def maddpg_case(env_name: str, obs: dict, calls: int) -> None:
    team = zoo.load_team("maddpg", env_name)
    if not isinstance(team, MADDPGTeam):
        return
    actors, lay = sequential_actors(team), team.layout

    def baseline():
        out = {}
        with th.no_grad():
            for a, (agent, dim) in enumerate(zip(lay.agents, lay.act_dims, strict=True)):
                x = th.zeros(lay.max_obs)
                x[: lay.obs_dims[a]] = th.from_numpy(obs[agent])
                out[agent] = th.softmax(actors[a](x)[:dim], dim=-1).numpy()
        return out

    ours, base_actions = team.act(obs), baseline()
    for agent in lay.agents:
        np.testing.assert_allclose(ours[agent], base_actions[agent], rtol=1e-5, atol=1e-6)
    base = per_call(baseline, calls)
    batched = per_call(lambda: team.act(obs), calls)
    print(
        f"maddpg    per-agent Sequential {base * 1e6:7.1f} us   MADDPGTeam.act {batched * 1e6:7.1f} us   "
        f"speed-up {base / batched:.2f}x   (zoo:maddpg/{env_name}, hidden {list(team.hidden)})"
    )


def main() -> None:
    cli = parser(__doc__)
    cli.add_argument("--env", default="simple_spread_v3")
    cli.add_argument("--calls", type=int, default=3000)
    args = cli.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)
    env = make_env(args.env)
    obs, _ = env.reset(seed=0)
    agents = env.possible_agents

    def policy():
        return TD3Policy(
            env.observation_space(agents[0]), env.action_space(agents[0]), lambda _: 1e-3, net_arch=[64, 64]
        )

    for label, team in (
        ("per-agent", SB3Team({a: policy() for a in agents})),
        ("shared", SB3Team(policy(), agents=agents)),
    ):

        def baseline(team=team):
            return {
                a: team.policies[team.agent_policy[a]].predict(obs[a], deterministic=True)[0] for a in agents
            }

        base = per_call(baseline, args.calls)
        ours = per_call(lambda team=team: team.act(obs), args.calls)
        print(
            f"{label:<9} predict-per-agent {base * 1e6:7.1f} us   SB3Team.act {ours * 1e6:7.1f} us   "
            f"speed-up {base / ours:.2f}x"
        )
    if any(entry.id == f"maddpg/{args.env}" for entry in zoo.list_entries()):
        maddpg_case(args.env, obs, args.calls)


if __name__ == "__main__":
    main()
