"""The outer loops: train a victim team (:mod:`.team`, ``marlsec train-team``) and an attacker
(:mod:`.attack`, ``marlsec train``) into run folders (:mod:`.folder`) that stop cleanly on a signal
(:mod:`.stopping`) and resume."""

from sb3_marlsec.runs.attack import train_attack
from sb3_marlsec.runs.team import train_team

__all__ = ["train_attack", "train_team"]
