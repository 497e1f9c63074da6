"""sb3_marlsec.envs.mpe_fast: PettingZoo's MPE physics and rewards over Python floats, bit for bit."""

import importlib

import numpy as np
import pytest

from sb3_marlsec.envs import ENV_NAMES, make_env
from sb3_marlsec.envs.mpe import COMMON_DEFAULTS, MPE_MODULES, SCENARIO_DEFAULTS
from sb3_marlsec.envs.mpe_fast import FastAdversaryScenario, FastSpreadScenario, FastWorld


def _stock(name, **kwargs):
    config = {**COMMON_DEFAULTS, **SCENARIO_DEFAULTS.get(name, {}), **kwargs}
    return importlib.import_module(MPE_MODULES[name]).parallel_env(**config)


def _bits(x):
    """Byte-exact view of a returned value (tells -0.0 from 0.0, unlike ==)."""
    if isinstance(x, dict):
        return (type(x).__name__, [(k, _bits(v)) for k, v in x.items()])
    if isinstance(x, tuple | list):
        return [_bits(v) for v in x]
    if isinstance(x, np.ndarray):
        return (x.dtype.str, x.shape, x.tobytes())
    if isinstance(x, float):
        return np.float64(x).tobytes()
    return x


def _world_bits(env):
    return [(e.state.p_pos.tobytes(), e.state.p_vel.tobytes()) for e in env.unwrapped.world.entities]


def _contacts(env):
    """Pairs of colliding entities that overlap now."""
    colliders = [e for e in env.unwrapped.world.entities if e.collide]
    return sum(
        np.linalg.norm(a.state.p_pos - b.state.p_pos) < a.size + b.size
        for i, a in enumerate(colliders)
        for b in colliders[i + 1 :]
    )


def _play_both(stock, ours, episodes, rng, *, extreme=0.5):
    """Same seeds, same actions (half of them 0/1 corners, which push agents into each other); returns
    how many overlapping collider pairs were seen."""
    contacts = 0
    for episode in range(episodes):
        assert _bits(stock.reset(seed=episode)) == _bits(ours.reset(seed=episode))
        while stock.agents:
            joint = {}
            for a in stock.agents:
                shape = stock.action_space(a).shape
                draw = rng.integers(0, 2, shape) if rng.random() < extreme else rng.random(shape)
                joint[a] = draw.astype(np.float32)
            copy = {a: v.copy() for a, v in joint.items()}
            assert _bits(stock.step(joint)) == _bits(ours.step(copy))
            assert _world_bits(stock) == _world_bits(ours)
            contacts += _contacts(ours)
    return contacts


def test_install_switches_world_and_the_two_scenarios():
    spread, adversary = make_env("simple_spread_v3").unwrapped, make_env("simple_adversary_v3").unwrapped
    assert type(spread.world) is FastWorld and type(spread.scenario) is FastSpreadScenario
    assert type(adversary.world) is FastWorld and type(adversary.scenario) is FastAdversaryScenario
    assert type(make_env("simple_tag_v3").unwrapped.world) is FastWorld


@pytest.mark.parametrize("name", ["simple_spread_v3", "simple_adversary_v3"])
def test_full_episodes_bit_for_bit_with_contacts(name):
    """Whole 25-step episodes of both seed scenarios, world state and every returned value byte for byte."""
    contacts = _play_both(_stock(name), make_env(name), 12, np.random.default_rng(0))
    if name == "simple_spread_v3":  # the contact forces really ran (simple_adversary has no colliders)
        assert contacts > 0


def test_max_speed_and_landmark_contacts_bit_for_bit():
    """simple_tag: max_speed clipping and colliding, immovable landmarks (obstacles)."""
    rng = np.random.default_rng(2)
    contacts = _play_both(_stock("simple_tag_v3"), make_env("simple_tag_v3"), 6, rng, extreme=0.9)
    assert contacts > 0


