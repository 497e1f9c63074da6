"""Wall time of the attack pipeline on this machine (goals: each attacker <= 15 min, the sweep <= 5 min).

    python benchmarks/attack_speed.py [--env simple_spread_v3] [--timesteps 20000] [--episodes 200]

1. trains each learned attacker (zero_sum, counterfactual; SB3 DDPG, ``hyperparams/ddpg.yml``) for
   ``--timesteps`` G_m decisions, and calibrates the timed attack (clean sample + rate table), timing each;
2. runs the full sweep: 4 attacks x 5 rates x ``--episodes`` episodes with ``evaluate_attack``, using the
   zoo's attackers (or, with ``--fresh``, the ones step 1 just trained), and reports env steps/s.
"""

from __future__ import annotations

import torch
from harness import Stopwatch, parser

from sb3_marlsec.attacks import make_attack
from sb3_marlsec.envs import default_compromised
from sb3_marlsec.report import sweep
from sb3_marlsec.resolve import resolve_attack
from sb3_marlsec.seeds import REPORT_SEED
from sb3_marlsec.zoo_manifest import default_team

RATES = (0.0, 0.25, 0.5, 0.75, 1.0)


def main() -> None:
    cli = parser(__doc__)
    cli.add_argument("--env", default="simple_spread_v3")
    cli.add_argument("--timesteps", type=int, default=20_000)
    cli.add_argument("--episodes", type=int, default=200)
    cli.add_argument("--threads", type=int, default=1)
    cli.add_argument("--fresh", action="store_true", help="sweep the attackers trained here, not the zoo's")
    cli.add_argument("--skip-training", action="store_true")
    args = cli.parse_args()
    torch.set_num_threads(args.threads)
    team, m = default_team(args.env), default_compromised(args.env)
    print(f"{args.env}: team {team}, compromised {m}, {torch.get_num_threads()} torch thread(s)")

    trained = {}
    if not args.skip_training:
        for name in ("zero_sum", "counterfactual", "timed"):
            attack = make_attack(
                name, team=team, env_name=args.env, compromised=m, rate=1.0 if name != "timed" else 0.5
            )
            with Stopwatch() as clock:
                if name == "timed":
                    attack.learn()
                else:
                    attack.learn(args.timesteps)
            wall = clock.seconds
            trained[name] = attack
            what = "calibration" if name == "timed" else f"{args.timesteps} decisions"
            rate = "" if name == "timed" else f" ({args.timesteps / wall:.0f} decisions/s)"
            print(
                f"train {name:<15} {what}: {wall:7.1f} s = {wall / 60:.2f} min{rate} (goal <= 15 min)",
                flush=True,
            )

    names = ("random", "timed", "counterfactual", "zero_sum")
    attacks = {
        n: trained[n] if args.fresh and n in trained else resolve_attack(n, args.env, box="white")
        for n in names
    }
    with Stopwatch() as clock:
        results = sweep(args.env, attacks, rates=RATES, n_episodes=args.episodes, seed=REPORT_SEED)
    wall = clock.seconds
    steps = len(names) * len(RATES) * args.episodes * 25
    print(
        f"sweep {len(names)} attacks x {len(RATES)} rates x {args.episodes} episodes: {wall:.1f} s = "
        f"{wall / 60:.2f} min ({steps / wall:.0f} env steps/s; goal <= 5 min)"
    )
    assert results["attacks"].keys() == set(names)


if __name__ == "__main__":
    main()
