import io
import pickle
import zipfile

import numpy as np
import pytest
from conftest import ppo_team, td3_team
from stable_baselines3 import PPO, TD3
from stable_baselines3.common.env_util import make_vec_env

from sb3_marlsec.envs import make_env
from sb3_marlsec.envs.toy import MatchingEnv
from sb3_marlsec.teams import CallableTeam, RandomTeam, SB3Team, Team, as_team
from sb3_marlsec.teams.base import TEAM_KINDS
from sb3_marlsec.testing import check_team


def rollout_actions(env, team, seed=0, steps=10):
    obs, _ = env.reset(seed=seed)
    team.reset(seed=seed)
    out = []
    for _ in range(steps):
        actions = team.act(obs)
        out.append({a: np.asarray(v).copy() for a, v in actions.items()})
        obs, *_ = env.step(actions)
    return out


def assert_same_actions(first, second):
    for step_a, step_b in zip(first, second, strict=True):
        for agent in step_a:
            np.testing.assert_array_equal(step_a[agent], step_b[agent])


TEAM_BUILDERS = {
    "random": lambda env: RandomTeam.from_env(env, seed=1),
    "sb3-per-agent": lambda env: td3_team(env),
    "sb3-shared": lambda env: td3_team(env, shared=True),
}


@pytest.mark.parametrize("kind", list(TEAM_BUILDERS))
def test_check_team_and_save_load_round_trip(kind, tmp_path):
    env = make_env("simple_spread_v3")
    team = TEAM_BUILDERS[kind](env)
    check_team(env, team)
    path = team.save(tmp_path / "team.npz")
    loaded = Team.load(path)
    assert type(loaded) is type(team) and loaded.agents == team.agents
    assert loaded.action_spaces == team.action_spaces and loaded.observation_spaces == team.observation_spaces
    assert_same_actions(rollout_actions(env, team), rollout_actions(env, loaded))
    for key, value in team.parameters().items():
        np.testing.assert_array_equal(value, loaded.parameters()[key])


def test_discrete_sb3_team_probs_are_softmax(tmp_path):
    env = MatchingEnv(n_agents=3, n_actions=4)
    team = ppo_team(env)
    check_team(env, team)
    obs, _ = env.reset(seed=0)
    probs = team.action_probs(obs)
    for agent, p in probs.items():
        assert p.shape == (4,) and abs(p.sum() - 1) < 1e-6 and np.all(p > 0)  # a softmax, not one-hot
        assert team.act(obs)[agent] == int(np.argmax(p))
    loaded = Team.load(team.save(tmp_path / "t.npz"))
    for agent, p in loaded.action_probs(obs).items():
        np.testing.assert_allclose(p, probs[agent])


def test_shared_team_batches_agents_through_one_policy(spread_env):
    team = td3_team(spread_env, shared=True)
    assert len(team.policies) == 1 and set(team.agent_policy.values()) == {"policy_0"}
    obs, _ = spread_env.reset(seed=0)
    shared = team.act(obs)
    policy = team.policies["policy_0"]
    for agent in obs:
        np.testing.assert_allclose(
            shared[agent], policy.predict(obs[agent], deterministic=True)[0], atol=1e-6
        )


def test_team_from_sb3_model_is_a_frozen_copy():
    gym_env = make_vec_env("Pendulum-v1", n_envs=1)
    model = TD3("MlpPolicy", gym_env, learning_starts=10, policy_kwargs={"net_arch": [8]}, seed=0)
    env = MatchingEnv()  # spaces are only checked by G_m; here we only compare parameters
    team = SB3Team(model, agents=env.possible_agents)
    before = team.parameters()
    model.learn(60)  # the original keeps training ...
    after = team.parameters()
    for key in before:  # ... the team does not
        np.testing.assert_array_equal(before[key], after[key])
    assert all(not p.requires_grad for p in team.policies["policy_0"].parameters())


def test_ppo_model_team_round_trip(tmp_path):
    env = MatchingEnv()
    gym_env = make_vec_env("CartPole-v1", n_envs=1)
    model = PPO("MlpPolicy", gym_env, n_steps=16, batch_size=16, policy_kwargs={"net_arch": [8]}, seed=0)
    team = SB3Team({"agent_0": model, "agent_1": model})
    assert len(team.policies) == 1
    loaded = Team.load(team.save(tmp_path / "ppo.npz"))
    obs = {a: np.zeros(4, dtype=np.float32) for a in env.possible_agents}
    assert loaded.act(obs) == team.act(obs)
    assert env.possible_agents == loaded.agents


