"""smax_3m: the SMAX (JaxMARL) battle as a PettingZoo env, and its batched variant.

Tests that need JAX take the ``smax`` fixture (skipped without the extra); the import-hygiene tests run
everywhere. Every env shares one compilation (``sb3_marlsec.envs.smax.kernels``), so keep one batch size.
"""

import itertools
import subprocess
import sys

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import parallel_api_test

from sb3_marlsec.envs import ENV_NAMES, SMAX_ENV_NAMES, make_env

AGENTS = ["ally_0", "ally_1", "ally_2"]
B = 3  # the one batch size of the vector tests (each size compiles once)


@pytest.fixture(scope="module")
def smax():
    pytest.importorskip("jaxmarl")
    from sb3_marlsec.envs import smax

    return smax


def focus_fire(mask: np.ndarray) -> int:
    """Shoot the first enemy in range, else move east (towards the enemy), else stop (dead)."""
    shoot = np.flatnonzero(mask[5:])
    return int(5 + shoot[0]) if shoot.size else (1 if mask[1] else 4)


def random_valid(rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
    """One random available action per row of ``mask`` (any leading shape)."""
    return np.argmax(np.where(mask == 1, rng.random(mask.shape), -1.0), axis=-1)


def play(env, seed, policy):
    """One episode; returns the per-step records and the last infos."""
    obs, infos = env.reset(seed=seed)
    steps = [(obs, None, None, None, infos, list(env.agents))]
    while env.agents:
        actions = {a: policy(infos[a]["action_mask"]) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps.append((obs, rewards, terms, truncs, infos, list(env.agents)))
    return steps


def test_names_and_unknown_name():
    assert SMAX_ENV_NAMES == ("smax_3m",) and "smax_3m" not in ENV_NAMES and len(ENV_NAMES) == 9
    with pytest.raises(ValueError, match=r"unknown environment 'smax_4m'.*simple_spread_v3.*smax_3m"):
        make_env("smax_4m")


def test_importing_the_package_does_not_import_jax():
    code = (
        "import sys, sb3_marlsec, sb3_marlsec.envs\n"
        "jax = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'jaxmarl'))\n"
        "assert not jax, jax\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_missing_extra_says_what_to_install(monkeypatch):
    for name in ("jax", "jax.numpy", "jaxmarl", "jaxmarl.environments.smax"):
        monkeypatch.setitem(sys.modules, name, None)  # import of a None entry raises ImportError
    for name in ("sb3_marlsec.envs.smax", "sb3_marlsec.envs.smax_vector"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    with pytest.raises(ImportError, match=r'pip install "sb3_marlsec\[smax\]"'):
        make_env("smax_3m")


def test_unknown_keyword_lists_valid_ones(smax):
    with pytest.raises(ValueError, match=r"\['bogus'\].*valid: .*'invalid_action'.*'max_steps'.*'seed'"):
        make_env("smax_3m", bogus=1)
    with pytest.raises(ValueError, match="attack_mode"):
        make_env("smax_3m", attack_mode="weakest")


def test_parallel_api(smax):
    # parallel_api_test samples action_space uniformly, masked actions included: the lenient mode.
    parallel_api_test(make_env("smax_3m", invalid_action="ignore"), num_cycles=120)


def test_spaces_observations_masks_and_state(smax):
    env = make_env("smax_3m", seed=0)
    assert env.possible_agents == AGENTS
    obs, infos = env.reset(seed=0)
    assert env.agents == AGENTS
    for agent in AGENTS:
        assert env.action_space(agent) == spaces.Discrete(8)
        assert isinstance(obs[agent], np.ndarray) and obs[agent].dtype == np.float32
        assert obs[agent].shape == (75,) and env.observation_space(agent).contains(obs[agent])
        mask = infos[agent]["action_mask"]
        assert isinstance(mask, np.ndarray) and mask.dtype == np.int8 and mask.shape == (8,)
        np.testing.assert_array_equal(mask, [1, 1, 1, 1, 1, 0, 0, 0])  # enemies start out of range
    state = env.state()
    assert state.dtype == np.float32 and state.shape == (72,) == env.state_space.shape
    for record in play(env, 0, focus_fire)[1:]:
        obs, rewards, _, _, infos, _ = record
        for agent in obs:
            assert obs[agent].dtype == np.float32 and env.observation_space(agent).contains(obs[agent])
            assert infos[agent]["action_mask"].dtype == np.int8
            assert type(rewards[agent]) is float


def test_same_seed_same_episode(smax):
    a, b = make_env("smax_3m"), make_env("smax_3m")
    for seed in (5, None):  # reset(seed=...) and the numpy stream reset() continues
        rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
        ep_a = play(a, seed, lambda m, rng=rng_a: int(random_valid(rng, m)))
        ep_b = play(b, seed, lambda m, rng=rng_b: int(random_valid(rng, m)))
        assert len(ep_a) == len(ep_b)
        for (obs_a, rew_a, *_), (obs_b, rew_b, *_) in zip(ep_a, ep_b, strict=True):
            assert rew_a == rew_b and obs_a.keys() == obs_b.keys()
            for agent in obs_a:
                np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
    first = {s: a.reset(seed=s)[0]["ally_0"] for s in (0, 1)}
    assert not np.array_equal(first[0], first[1])


@pytest.mark.parametrize(("seed", "won"), [(2, True), (0, False)])
def test_battle_won_and_dead_agents_leave(smax, seed, won):
    env = make_env("smax_3m")
    episode = play(env, seed, focus_fire)
    left_early = False
    for (_, _, _, _, _, before), (obs, _, terms, truncs, infos, after) in itertools.pairwise(episode):
        assert set(obs) == set(terms) == set(truncs) == set(infos) == set(before)
        assert after == [a for a in before if not (terms[a] or truncs[a])]
        left_early |= bool(after) and len(after) < len(before)
        if after:
            assert not any("battle_won" in info for info in infos.values())
    assert left_early, "no unit died before the end of the battle"
    _, rewards, terms, truncs, infos, agents = episode[-1]
    assert agents == [] and env.agents == []
    assert all(terms.values()) and not any(truncs.values())
    for info in infos.values():
        assert type(info["battle_won"]) is bool and info["battle_won"] is won
    assert (max(rewards.values()) >= 1.0) is won  # SMAX's win bonus
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_time_limit_truncates(smax):
    env = make_env("smax_3m", max_steps=3)
    episode = play(env, 0, lambda mask: 4)  # stop: the enemy needs longer to arrive
    assert len(episode) == 1 + 3
    _, _, terms, truncs, infos, agents = episode[-1]
    assert agents == [] and all(truncs.values()) and not any(terms.values())
    assert all(info["battle_won"] is False for info in infos.values())


def test_invalid_actions(smax):
    env = make_env("smax_3m", seed=0)
    stop = dict.fromkeys(AGENTS, 4)
    with pytest.raises(ValueError, match=r"'ally_1' played action 5.*valid actions: \[0, 1, 2, 3, 4\]"):
        env.step({**stop, "ally_1": 5})
    with pytest.raises(ValueError, match=r"missing \['ally_2'\]"):
        env.step({"ally_0": 4, "ally_1": 4})
    with pytest.raises(ValueError, match=r"unknown \['agent_0'\]"):
        env.step({**stop, "agent_0": 4})
    with pytest.raises(ValueError, match="outside Discrete"):
        env.step({**stop, "ally_0": 8})
    lenient, stopped = (make_env("smax_3m", seed=0, invalid_action="ignore") for _ in range(2))
    obs, *_ = lenient.step({**stop, "ally_1": 5})  # SMAX plays a forbidden shot as a stop ...
    obs_stop, *_ = stopped.step(stop)
    np.testing.assert_array_equal(lenient.state(), stopped.state())
    np.testing.assert_array_equal(obs["ally_1"], obs_stop["ally_1"])
    assert not np.array_equal(obs["ally_0"], obs_stop["ally_0"])  # ... that teammates see as its last action


def test_compiles_once(smax):
    env = make_env("smax_3m", max_steps=7)  # the limit is an argument, not a compile-time constant
    play(env, 0, focus_fire)
    k = smax.kernels()
    if hasattr(k.step, "_cache_size"):
        assert k.reset._cache_size() == 1 and k.step._cache_size() == 1


def test_render(smax):
    env = make_env("smax_3m", seed=0, render_mode="rgb_array")
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 2  # units drawn on the map
    with pytest.warns(UserWarning, match="without specifying any render mode"):  # as PettingZoo's MPE
        assert make_env("smax_3m", seed=0).render() is None


# -- batched ---------------------------------------------------------------------------------------------


def test_vector_shapes_and_reproducibility(smax):
    from sb3_marlsec.envs.smax_vector import SMAXVectorEnv

    runs = []
    for _ in range(2):
        venv, rng = SMAXVectorEnv(B, seed=0), np.random.default_rng(0)
        obs, infos = venv.reset(seed=4)
        assert obs.shape == (B, 3, 75) and obs.dtype == np.float32
        assert infos["action_mask"].shape == (B, 3, 8) and infos["action_mask"].dtype == np.int8
        assert infos["state"].shape == (B, 72) and infos["alive"].all()
        trace, saw_dead = [obs], False
        for _ in range(40):  # random battles end in ~12-18 steps: every battle auto-resets
            obs, rewards, terms, truncs, infos = venv.step(random_valid(rng, infos["action_mask"]))
            assert rewards.shape == terms.shape == truncs.shape == (B, 3) and rewards.dtype == np.float32
            assert infos["episode_done"].shape == infos["battle_won"].shape == (B,)
            done = infos["episode_done"]
            assert np.array_equal(done, (terms | truncs).all(axis=1))
            assert infos["alive"][done].all()  # the new episodes start with everyone alive
            assert np.array_equal(infos["final_observation"][~done], obs[~done])
            dead = ~infos["alive"]
            assert (infos["action_mask"][dead] == [0, 0, 0, 0, 1, 0, 0, 0]).all()  # a dead unit may only stop
            saw_dead |= bool(dead.any())
            trace.append(obs)
        assert saw_dead
        runs.append(np.stack(trace))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert venv.reset()[0].shape == (B, 3, 75)
    with pytest.raises(ValueError, match=r"battle 0, agent 'ally_0' played action 5"):
        venv.step(np.full((B, 3), 5))
    with pytest.raises(ValueError, match="shaped"):
        venv.step(np.zeros((B + 1, 3), dtype=int))


def test_vector_battle_equals_single_env(smax):
    from sb3_marlsec.envs.smax_vector import SMAXVectorEnv

    venv = SMAXVectorEnv(B)
    _, vinfos = venv.reset(seed=10)
    singles = [make_env("smax_3m") for _ in range(B)]
    firsts = [env.reset(seed=10 + b) for b, env in enumerate(singles)]
    rng = np.random.default_rng(0)
    for b, (_, infos) in enumerate(firsts):
        np.testing.assert_array_equal(vinfos["action_mask"][b], [infos[a]["action_mask"] for a in AGENTS])
    live = set(range(B))
    while live:
        actions = random_valid(rng, vinfos["action_mask"])
        _, vrewards, vterms, vtruncs, vinfos = venv.step(actions)
        for b in sorted(live):
            env = singles[b]
            obs, rewards, terms, truncs, infos = env.step(
                {a: actions[b, AGENTS.index(a)] for a in env.agents}
            )
            for agent in obs:
                i = AGENTS.index(agent)
                np.testing.assert_array_equal(vinfos["final_observation"][b, i], obs[agent])
                assert (vrewards[b, i], vterms[b, i], vtruncs[b, i]) == (
                    rewards[agent],
                    terms[agent],
                    truncs[agent],
                )
            assert vinfos["episode_done"][b] == (not env.agents)
            if not env.agents:
                assert vinfos["battle_won"][b] == next(iter(infos.values()))["battle_won"]
                live.discard(b)
