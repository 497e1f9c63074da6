"""Hyperparameter checks shared by ``marlsec train`` and ``train-team`` (``sb3_marlsec.hyperparams``)."""

import numpy as np
import pytest
from stable_baselines3 import DDPG, PPO, SAC

from sb3_marlsec.attacks.learned import check_learner_hyperparams
from sb3_marlsec.hyperparams import check_positive_ints, check_value_types
from sb3_marlsec.marl.maddpg import MADDPGConfig

DEFAULTS = {"lr": 1e-3, "batch_size": 256, "twin": False, "arch": (64, 64), "name": "x", "other": None}


@pytest.mark.parametrize(
    ("values", "needle"),
    [
        ({"lr": "abc"}, "'lr' must be a number, got 'abc'"),
        ({"lr": True}, "'lr' must be a number, got True"),
        ({"batch_size": 2.5}, "'batch_size' must be an integer, got 2.5"),
        ({"batch_size": "1e6"}, "'batch_size' must be a number, got '1e6'"),  # YAML reads 1e6 as a string
        ({"twin": 1}, "'twin' must be true or false, got 1"),
    ],
)
def test_check_value_types_names_the_key_and_value(values, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        check_value_types(values, DEFAULTS, "thing")


def test_check_value_types_accepts_what_fits():
    check_value_types(
        {"lr": 1, "batch_size": 64, "twin": True, "arch": [8], "name": 3, "other": "y", "new": 1},
        DEFAULTS,
        "x",
    )
    # the Python API: NumPy scalars, and SB3 schedules where the default is a float
    check_value_types({"lr": np.float32(0.5), "batch_size": np.int64(8)}, DEFAULTS, "x")
    check_value_types({"lr": lambda progress: 1e-3 * progress}, DEFAULTS, "x")


def test_yaml_exponent_without_a_dot_gets_a_hint():
    with pytest.raises(ValueError, match=r"got '1e-3' \(YAML reads 1e-3 as text: write 0.001\)"):
        check_value_types({"lr": "1e-3"}, DEFAULTS, "thing")
    with pytest.raises(ValueError, match=r"\(YAML reads 1e6 as text: write 1000000\)"):
        check_value_types({"batch_size": "1e6"}, DEFAULTS, "thing")


@pytest.mark.parametrize(
    ("values", "needle"),
    [
        ({"net_arch": 64}, "net_arch must be a list of layer sizes >= 1, e.g. [64, 64]; got 64"),
        ({"net_arch": [64, "x"]}, "net_arch must be a list of layer sizes"),
        ({"local_critic": 5}, "local_critic must be an agent name or a list of them, got 5"),
    ],
)
def test_maddpg_list_hyperparameters(values, needle):
    with pytest.raises(ValueError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        MADDPGConfig.from_dict(values)


def test_check_positive_ints():
    check_positive_ints({"eval_freq": 5, "n_timesteps": 1}, ("eval_freq", "n_timesteps", "absent"))
    for bad in (0, -1, 2.0, "5", True):
        with pytest.raises(ValueError, match="eval_freq must be an integer >= 1"):
            check_positive_ints({"eval_freq": bad}, ("eval_freq",))


def test_learner_hyperparameters_are_checked_against_the_sb3_algorithm():
    check_learner_hyperparams(
        PPO, {"n_steps": 64, "clip_range": 0.1, "noise_type": "none", "policy": "MlpPolicy"}
    )
    check_learner_hyperparams(SAC, {"train_freq": [1, "episode"], "ent_coef": "auto_0.1"})
    with pytest.raises(ValueError, match=r"unknown PPO hyperparameter\(s\) \['buffer_size'\]; valid: \["):
        check_learner_hyperparams(PPO, {"buffer_size": 10})
    with pytest.raises(ValueError, match=r"unknown SAC hyperparameter\(s\) \['seed'\]"):  # set by the attack
        check_learner_hyperparams(SAC, {"seed": 3})
    with pytest.raises(ValueError, match="SAC hyperparameter 'batch_size' must be a number, got 'abc'"):
        check_learner_hyperparams(SAC, {"batch_size": "abc"})

    class AnyKeywords(DDPG):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)

    check_learner_hyperparams(AnyKeywords, {"anything": 1})  # a subclass with **kwargs may take anything


def test_saved_attackers_load_whatever_their_hyperparameters():
    """Only training checks the learner's hyperparameters: loading needs just the policy."""
    from sb3_marlsec.attacks import make_attack

    attack = make_attack(
        "zero_sum",
        team="zoo:random/simple_spread_v3",
        env_name="simple_spread_v3",
        compromised="agent_0",
        hyperparams={"bogus": 1},
    )
    with pytest.raises(ValueError, match=r"unknown DDPG hyperparameter\(s\) \['bogus'\]"):
        attack.make_learner()
