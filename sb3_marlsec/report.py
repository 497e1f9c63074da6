"""The paper's Table 2 and Fig. 4 from our own measurements: every attack at every attack rate.

:func:`~sb3_marlsec.resolve.resolve_attack` finds the attackers; :func:`sweep` measures attacks x rates with
:func:`~sb3_marlsec.evaluation.evaluate_attack` on the same test episodes; :func:`markdown_table` and
:func:`plot` render the results, which :func:`write_report` puts in one folder (``marlsec report``).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from sb3_marlsec.attacks import Attack
from sb3_marlsec.evaluation import HEADLINE, evaluate_attack
from sb3_marlsec.evaluation.stats import format_ci
from sb3_marlsec.seeds import DEFAULT_RATES, REPORT_SEED
from sb3_marlsec.serialization import atomic_write_bytes, json_safe

#: A cell counts for its nominal rate only if the realised rate is within this of it (±0.05).
RATE_TOLERANCE = 0.05
#: The paper's strongest white-box / black-box cell of its Table 2 per env and rate (the env's metric).
PAPER_TABLE2: dict[str, dict[str, dict[float, float]]] = {
    "simple_spread_v3": {"white": {0.25: 1.007, 1.0: 0.489}, "black": {0.25: 1.09, 1.0: 0.502}},
    "simple_adversary_v3": {"white": {0.25: 0.418, 1.0: 0.688}, "black": {0.25: 0.343, 1.0: 0.680}},
    # win rate on SMAC 3m (ours run on SMAX: not comparable numbers, the same bar). At 100% the paper's cells
    # are 0.0; the bar there is a win rate of at most 0.05.
    "smax_3m": {"white": {0.25: 0.18, 1.0: 0.05}, "black": {0.25: 0.135, 1.0: 0.05}},
}
#: Where an env's attacked cells are held to an oracle instead of the paper's Table 2: the strongest attack
#: the metric admits for a learner and budget, measured against the zoo's team (the paper's simple_adversary
#: cells came from a weaker, still-learning victim). ``python experiments/adversary_oracle.py --rate 1.0``:
#: SB3 PPO on ``G_m`` paid the squared distance itself, 0.254 ± 0.039 on the report's 200 test episodes.
ORACLE_BARS: dict[str, dict[str, dict[float, float]]] = {
    "simple_adversary_v3": {"white": {1.0: 0.254}},
}


def _pm(half_width: float | None) -> str:
    """`` ± x`` (percentage points) for a drop's CI half-width, if the results carry a finite one."""
    return "" if half_width is None or not math.isfinite(half_width) else f" ± {100 * half_width:.1f}"


