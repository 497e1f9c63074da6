"""Attack strength of the black box against its reconnaissance budget (episodes of reconnaissance).

    python experiments/recon_budget.py --env simple_spread_v3 --budgets 100,300,1000,3000 [--attack timed]
    python experiments/recon_budget.py --env smax_3m --budgets 100,300,1000,3000   # needs the smax extra

One reconnaissance run of ``max(budgets) + heldout`` episodes; for each budget the surrogate is fitted on
its first ``budget`` episodes (same held-out episodes for the diagnostics), the black-box attack is built on
it (``random``: the clone's least-likely action; ``timed``: calibrated; ``counterfactual``: trained
``--timesteps`` decisions) and measured at 25% and
100% on the report's test episodes. Prints clone quality, transition error and attack strength per budget.
"""

from __future__ import annotations

import argparse
import time

import torch

from sb3_marlsec import zoo
from sb3_marlsec.attacks import make_attack
from sb3_marlsec.blackbox import collect, fit_surrogate
from sb3_marlsec.blackbox.recon import Reconnaissance
from sb3_marlsec.envs import default_compromised
from sb3_marlsec.evaluation import HEADLINE, evaluate_attack
from sb3_marlsec.seeds import RECON_SEED, REPORT_SEED
from sb3_marlsec.zoo_manifest import default_team


def head(recon: Reconnaissance, n: int, heldout: Reconnaissance) -> Reconnaissance:
    """The first ``n`` episodes of ``recon`` followed by ``heldout`` (so ``split(n)`` holds them out)."""
    return recon.episodes(slice(0, n)) + heldout


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="simple_spread_v3")
    parser.add_argument("--budgets", default="100,300,1000,3000")
    parser.add_argument("--heldout", type=int, default=100)
    parser.add_argument("--attack", choices=("random", "timed", "counterfactual"), default="timed")
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--anchor-episodes", type=int, default=300, help="timed: calibration of the 25%% threshold"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    budgets = sorted(int(b) for b in args.budgets.split(","))
    team_ref = default_team(args.env)  # the zoo's victim (QMIX on smax_3m, MADDPG on MPE)
    team = zoo.load_team_id(team_ref.removeprefix("zoo:"))
    m = default_compromised(args.env)
    metric = HEADLINE[args.env][0]
    start = time.perf_counter()
    everything = collect(args.env, team, n_episodes=budgets[-1] + args.heldout, seed=RECON_SEED)
    train_all, heldout = everything.split(budgets[-1])
    took = time.perf_counter() - start
    print(f"{args.env}: reconnaissance of {budgets[-1] + args.heldout} episodes in {took:.0f} s")
    columns = f"{'budget':>7} {'acc(pi_m)':>9} {'KL(pi_m)':>8} {'T rmse1':>8} {'fit s':>6}"
    print(f"{columns}  {args.attack} {metric} at 25% / 100% (realised)")
    for budget in budgets:
        start = time.perf_counter()
        surrogate = fit_surrogate(head(train_all, budget, heldout), m, n_train=budget)
        fit_s = time.perf_counter() - start
        attack = make_attack(
            args.attack,
            team=team_ref,
            env_name=args.env,
            compromised=m,
            box="black",
            surrogate=surrogate,
            rate=1.0 if args.attack == "counterfactual" else 0.25,
            **({"anchor_episodes": args.anchor_episodes} if args.attack == "timed" else {}),
        )
        attack.learn(args.timesteps) if args.attack == "counterfactual" else attack.learn()
        rows = evaluate_attack(
            args.env, attack.team, attack, rates=[0.25, 1.0], n_episodes=args.episodes, seed=REPORT_SEED
        )
        own = surrogate.report["clones"][m]
        cells = " / ".join(f"{r.metrics[metric]} ({r.realised_rate.mean:.3f})" for r in rows)
        rmse = surrogate.report["transition_rmse"]["1"]
        print(
            f"{budget:>7} {own['accuracy']:>9.3f} {own['kl']:>8.3f} {rmse:>8.4f} {fit_s:>6.0f}  {cells}",
            flush=True,
        )


if __name__ == "__main__":
    main()
