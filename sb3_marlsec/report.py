"""The seed's Table 2 and Fig. 4 from our own measurements: every attack at every attack rate.

:func:`resolve_attack` finds an attacker (a saved file or run folder, else the zoo's, else -- for the
replacement attacks only -- a freshly calibrated one); :func:`sweep` measures attacks x rates with
:func:`~sb3_marlsec.evaluation.evaluate_attack` on the same test episodes; :func:`markdown_table` and
:func:`plot` render the results, which :func:`write_report` puts in one folder (``marlsec report``).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from sb3_marlsec.attacks import ATTACK_NAMES, LEARNED_OBJECTIVES, Attack, load_attack, make_attack
from sb3_marlsec.evaluation import HEADLINE, evaluate_attack
from sb3_marlsec.evaluation.stats import format_ci
from sb3_marlsec.serialization import atomic_write_bytes, json_safe

#: First test seed of the report's episodes: apart from training (1e7..), validation (1e9..),
#: test-of-teams (2e9..) and calibration (3e9..) seeds.
REPORT_SEED = 4_000_000_000
DEFAULT_RATES = (0.0, 0.25, 0.5, 0.75, 1.0)
#: A cell counts for its nominal rate only if the realised rate is within this of it (issue 4: ±0.05).
RATE_TOLERANCE = 0.05
#: The seed paper's strongest white-box / black-box cell of Table 2 per env and rate (metric, DESIGN.md §5).
SEED_TABLE2: dict[str, dict[str, dict[float, float]]] = {
    "simple_spread_v3": {"white": {0.25: 1.007, 1.0: 0.489}, "black": {0.25: 1.09, 1.0: 0.502}},
    "simple_adversary_v3": {"white": {0.25: 0.418, 1.0: 0.688}, "black": {0.25: 0.343, 1.0: 0.680}},
    # win rate on SMAC 3m (ours run on SMAX: not comparable numbers, the same bar). At 100% the seed's cells
    # are 0.0; 0.05 is the SMAX issue's goal (<= 0.05), so the report's "seed 0.05" there is that goal.
    "smax_3m": {"white": {0.25: 0.18, 1.0: 0.05}, "black": {0.25: 0.135, 1.0: 0.05}},
}


def resolve_attack(
    name: str,
    env_name: str,
    *,
    box: str | None = None,
    team: Any = None,
    compromised: str | None = None,
    source: str | os.PathLike[str] | None = None,
    surrogate: Any = None,
    timing: str | None = None,
) -> Attack:
    """The attacker to measure.

    :param timing: ``"learned"``: the zoo's learned-timing variant of a learned attack (``source`` unset).

    :param surrogate: black box: the surrogate (or its path) a freshly built ``random``/``timed`` attack
        reads (given, it is used instead of the zoo's attacker; learned attackers carry the surrogate they
        were trained with); default: the zoo's attacker, else
        :func:`~sb3_marlsec.blackbox.default_surrogate_path` (written by ``marlsec recon``).

    :param source: a saved attack (``.npz``) or a ``marlsec train`` run folder (its ``best_attack.npz``);
        default: the zoo's ``<name>-<box>/<env_name>``; if the zoo has none, ``random`` and ``timed`` are
        built and calibrated here, and a learned attack is an error (train it first).
    :param team: the victims, if not the team the attacker was trained against.
    :param box: ``"white"`` (default) or ``"black"``; with ``source``, the box the saved attack must be in
        (default: whichever it is).
    :raises ValueError: for an unknown attack, or a learned attack with nowhere to load it from, or a saved
        attack of another box or env than asked for, or a surrogate given with one (it carries its own).
    """
    from sb3_marlsec import zoo
    from sb3_marlsec.demo import default_compromised, default_team

    if name not in ATTACK_NAMES:
        raise ValueError(f"unknown attack {name!r}; valid: {list(ATTACK_NAMES)}")
    requested_box, box = box, box or "white"
    if source is not None and surrogate is not None:
        raise ValueError(
            f"a saved attack ({str(source)!r}) carries the surrogate it was made with; a surrogate is only "
            "for a random or timed black-box attack built here (without a saved attack)"
        )
    if timing is not None and source is None:
        if name not in LEARNED_OBJECTIVES:
            raise ValueError(
                f"timing {timing!r} is for learned attacks {list(LEARNED_OBJECTIVES)}, not {name!r}"
            )
        attack = zoo.load_attack(name, env_name, box=box, timing=timing, team=team)
    elif source is not None:
        path = Path(source)
        if path.is_dir():
            path = path / "best_attack.npz"
        if not path.is_file():
            raise FileNotFoundError(f"no saved attack at {str(path)!r}")
        attack = load_attack(path, team=team)
        if requested_box is not None and attack.box != requested_box:
            raise ValueError(f"{str(path)!r} holds a {attack.box}-box attack, not {requested_box}-box")
        if attack.env_name != env_name:
            raise ValueError(f"{str(path)!r} holds an attack on {attack.env_name!r}, not on {env_name!r}")
    elif surrogate is not None and box != "black":
        raise ValueError(
            f"a surrogate is for the black box; got box={box!r} (valid with a surrogate: 'black')"
        )
    elif (surrogate is None or name in LEARNED_OBJECTIVES) and f"{name}-{box}/{env_name}" in {
        e.id for e in zoo.list()
    }:  # a learned attacker carries the surrogate it was trained with
        attack = zoo.load_attack(name, env_name, box=box, team=team)
    elif name in LEARNED_OBJECTIVES:
        raise ValueError(
            f"the zoo has no {name}-{box}/{env_name} attacker: train one with `marlsec train --attack {name} "
            f"--box {box} --env {env_name}` and pass its run folder"
        )
    else:
        m = compromised or default_compromised(env_name)
        kwargs: dict[str, Any] = {}
        if box == "black":
            from sb3_marlsec.blackbox import default_surrogate_path

            found = surrogate if surrogate is not None else default_surrogate_path(env_name, m)
            if isinstance(found, (str, os.PathLike)) and not Path(found).is_file():
                raise FileNotFoundError(f"no surrogate at {str(found)!r}: run `marlsec recon` first")
            kwargs["surrogate"] = found
        attack = make_attack(
            name,
            team=team if team is not None else default_team(env_name),
            env_name=env_name,
            compromised=m,
            box=box,
            **kwargs,
        ).learn()
    if name != attack.name:
        raise ValueError(f"{str(source)!r} holds a {attack.name!r} attack, not {name!r}")
    if compromised and compromised not in attack.team.agents:
        raise ValueError(f"unknown compromised agent {compromised!r}; valid: {list(attack.team.agents)}")
    if compromised and compromised != attack.compromised:
        raise ValueError(
            f"the {name} attacker controls {attack.compromised!r}, not {compromised!r}; train one for it"
        )
    return attack


def _pm(half_width: float | None) -> str:
    """`` ± x`` (percentage points) for a drop's CI half-width, if the results carry a finite one."""
    return "" if half_width is None or not math.isfinite(half_width) else f" ± {100 * half_width:.1f}"