def test_callable_team_joint_and_per_agent():
    env = make_env("simple_spread_v3")
    spaces_ = {a: env.action_space(a) for a in env.possible_agents}
    still = np.array([1, 0, 0, 0, 0], dtype=np.float32)
    per_agent = CallableTeam(dict.fromkeys(env.possible_agents, lambda o: still), action_spaces=spaces_)
    joint = CallableTeam(lambda obs: dict.fromkeys(obs, still), action_spaces=spaces_)
    check_team(env, per_agent)
    check_team(env, joint)
    obs, _ = env.reset(seed=0)
    for agent, p in per_agent.action_probs(obs).items():
        np.testing.assert_array_equal(p, [1, 0, 0, 0, 0])
        assert agent in joint.act(obs)
    with pytest.raises(TypeError, match=r"cannot be saved without pickling"):
        joint.save("never.npz")
    with pytest.raises(ValueError, match=r"no callable for agent\(s\) \['agent_2'\]"):
        CallableTeam({"agent_0": lambda o: still, "agent_1": lambda o: still}, action_spaces=spaces_)


def test_as_team_normalises_at_the_door(tmp_path, spread_env):
    random_team = RandomTeam.from_env(spread_env, seed=0)
    assert as_team(random_team) is random_team
    path = random_team.save(tmp_path / "r.npz")
    assert isinstance(as_team(str(path)), RandomTeam) and isinstance(as_team(path), RandomTeam)
    assert isinstance(as_team(lambda obs: {}, spread_env), CallableTeam)
    policy = td3_team(spread_env).policies["policy_0"]
    assert isinstance(as_team(policy, spread_env), SB3Team)
    with pytest.raises(TypeError, match="cannot make a team from int"):
        as_team(3, spread_env)
    with pytest.raises(ValueError, match="needs the env"):
        as_team(lambda obs: {})


def test_a_training_checkpoint_is_a_team(tmp_path, spread_env):
    """The public API: adapters turn MADDPG checkpoints into a Team (``as_team``, the registered env's
    ``team=``); the team records its file and sha256, so an attack made against it loads without ``team=``
    while that file is unchanged, and is refused by name once it has changed or gone."""
    import torch as th

    from sb3_marlsec.attacks import load_attack, make_attack
    from sb3_marlsec.marl import MADDPG

    def trainer(seed):
        return MADDPG(
            "simple_spread_v3",
            seed=seed,
            n_envs=2,
            batch_size=32,
            learning_starts=100,
            train_freq=50,
            net_arch=[16],
            buffer_size=2000,
        ).learn(300)

    algo, checkpoint = trainer(0), tmp_path / "checkpoint.pt"
    algo.save(checkpoint)
    team = as_team(checkpoint, spread_env)
    with pytest.raises(ValueError, match=r"checkpoint.pt' is a torch file .* as_team\(path\) reads"):
        Team.load(checkpoint)
    obs, _ = spread_env.reset(seed=3)
    want = algo.team.act(obs)
    assert all(np.array_equal(a, want[k]) for k, a in team.act(obs).items())
    assert team.source == str(checkpoint.resolve()) and len(team.source_sha256) == 64
    attack = make_attack("random", team=team, env_name="simple_spread_v3", compromised="agent_0", rate=0.5)
    attack.save(tmp_path / "attack.npz")
    assert load_attack(tmp_path / "attack.npz").team.source == str(checkpoint.resolve())
    trainer(1).save(checkpoint)  # train-team rewrites its checkpoint as it trains
    with pytest.raises(ValueError, match=r"was made against .*checkpoint.pt', which has changed since"):
        load_attack(tmp_path / "attack.npz")
    checkpoint.unlink()
    with pytest.raises(ValueError, match=r"checkpoint.pt', which is missing; pass team="):
        load_attack(tmp_path / "attack.npz")
    assert load_attack(tmp_path / "attack.npz", team=team).rate == 0.5  # an explicit team still works
    # loaded against other victims and saved again, the attack names those victims (not the first team)
    second = tmp_path / "second.pt"
    trainer(2).save(second)
    moved = load_attack(tmp_path / "attack.npz", team=second)
    assert moved.team_ref == str(second.resolve()) and moved.team_sha256 == moved.team.source_sha256
    moved.save(tmp_path / "moved.npz")
    again = load_attack(tmp_path / "moved.npz")
    assert again.team.source == str(second.resolve())
    obs, _ = spread_env.reset(seed=3)
    want = as_team(second, spread_env).act(obs)
    assert all(np.array_equal(a, want[k]) for k, a in again.team.act(obs).items())
    trainer(3).save(second)
    with pytest.raises(ValueError, match=r"second.pt', which has changed since"):
        load_attack(tmp_path / "moved.npz")

    other = tmp_path / "other.pt"
    th.save({"weights": th.zeros(2)}, other)
    with pytest.raises(
        ValueError, match=r"other.pt' is a torch file but not a training checkpoint .*valid: \["
    ):
        as_team(other)
    broken = tmp_path / "broken.pt"
    with zipfile.ZipFile(broken, "w") as archive:
        archive.writestr("x/data.pkl", b"not a pickle")
    with pytest.raises(ValueError, match="broken.pt' is not a readable torch checkpoint"):
        as_team(broken)


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        Team.load(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        Team.load(junk)
    env = make_env("simple_spread_v3")
    sb3_file = td3_team(env).save(tmp_path / "sb3.npz")
    with pytest.raises(ValueError, match="holds a SB3Team, not a RandomTeam"):
        RandomTeam.load(sb3_file)


def test_loading_never_unpickles(tmp_path, monkeypatch, spread_env):
    path = td3_team(spread_env).save(tmp_path / "team.npz")

    def refuse(*args, **kwargs):
        raise AssertionError("unpickling attempted")

    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "Unpickler", refuse)
    assert Team.load(path).agents == spread_env.possible_agents


