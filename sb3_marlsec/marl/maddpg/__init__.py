"""MADDPG (Lowe et al. 2017), batched over agents: the trainer, its hyperparameters and its checkpoints.

>>> from sb3_marlsec.marl.maddpg import MADDPG
>>> algo = MADDPG("simple_spread_v3", seed=0).learn(100_000)
"""

from sb3_marlsec.marl.maddpg.algorithm import MADDPG
from sb3_marlsec.marl.maddpg.checkpoint import CHECKPOINT_FORMAT
from sb3_marlsec.marl.maddpg.config import (
    MATMUL_PRECISIONS,
    MADDPGConfig,
    bf16_products_available,
    matmul_precision,
)

__all__ = [
    "CHECKPOINT_FORMAT",
    "MADDPG",
    "MATMUL_PRECISIONS",
    "MADDPGConfig",
    "bf16_products_available",
    "matmul_precision",
]