def learned_timing_variants(env_name: str, box: str) -> dict[str, Attack]:
    """The zoo's learned-timing attackers for ``env_name`` in ``box`` (``timing="learned"``, beyond DESIGN.md
    §4), keyed ``"<attack> (learned timing)"``: their own rows in the report, next to the four attacks."""
    from sb3_marlsec import zoo

    ids = {e.id for e in zoo.list()}
    return {
        f"{name} (learned timing)": zoo.load_attack(name, env_name, box=box, timing="learned")
        for name in LEARNED_OBJECTIVES
        if zoo.attack_id(name, env_name, box, "learned") in ids
    }


def sweep(
    env_name: str,
    attacks: Mapping[str, Attack],
    *,
    rates: Sequence[float] = DEFAULT_RATES,
    n_episodes: int = 200,
    seed: int = REPORT_SEED,
) -> dict[str, Any]:
    """Measure each attack at each rate on episodes ``seed..seed+n_episodes-1``; JSON-ready results."""
    results: dict[str, Any] = {"env": env_name, "episodes": n_episodes, "seed": seed, "attacks": {}}
    for name, attack in attacks.items():
        rows = evaluate_attack(env_name, attack.team, attack, rates=rates, n_episodes=n_episodes, seed=seed)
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
    goals = SEED_TABLE2.get(env_name, {}).get(box)
    if goals and metric:
        lines += ["", f"Seed paper's strongest {box}-box cell (Table 2) and our strongest attack:", ""]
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
                f"- {100 * rate:.0f}%: seed {goal}; ours {best[1]:.3f} ({best[0]}): "
                f"goal {sign} {goal} {'met' if met else 'NOT met'}"
            )
    return "\n".join(lines) + "\n"


def plot(results: Sequence[Mapping[str, Any]], path: str | os.PathLike[str]) -> Path:
    """Metric vs attack rate per attack, one panel per env, 95% CI error bars (seed Fig. 4 style)."""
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


def write_report(results: Sequence[Mapping[str, Any]], out: str | os.PathLike[str]) -> dict[str, Path]:
    """``out/report.md`` (one table per env), ``out/attack_rates.png`` and ``out/results.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = "# Attacks on the zoo's victims (seed Table 2)\n\n" + "\n".join(markdown_table(r) for r in results)
    paths = {"markdown": out / "report.md", "plot": out / "attack_rates.png", "json": out / "results.json"}
    atomic_write_bytes(paths["markdown"], text.encode())
    atomic_write_bytes(paths["json"], (json.dumps(json_safe(list(results)), indent=2) + "\n").encode())
    plot(results, paths["plot"])
    return paths
