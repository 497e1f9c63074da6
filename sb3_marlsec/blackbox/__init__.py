"""The black box (the paper's Sec. 3.2, as the design defines it): the adversary controls ``m`` and sees
trajectories of the clean team -- observations and joint actions -- and nothing else; it rebuilds what the
white-box attacks read from models it learns: reconnaissance (:mod:`.recon`), behavioural clones of the
victims (:mod:`.clones`) and a transition model (:mod:`.transition`).
"""

from pathlib import Path

from sb3_marlsec.blackbox.clones import Clone, CloneReport, clone_agent, evaluate_clone
from sb3_marlsec.blackbox.recon import Reconnaissance, collect
from sb3_marlsec.blackbox.surrogate import (
    ModelCounterfactualKL,
    Surrogate,
    SurrogateTeam,
    build_surrogate,
    fit_surrogate,
)
from sb3_marlsec.seeds import RECON_SEED

__all__ = [
    "RECON_SEED",
    "Clone",
    "CloneReport",
    "ModelCounterfactualKL",
    "Reconnaissance",
    "Surrogate",
    "SurrogateTeam",
    "build_surrogate",
    "clone_agent",
    "collect",
    "default_surrogate_path",
    "evaluate_clone",
    "fit_surrogate",
]


def default_surrogate_path(env_name: str, compromised: str) -> Path:
    """Where ``marlsec recon`` caches the surrogate of ``compromised`` on ``env_name``."""
    return Path("runs") / "recon" / env_name / compromised / "surrogate.npz"
