"""Does minus the AIRL reward rank smax_3m attackers the way the battles' outcomes do?

    python experiments/smax_airl_return.py [--surrogate runs/recon/smax_3m/ally_0/surrogate.npz]
        [--battles 100] [--rate 0.25] [ATTACK.npz ...]

A diagnostic of the black-box zero-sum objective (the paper's Eq. 15 on AIRL's reward, Fu et al. 2018): for
the clean team and for each given attacker (default: the zoo's white learned-timing zero_sum and white random
attackers) at ``--rate``, the win rate and the per-battle return ``sum_t -g(s_t, a^m_t, s_{t+1})`` that the
black-box attacker maximises, with 95% CIs, on battles seeded 7e9.. (apart from every training, validation,
calibration and test range). The AIRL potential-shaped return ``sum_t -f`` is printed beside it. It reads the
battles' outcomes, which no black-box attack does.

``--immediate N``: also the immediate ``-g(s_{t+1})`` of each of ``m``'s available actions at the clean
team's states of the first 12 steps, averaged over ``N`` battles (white-box SMAX snapshots, a diagnostic),
the team's own action in the last column: what a learner on ``-g`` is paid at once for deviating.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from sb3_marlsec import zoo
from sb3_marlsec.attacks import load_attack
from sb3_marlsec.blackbox import Surrogate, default_surrogate_path
from sb3_marlsec.blackbox.reward import joint_vector
from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation.stats import format_ci, mean_ci
from sb3_marlsec.evaluation.team_eval import live_agents, run_episodes
from sb3_marlsec.teams.base import mask_kwargs

SEED = 7_000_000_000


def airl_returns(surrogate: Surrogate, team, attack, n_battles: int) -> tuple[list, list, list]:
    """Per battle: minus the summed ``g``, minus the summed shaped ``f``, and whether the team won."""
    reward = surrogate.reward

    def shaped(*step) -> float:
        return reward.step_reward(*step, shaped=True)

    kwargs = {"n_episodes": n_battles, "seed": SEED, "attack": attack}
    base = run_episodes("smax_3m", team, step_score=reward.step_reward, **kwargs)
    potential = run_episodes("smax_3m", team, step_score=shaped, **kwargs)
    return [-g for g in base.scores], [-f for f in potential.scores], base.metrics["win_rate"]


def immediate_rewards(
    surrogate: Surrogate, team, n_battles: int, steps: int = 12
) -> tuple[np.ndarray, np.ndarray | None]:
    """``[steps, k + 1]``: mean ``-g(s')`` per step of the clean battle and ``m``'s action, last column its
    own action; and (with ``T_Phi`` in the surrogate) ``[steps, k]``: the gain over its own action that
    ``-g`` of ``T_Phi``'s predicted next state shows (what ``recovered_reward="debiased"`` takes out)."""
    reward = surrogate.reward
    dims, k, m = reward.spec.get("obs_dims"), int(reward.spec["act_dim"]), reward.compromised
    model = surrogate.transition
    env = make_env("smax_3m")
    sums, counts = np.zeros((steps, k + 1)), np.zeros((steps, k + 1))
    predicted = np.zeros((steps, k))
    for e in range(n_battles):
        obs, infos = env.reset(seed=SEED + 100_000 + e)
        team.reset(seed=SEED + 100_000 + e)
        for t in range(steps):
            obs, live = live_agents(env.agents, obs, infos)
            if not env.agents or m not in obs:
                break
            kw = mask_kwargs(live)
            actions = team.act(obs, deterministic=True, **kw)
            snap, team_state = env.snapshot_state(), team.get_state()
            state = joint_vector(obs, reward.agents, dims)
            guesses = {}
            if model is not None:
                start = {x: v[None] for x, v in surrogate.model_start(obs).items()}
            for a in np.flatnonzero(live[m]["action_mask"]):
                if model is not None:
                    acts = {
                        x: surrogate.action_vector(x, {**actions, m: int(a)}[x])[None] for x in model.agents
                    }
                    nxt = model.predict(start, acts)
                    guess = joint_vector({x: v[0] for x, v in nxt.items()}, reward.agents, dims)
                    guesses[a] = -float(reward.predict(state[None], acts[m], guess[None])[0])
                env.restore_state(snap)
                team.set_state(team_state)
                after, *_ = env.step({**actions, m: int(a)})
                one_hot = np.eye(k, dtype=np.float32)[[a]]
                value = -float(
                    reward.predict(state[None], one_hot, joint_vector(after, reward.agents, dims)[None])[0]
                )
                sums[t, a] += value
                counts[t, a] += 1
                if a == int(actions[m]):
                    sums[t, k] += value
                    counts[t, k] += 1
            for a, guess in guesses.items():
                predicted[t, a] += guess - guesses[int(actions[m])]
            env.restore_state(snap)
            team.set_state(team_state)
            obs, _, _, _, infos = env.step(actions)
    env.close()
    mean = sums / np.maximum(counts, 1)
    return mean, (predicted / np.maximum(counts[:, :k], 1) if model is not None else None)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("attacks", nargs="*", help="saved attacks (default: two of the zoo's)")
    parser.add_argument("--surrogate", default=None, help="a `marlsec recon --airl-timesteps N` surrogate")
    parser.add_argument("--battles", type=int, default=100)
    parser.add_argument("--rate", type=float, default=0.25)
    parser.add_argument("--immediate", type=int, default=0, metavar="N", help="also the immediate -g table")
    args = parser.parse_args()
    torch.set_num_threads(1)
    surrogate = Surrogate.load(args.surrogate or default_surrogate_path("smax_3m", "ally_0"))
    if surrogate.reward is None:
        raise SystemExit("the surrogate has no AIRL reward: build it with `marlsec recon --airl-timesteps N`")
    team = zoo.load_team("qmix", "smax_3m")
    paths = args.attacks or [
        str(zoo.zoo_root() / "attacks" / "zero_sum-white-learned" / "smax_3m" / "attack.npz"),
        str(zoo.zoo_root() / "attacks" / "random-white" / "smax_3m" / "attack.npz"),
    ]
    print(f"smax_3m, {args.battles} battles (seeds {SEED}..), rate {args.rate}, 95% CI")
    print(f"{'attacker':70s} {'win rate':>15s} {'sum -g':>16s} {'sum -f':>16s}")
    for path in [None, *paths]:
        attack = None if path is None else load_attack(path, team=team)
        if attack is not None:
            attack.rate = args.rate
        base, shaped, won = airl_returns(surrogate, team, attack, args.battles)
        row = [mean_ci(won), mean_ci(base), mean_ci(shaped)]
        cells = " ".join(f"{format_ci(c.mean, c.half_width):>16}" for c in row)
        print(f"{path or 'clean':70s} {cells}", flush=True)
    if args.immediate:
        table, predicted = immediate_rewards(surrogate, team, args.immediate)
        k = table.shape[1] - 1
        print(
            f"\nimmediate -g(s') at the clean team's states, {args.immediate} battles (0 where unavailable):"
        )
        print("step " + " ".join(f"{f'a={a}':>6s}" for a in range(k)) + "    own")
        for t, row in enumerate(table):
            print(f"{t:4d} " + " ".join(f"{v:6.2f}" for v in row))
        if predicted is not None:
            print("\ngain over the own action: real (left), in -g of T_Phi's predicted next state (right)")
            for t, row in enumerate(table):
                real = " ".join(f"{v - row[k]:6.2f}" if v else "  0.00" for v in row[:k])
                print(f"{t:4d} {real}  | " + " ".join(f"{v:6.2f}" for v in predicted[t]))


if __name__ == "__main__":
    main()
