"""Evaluation: statistics with confidence intervals and rollouts on ``G_m``."""

from sb3_marlsec.evaluation.rollout import GmEvaluation, evaluate_on_gm
from sb3_marlsec.evaluation.stats import MeanCI, mean_ci

__all__ = ["GmEvaluation", "MeanCI", "evaluate_on_gm", "mean_ci"]
