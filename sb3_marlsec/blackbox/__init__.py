"""The black box (seed Sec. 3.2, DESIGN.md §4): the adversary controls ``m`` and sees trajectories of the
clean team -- observations and joint actions -- and nothing else; it rebuilds what the white-box attacks
read from models it learns: reconnaissance (:mod:`.recon`), behavioural clones of the victims
(:mod:`.clones`) and a transition model (:mod:`.transition`).
"""

from sb3_marlsec.blackbox.clones import Clone, CloneReport, clone_agent, evaluate_clone
from sb3_marlsec.blackbox.recon import RECON_SEED, Reconnaissance, collect

__all__ = ["RECON_SEED", "Clone", "CloneReport", "Reconnaissance", "clone_agent", "collect", "evaluate_clone"]
