"""Evaluation: statistics with confidence intervals, env metrics, clean team evaluation, G_m rollouts."""

from sb3_marlsec.evaluation.attack_eval import RateResult, evaluate_attack
from sb3_marlsec.evaluation.metrics import ENV_METRICS, HEADLINE
from sb3_marlsec.evaluation.rollout import GmEvaluation, evaluate_on_gm
from sb3_marlsec.evaluation.stats import MeanCI, mean_ci
from sb3_marlsec.evaluation.team_eval import TeamEvaluation, cooperating_agents, evaluate_team

__all__ = [
    "ENV_METRICS",
    "HEADLINE",
    "GmEvaluation",
    "MeanCI",
    "RateResult",
    "TeamEvaluation",
    "cooperating_agents",
    "evaluate_attack",
    "evaluate_on_gm",
    "evaluate_team",
    "mean_ci",
]
