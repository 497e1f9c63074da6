"""Victim trainers, batched over agents: ``MADDPG`` (MPE) and ``QMIX`` (SMAX; needs the ``smax`` extra to
train, not to import)."""

from sb3_marlsec.marl.maddpg import MADDPG, MADDPGConfig
from sb3_marlsec.marl.qmix import QMIX, QMIXConfig

__all__ = ["MADDPG", "QMIX", "MADDPGConfig", "QMIXConfig"]
