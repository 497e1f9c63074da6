"""MADDPG speed: env steps/s, updates/s, the batched update against a per-agent loop, time to quality.

The per-agent baseline below does the same update (same batch, same losses) with one ``nn.Sequential``
actor and critic and one Adam per agent, in a Python loop over agents — how MADDPG is usually written.
Both run in this process on the same batches. The batched update also takes the actor loss through the
critic's split first layer, computes its gradients without autograd's graph (autograd's numbers, bit for
bit: ``BatchedMLP.squared_error_grad_`` and friends; the actor's own part where the actions are one segment
without padding) and uses fused Adam (``FusedAdam``: torch's fused kernel without ``Adam.step``'s per-step
regrouping); the second baseline column ("loop, fused") gives the loop torch's fused Adam and the same
written-out softmax, so the part due to batching alone can be read off.

    python benchmarks/maddpg_speed.py [--env simple_spread_v3] [--updates 10] [--rounds 20] \
        [--net-arch 64,64] [--run runs/maddpg/simple_spread_v3/seed0] [--variants]

``--variants`` also times the batched update with ``twin_critics`` (MATD3), with and without
``policy_delay=2``, and with ``share_parameters`` (one network per kind of agent), on the same batches, as a
ratio to the default batched update. Every method is timed in each of ``--rounds`` interleaved rounds; a
ratio printed is the median of the per-round ratios (so it need not equal the quotient of the two medians
printed beside it).

``--malloc default`` leaves glibc's memory settings as they are; by default the benchmark keeps freed memory
for the next update (:func:`sb3_marlsec.marl.malloc.retain_freed_memory`), as ``marlsec train-team`` does,
for both the batched update and the loop.

``--matmul-precision medium`` times every update (batched and loops) with its products' inputs rounded to
bfloat16 and summed in float32 (``MADDPGConfig.matmul_precision``: oneDNN's bfloat16 units where the CPU has
them).

``--run`` reads a ``marlsec train-team`` run's ``evaluations.jsonl`` and prints the wall time at which the
validation metric first reached the goal (simple_spread: 1.60 occupied landmarks; simple_adversary:
squared distance 0.17).
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import torch as th
from harness import Stopwatch, Summary, interleaved, parser, per_call, ratios, summarize
from torch import nn

from sb3_marlsec.marl import MADDPG
from sb3_marlsec.marl.buffer import JointBatch
from sb3_marlsec.marl.maddpg import MATMUL_PRECISIONS, matmul_precision
from sb3_marlsec.marl.malloc import retain_freed_memory
from sb3_marlsec.nn.layout import gumbel_softmax

GOALS = {
    "simple_spread_v3": ("occupied_landmarks", 1.60, True),
    "simple_adversary_v3": ("target_sq_distance", 0.17, False),
}


def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class LoopMADDPG:
    """Per-agent reference: the update of :meth:`MADDPG.train_step`, one agent at a time."""

    def __init__(self, algo: MADDPG, *, fused: bool = False) -> None:
        lay, cfg = algo.layout, algo.config
        hidden = list(cfg.net_arch)
        hidden_q = hidden if cfg.critic_net_arch is None else list(cfg.critic_net_arch)
        self.algo = algo
        self.fused = fused
        self.actors = [mlp([lay.max_obs, *hidden, lay.max_act]) for _ in lay.agents]
        self.critics = [mlp([lay.critic_dim, *hidden_q, 1]) for _ in lay.agents]
        self.actor_targets = [mlp([lay.max_obs, *hidden, lay.max_act]) for _ in lay.agents]
        self.critic_targets = [mlp([lay.critic_dim, *hidden_q, 1]) for _ in lay.agents]
        self.actor_opts = [
            th.optim.Adam(m.parameters(), lr=cfg.learning_rate, fused=fused) for m in self.actors
        ]
        self.critic_opts = [
            th.optim.Adam(m.parameters(), lr=cfg.learning_rate, fused=fused) for m in self.critics
        ]

    def train_step(self, batch: JointBatch) -> None:
        with matmul_precision(self.algo.config.matmul_precision):
            self._train_step(batch)

    def _train_step(self, batch: JointBatch) -> None:
        algo, cfg, lay = self.algo, self.algo.config, self.algo.layout
        masks = algo.masks
        with th.no_grad():
            next_logits = th.stack([m(batch.next_obs[:, i]) for i, m in enumerate(self.actor_targets)])
            next_actions = gumbel_softmax(next_logits, masks, fast=self.fused).transpose(0, 1)
            next_in = algo._critic_input(batch.next_obs, next_actions)
        for i in range(lay.n_agents):
            with th.no_grad():
                y = batch.rewards[:, i] + cfg.gamma * (1 - batch.dones) * self.critic_targets[i](
                    next_in
                ).squeeze(-1)
            q = self.critics[i](algo._critic_input(batch.obs, batch.actions)).squeeze(-1)
            loss = (q - y).pow(2).mean()
            self.critic_opts[i].zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(self.critics[i].parameters(), cfg.max_grad_norm)
            self.critic_opts[i].step()
        for i in range(lay.n_agents):
            logits = self.actors[i](batch.obs[:, i])
            own = gumbel_softmax(logits.unsqueeze(0), masks[:, i : i + 1], fast=self.fused)[0]
            actions = batch.actions.clone()
            actions[:, i] = own
            self.critics[i].requires_grad_(False)  # only the actor's gradient is needed
            q = self.critics[i](algo._critic_input(batch.obs, actions)).squeeze(-1)
            loss = -q.mean() + cfg.actor_reg * logits[:, : lay.act_dims[i]].pow(2).mean()
            self.actor_opts[i].zero_grad()
            loss.backward()
            self.critics[i].requires_grad_(True)
            nn.utils.clip_grad_norm_(self.actors[i].parameters(), cfg.max_grad_norm)
            self.actor_opts[i].step()
        with th.no_grad():
            for nets, targets in ((self.actors, self.actor_targets), (self.critics, self.critic_targets)):
                for net, tgt in zip(nets, targets, strict=True):
                    for p, tp in zip(net.parameters(), tgt.parameters(), strict=True):
                        tp.lerp_(p, cfg.tau)


def rate(fn, n: int) -> float:
    """Calls of ``fn`` per second over ``n`` calls, after one warm-up call."""
    return 1.0 / per_call(fn, n)


def _ratio(numerators: list[float], denominators: list[float]) -> Summary:
    """The per-round ratios' median and quartiles (interpolated as ``numpy.percentile``'s default)."""
    return summarize(ratios(numerators, denominators), quartiles="inclusive")


def _iqr(ratio: Summary) -> str:
    return f"{ratio.q1:.2f}-{ratio.q3:.2f}"


def time_to_goal(run: Path, env_name: str) -> str:
    metric, goal, higher = GOALS[env_name]
    records = [json.loads(line) for line in (run / "evaluations.jsonl").read_text().splitlines()]
    for rec in records:
        if (rec[metric] >= goal) if higher else (rec[metric] <= goal):
            minutes = rec["wall_time"] / 60
            return f"{metric} {rec[metric]:.3f} reached {goal} at {rec['timesteps']} steps, {minutes:.1f} min"
    best = max(records, key=lambda r: r[metric] if higher else -r[metric])
    return (
        f"goal {goal} not reached in {records[-1]['timesteps']} steps "
        f"({records[-1]['wall_time'] / 60:.1f} min); "
        f"best {metric} {best[metric]:.3f} at {best['timesteps']} steps"
    )


def main() -> None:
    cli = parser(__doc__)
    cli.add_argument("--env", default="simple_spread_v3")
    cli.add_argument("--updates", type=int, default=10, help="updates per round and method")
    cli.add_argument("--rounds", type=int, default=20, help="interleaved rounds (median of their ratios)")
    cli.add_argument("--collect", type=int, default=20_000, help="env steps for the collection rate")
    cli.add_argument("--threads", type=int, default=1)
    cli.add_argument("--batch-sizes", type=lambda s: [int(x) for x in s.split(",")], default=[1024, 256])
    cli.add_argument("--variants", action="store_true", help="also twin critics, policy_delay 2, shared")
    cli.add_argument(
        "--malloc",
        choices=["retain", "default"],
        default="retain",
        help="retain: keep freed memory for the next update, as marlsec train-team does "
        "(sb3_marlsec.marl.malloc); default: glibc's own settings",
    )
    cli.add_argument(
        "--matmul-precision",
        choices=list(MATMUL_PRECISIONS),
        default="highest",
        help="MADDPGConfig.matmul_precision for the batched update; the loops run at the same precision",
    )
    cli.add_argument("--run", type=Path, help="a train-team run folder, for the time to the goal")
    cli.add_argument(
        "--net-arch", type=lambda s: [int(x) for x in s.split(",")], default=[64, 64], help="hidden sizes"
    )
    cli.add_argument(
        "--critic-net-arch",
        type=lambda s: [int(x) for x in s.split(",")],
        default=None,
        help="the critics' hidden sizes (default: --net-arch)",
    )
    args = cli.parse_args()
    if args.rounds < 1 or args.updates < 1:
        cli.error(f"--rounds and --updates must be >= 1, got {args.rounds} and {args.updates}")
    th.set_num_threads(args.threads)
    malloc = args.malloc
    if malloc == "retain" and not retain_freed_memory():
        malloc = "default (not glibc)"
    nets = {
        "net_arch": args.net_arch,
        "critic_net_arch": args.critic_net_arch,
        "matmul_precision": args.matmul_precision,
    }

    algo = MADDPG(args.env, seed=0, learning_starts=10**12, buffer_size=args.collect + 10_000, **nets)
    with Stopwatch() as clock:
        algo.learn(args.collect)
    steps_per_s = algo.num_timesteps / clock.seconds
    rng = np.random.default_rng(0)
    loop, loop_fused = LoopMADDPG(algo), LoopMADDPG(algo, fused=True)
    variants = {}
    if args.variants:
        for name, kw in (
            ("twin", {"twin_critics": True}),
            ("twin, policy_delay 2", {"twin_critics": True, "policy_delay": 2}),
            ("shared parameters", {"share_parameters": True}),
        ):
            variants[name] = MADDPG(args.env, seed=0, buffer_size=10, **nets, **kw)
    arch = list(algo.config.net_arch)
    critic = arch if args.critic_net_arch is None else args.critic_net_arch
    print(
        f"env {args.env}, {algo.layout.n_agents} agents, actors {arch}, critics {critic}, "
        f"torch threads {args.threads}, malloc {malloc}, matmul precision {args.matmul_precision}"
    )
    print(f"collection ({algo.config.n_envs} envs in lockstep): {steps_per_s:,.0f} env steps/s")
    for batch_size in args.batch_sizes:
        batch = algo.buffer.sample(batch_size, rng)
        # interleaved short rounds, the order reversed every other round: this VM's speed drifts by tens of
        # percent within seconds, so each ratio is taken within a round and the rounds' median is printed
        models = [algo, loop, loop_fused, *variants.values()]
        timed = [lambda _, m=m, batch=batch: rate(lambda: m.train_step(batch), args.updates) for m in models]
        batched_ups, loop_ups, fused_ups, *variant_ups = interleaved(timed, args.rounds)
        b, lp, lf = (summarize(u).median for u in (batched_ups, loop_ups, fused_ups))
        x_loop, x_fused = _ratio(batched_ups, loop_ups), _ratio(batched_ups, fused_ups)
        print(
            f"batch {batch_size:5d}: updates/s batched {b:.1f}, per-agent loop {lp:.1f} "
            f"(x{x_loop.median:.2f}, IQR {_iqr(x_loop)}), loop, fused {lf:.1f} "
            f"(x{x_fused.median:.2f}, IQR {_iqr(x_fused)}); {args.rounds} rounds of {args.updates}"
        )
        for name, ups in zip(variants, variant_ups, strict=True):
            x_default = _ratio(ups, batched_ups)
            print(
                f"             batched, {name}: {summarize(ups).median:.1f} updates/s "
                f"(x{x_default.median:.2f} of the default batched, IQR {_iqr(x_default)})"
            )
    if args.run is not None:
        print(time_to_goal(args.run, args.env))


if __name__ == "__main__":
    main()