@pytest.mark.filterwarnings("ignore")
def test_nan_and_float64_actions_take_pettingzoos_path():
    stock, ours = _stock("simple_spread_v3"), make_env("simple_spread_v3")
    stock.reset(seed=3)
    ours.reset(seed=3)
    joint = {a: np.full(5, 0.5, np.float32) for a in stock.agents}
    joint["agent_1"] = np.array([0.5, np.nan, 0.5, 0.5, 0.5], np.float32)
    assert not ours._plain("agent_1", joint["agent_1"])
    assert not ours._plain("agent_0", joint["agent_0"].astype(np.float64))
    assert ours._plain("agent_0", joint["agent_0"])
    for env in (stock, ours):  # PettingZoo's ClipOutOfBoundsWrapper refuses it, for both
        with pytest.raises(AssertionError, match="nan"):
            env.step({a: v.copy() for a, v in joint.items()})
    stock.reset(seed=3)
    ours.reset(seed=3)
    joint = {a: np.full(5, 0.5, np.float64) for a in stock.agents}  # clipped and cast by PettingZoo's path
    assert _bits(stock.step({a: v.copy() for a, v in joint.items()})) == _bits(ours.step(joint))
    assert _world_bits(stock) == _world_bits(ours)


def test_action_noise_falls_back_to_the_stock_step():
    """u_noise draws from NumPy's global RNG: the stock world step runs, so the draws match."""
    stock, ours = _stock("simple_spread_v3"), make_env("simple_spread_v3")
    for env in (stock, ours):
        for agent in env.unwrapped.world.agents:
            agent.u_noise = 0.1
    for env in (stock, ours):
        env.reset(seed=4)
    for _ in range(5):
        joint = {a: np.full(5, 0.25, np.float32) for a in stock.agents}
        np.random.seed(7)
        expected = stock.step({a: v.copy() for a, v in joint.items()})
        np.random.seed(7)
        got = ours.step(joint)
        assert _bits(expected) == _bits(got)
    assert _world_bits(stock) == _world_bits(ours)


def test_float32_state_falls_back_to_numpy():
    """A state of another dtype (set by hand) takes PettingZoo's code: float32 arithmetic, same bits."""
    stock, ours = _stock("simple_spread_v3"), make_env("simple_spread_v3")
    for env in (stock, ours):
        env.reset(seed=5)
        for entity in env.unwrapped.world.entities:
            entity.state.p_pos = entity.state.p_pos.astype(np.float32)
    joint = {a: np.full(5, 0.75, np.float32) for a in stock.agents}
    assert _bits(stock.step({a: v.copy() for a, v in joint.items()})) == _bits(ours.step(joint))
    assert _world_bits(stock) == _world_bits(ours)


@pytest.mark.filterwarnings("ignore")
@pytest.mark.parametrize("first_movable", [True, False])
def test_coincident_colliders_match_numpy_nan(first_movable):
    """Two agents on the same spot: NumPy divides by zero (NaN forces); the fast step does the same (also
    when the first of the pair is immovable, so only the second one's force exists)."""
    stock, ours = _stock("simple_spread_v3"), make_env("simple_spread_v3")
    for env in (stock, ours):
        env.reset(seed=6)
        agents = env.unwrapped.world.agents
        agents[1].state.p_pos = agents[0].state.p_pos.copy()
        agents[0].movable = first_movable
    joint = {a: np.full(5, 0.5, np.float32) for a in stock.agents}
    expected = stock.step({a: v.copy() for a, v in joint.items()})
    got = ours.step(joint)
    assert _bits(expected) == _bits(got)
    assert _world_bits(stock) == _world_bits(ours)
    assert np.isnan(ours.unwrapped.world.agents[1].state.p_vel).all()


@pytest.mark.parametrize("name", ENV_NAMES)
def test_every_scenario_bit_for_bit(name):
    _play_both(_stock(name), make_env(name), 3, np.random.default_rng(8))