def test_pickled_payload_is_refused(tmp_path):
    buffer = io.BytesIO()
    np.savez(
        buffer,
        __meta__=np.frombuffer(b'{"format": "sb3_marlsec"}', dtype=np.uint8),
        evil=np.array([object()], dtype=object),
    )
    path = tmp_path / "evil.npz"
    path.write_bytes(buffer.getvalue())
    with pytest.raises(ValueError, match="evil.npz"):
        Team.load(path)


def test_random_team_reseeds(spread_env):
    team = RandomTeam.from_env(spread_env)
    assert_same_actions(rollout_actions(spread_env, team, seed=5), rollout_actions(spread_env, team, seed=5))


def test_fast_act_matches_sb3_predict():
    from conftest import _schedule
    from stable_baselines3.common.policies import ActorCriticPolicy

    env = make_env("simple_spread_v3")
    policy = ActorCriticPolicy(
        env.observation_space("agent_0"), env.action_space("agent_0"), _schedule, net_arch=[8]
    )
    team = SB3Team(policy, agents=env.possible_agents)
    obs, _ = env.reset(seed=0)
    frozen = team.policies["policy_0"]
    for agent, action in team.act(obs).items():
        expected = frozen.predict(obs[agent], deterministic=True)[0]
        np.testing.assert_allclose(action, expected, atol=1e-6)  # batched matmul: last-bit differences
        assert env.action_space(agent).contains(action)


def test_a_subclass_does_not_take_over_its_parents_saved_kind(tmp_path):
    """Loading a saved ``random`` team gives a ``RandomTeam`` even after someone subclassed it."""

    class Subclassed(RandomTeam):
        pass

    path = RandomTeam.from_env(make_env("simple_spread_v3"), seed=0).save(tmp_path / "team.npz")
    assert type(Team.load(path)) is RandomTeam and TEAM_KINDS["random"] is RandomTeam


def test_action_masks_reads_only_the_masks_infos_give():
    from sb3_marlsec.teams.base import action_masks, mask_kwargs

    assert action_masks(None) is None and action_masks({"a": {}, "b": {}}) is None  # MPE: empty infos
    masks = action_masks({"a": {"action_mask": None}, "b": {"action_mask": [1, 0]}, "c": {"cost": 1.0}})
    assert list(masks) == ["b"] and masks["b"].tolist() == [1, 0]  # a None mask is no mask
    assert mask_kwargs({"a": {"action_mask": None}}) == {}


@pytest.mark.parametrize(
    "key, ref",
    [
        ("class", "stable_baselines3.common.policies:BasePolicy.__init_subclass__"),  # an attribute walk
        ("class", "pathlib:Path"),  # a class of the wrong kind
        ("activation_fn", "pathlib:Path.touch"),  # was: any attribute of an allowed module, then called
        ("activation_fn", "torch.nn:functional.relu"),
        ("optimizer_class", "torch.optim:Optimizer.zero_grad"),
        ("features_extractor_class", "stable_baselines3.common.torch_layers:create_mlp"),
    ],
)
def test_a_saved_policy_names_only_allowed_classes(tmp_path, spread_env, key, ref):
    """A crafted team file cannot make loading call a function it names: class names resolve only from an
    allow-list of classes of the expected kind, by exact name."""
    from sb3_marlsec.serialization import load_artifact, save_artifact

    path = td3_team(spread_env, shared=True).save(tmp_path / "team.npz")
    meta, arrays = load_artifact(path)
    spec = meta["config"]["policies"]["policy_0"]
    (spec if key == "class" else spec["kwargs"])[key] = ref
    save_artifact(
        tmp_path / "crafted.npz",
        {k: v for k, v in meta.items() if k not in ("format", "format_version")},
        arrays,
    )
    kind = "policy" if key == "class" else key
    with pytest.raises(ValueError, match=rf"{ref!r} is not an allowed {kind} class"):
        Team.load(tmp_path / "crafted.npz")
    assert not (tmp_path / "touched").exists()