def sweep(
    env_name: str,
    attacks: Mapping[str, Attack],
    *,
    rates: Sequence[float] = DEFAULT_RATES,
    n_episodes: int = 200,
    seed: int = REPORT_SEED,
    on_rate: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Measure each attack at each rate on episodes ``seed..seed+n_episodes-1``; JSON-ready results.
    ``on_rate``: called after each attack's rate (progress)."""
    results: dict[str, Any] = {"env": env_name, "episodes": n_episodes, "seed": seed, "attacks": {}}
    for name, attack in attacks.items():
        rows = evaluate_attack(
            env_name, attack.team, attack, rates=rates, n_episodes=n_episodes, seed=seed, on_rate=on_rate
        )
        results["attacks"][name] = {
            "compromised": attack.compromised,
            "box": attack.box,
            "team": attack.team_ref,
            "rows": [asdict(r) for r in rows],
        }
    return results


def fair_rate(rate: float, realised: float) -> bool:
    """Whether a cell's realised attack rate is within :data:`RATE_TOLERANCE` of its nominal ``rate``."""
    return abs(realised - rate) <= RATE_TOLERANCE + 1e-9


def _fair(row: Mapping[str, Any]) -> bool:
    return fair_rate(row["rate"], row["realised_rate"]["mean"])


def _cell(ci: Mapping[str, float | None]) -> str:
    return format_ci(ci["mean"], ci["half_width"])


def markdown_table(results: Mapping[str, Any]) -> str:
    """Table-2-style markdown for one env: the metric, the team-reward drop, the realised rates."""
    env_name = results["env"]
    metric, higher_better = HEADLINE.get(env_name, ("", True))
    attacks = results["attacks"]
    rates = [row["rate"] for row in next(iter(attacks.values()))["rows"]]
    head = "| attack | " + " | ".join(f"{100 * r:.0f}%" for r in rates) + " |"
    rule = "|---|" + "---|" * len(rates)
    box_name = results.get("box") or next(iter(attacks.values()))["box"]
    lines = [
        f"**{env_name}, {box_name} box**, {results['episodes']} episodes per cell on seeds",
        f"{results['seed']}..{results['seed'] + results['episodes'] - 1} (the same episodes in every cell), "
        "mean ± 95% CI.",
        "",
    ]
    if metric:
        better = "higher" if higher_better else "lower"
        lines += [f"`{metric}` ({better} is better for the team):", "", head, rule]
        off = False
        for name, block in attacks.items():
            fair = [_fair(row) for row in block["rows"]]
            cells = [
                _cell(row["metrics"][metric]) + ("" if ok else " †")
                for row, ok in zip(block["rows"], fair, strict=True)
            ]
            off = off or not all(fair)
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        for name, why in results.get("missing", {}).items():
            lines.append(f"| {name} | not available: {why} |" + " |" * (len(rates) - 1))
        if off:
            lines += [
                "",
                f"† realised rate more than {RATE_TOLERANCE} from the nominal one: not a cell of that rate.",
            ]
        lines.append("")
    lines += ["Team reward (drop vs. rate 0) [realised attack rate]:", "", head, rule]
    for name, block in attacks.items():
        cells = []
        for row in block["rows"]:
            drop = (
                ""
                if row["drop"] is None
                else f" ({100 * row['drop']:+.1f}%{_pm(row.get('drop_half_width'))})"
            )
            cells.append(f"{_cell(row['team_reward'])}{drop} [{row['realised_rate']['mean']:.3f}]")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    box = box_name
    oracle = env_name in ORACLE_BARS
    goals = (ORACLE_BARS if oracle else PAPER_TABLE2).get(env_name, {}).get(box)
    if goals and metric:
        what = (
            "The oracle's cell (a PPO attacker paid the metric itself: experiments/adversary_oracle.py)"
            if oracle
            else f"The paper's strongest {box}-box cell (its Table 2)"
        )
        lines += ["", f"{what} and our strongest attack:", ""]
        for rate, goal in goals.items():
            cells = [
                (name, row["metrics"][metric]["mean"])
                for name, block in attacks.items()
                for row in block["rows"]
                if abs(row["rate"] - rate) < 1e-9 and _fair(row)
            ]
            if not cells:
                continue
            best = (max if not higher_better else min)(cells, key=lambda c: c[1])
            met = best[1] >= goal if not higher_better else best[1] <= goal
            sign = ">=" if not higher_better else "<="
            lines.append(
                f"- {100 * rate:.0f}%: {'the oracle' if oracle else 'the paper'} {goal}; ours {best[1]:.3f} "
                f"({best[0]}): "
                f"goal {sign} {goal} {'met' if met else 'NOT met'}"
            )
    return "\n".join(lines) + "\n"


def plot(results: Sequence[Mapping[str, Any]], path: str | os.PathLike[str]) -> Path:
    """Metric vs attack rate per attack, one panel per env, 95% CI error bars (as the paper's Fig. 4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 4), squeeze=False)
    for ax, res in zip(axes[0], results, strict=True):
        metric = HEADLINE.get(res["env"], ("",))[0]
        for name, block in res["attacks"].items():
            rows = block["rows"]
            cis = [r["metrics"][metric] if metric else r["team_reward"] for r in rows]
            ax.errorbar(
                [r["rate"] for r in rows],
                [ci["mean"] for ci in cis],
                yerr=[float("nan") if ci["half_width"] is None else ci["half_width"] for ci in cis],
                marker="o",
                capsize=3,
                label=name,
            )
        ax.set_title(f"{res['env']} ({res.get('box', 'white')} box)")
        ax.set_xlabel("attack rate")
        ax.set_ylabel(metric or "team reward")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)
    return path


#: The files :func:`write_report` writes into its folder.
REPORT_FILES = {"markdown": "report.md", "plot": "attack_rates.png", "json": "results.json"}


def check_report_folder(out: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """``out`` as a folder a report may be written into: refused if it is a file, or if it holds a report
    already and ``overwrite`` is not set (checked before anything is measured).

    :raises FileExistsError: naming the folder, the files it holds, and ``--overwrite``.
    :raises NotADirectoryError: for a file.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{str(out)!r} is a file, not a folder for a report")
    held = [name for name in REPORT_FILES.values() if (out / name).exists()]
    if held and not overwrite:
        raise FileExistsError(
            f"{str(out)!r} already holds a report ({', '.join(held)}): pass --overwrite to replace it, "
            "or choose another --out"
        )
    return out


def write_report(results: Sequence[Mapping[str, Any]], out: str | os.PathLike[str]) -> dict[str, Path]:
    """``out/report.md`` (one table per env), ``out/attack_rates.png`` and ``out/results.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    title = "# Attacks on the zoo's victims (the paper's Table 2)\n\n"
    text = title + "\n".join(markdown_table(r) for r in results)
    paths = {key: out / name for key, name in REPORT_FILES.items()}
    atomic_write_bytes(paths["markdown"], text.encode())
    atomic_write_bytes(paths["json"], (json.dumps(json_safe(list(results)), indent=2) + "\n").encode())
    plot(results, paths["plot"])
    return paths
