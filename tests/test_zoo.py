import pickle
import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from sb3_marlsec import zoo
from sb3_marlsec.envs import make_env
from sb3_marlsec.teams import RandomTeam, Team
from sb3_marlsec.testing import check_team


@pytest.fixture
def zoo_copy(tmp_path, monkeypatch):
    root = tmp_path / "zoo"
    shutil.copytree(zoo.zoo_root(), root)
    monkeypatch.setenv(zoo.ZOO_ENV_VAR, str(root))
    return root


def test_list_has_the_embedded_default():
    entries = {e.id: e for e in zoo.list()}
    entry = entries["random/simple_spread_v3"]
    assert entry.kind == "team" and entry.env == "simple_spread_v3" and entry.card_path.is_file()


def test_every_entry_verifies_and_is_small():
    for entry in zoo.list():
        assert zoo.verified_path(entry).stat().st_size < 1 << 20


def test_load_team_is_frozen_and_fits(monkeypatch):
    monkeypatch.setattr(pickle, "loads", lambda *a, **k: pytest.fail("unpickled"))
    monkeypatch.setattr(pickle, "Unpickler", lambda *a, **k: pytest.fail("unpickled"))
    team = zoo.load_team("random", "simple_spread_v3")
    check_team(make_env("simple_spread_v3"), team)


def test_hash_mismatch_names_entry_and_file(zoo_copy):
    target = zoo_copy / "random" / "simple_spread_v3" / "team.npz"
    data = bytearray(target.read_bytes())
    data[-1] ^= 0xFF
    target.write_bytes(bytes(data))
    with pytest.raises(zoo.ZooError, match=r"'random/simple_spread_v3'.*team.npz.*sha256"):
        zoo.load_team("random", "simple_spread_v3")


def test_missing_file_names_entry_and_file(zoo_copy):
    (zoo_copy / "random" / "simple_adversary_v3" / "team.npz").unlink()
    with pytest.raises(zoo.ZooError, match=r"'random/simple_adversary_v3'.*team.npz.*missing"):
        zoo.load_team("random", "simple_adversary_v3")


def test_unknown_entries_list_the_known():
    with pytest.raises(zoo.ZooError, match=r"unknown zoo team 'maddpg/simple_tag_v3'; known: \[.*random/"):
        zoo.load_team("maddpg", "simple_tag_v3")
    with pytest.raises(zoo.ZooError, match=r"unknown zoo attack 'timed-white/simple_tag_v3'; known: \[.*"):
        zoo.load_attack("timed", "simple_tag_v3", box="white")
    with pytest.raises(zoo.ZooError, match=r"unknown zoo attack 'zero_sum-white-learned/simple_tag_v3'"):
        zoo.load_attack("zero_sum", "simple_tag_v3", timing="learned")
    with pytest.raises(ValueError, match=r"unknown zoo attacker timing 'prefix'; valid: \[None, 'learned'\]"):
        zoo.load_attack("zero_sum", "simple_spread_v3", timing="prefix")


def test_add_entry_round_trip(zoo_copy):
    env = make_env("simple_tag_v3")
    folder = zoo_copy / "random" / "simple_tag_v3"
    team_file = RandomTeam.from_env(env, seed=0).save(folder / "team.npz")
    (folder / "README.md").write_text("# card\n")
    entry = zoo.add_entry(
        kind="team", algo="random", env="simple_tag_v3", file=team_file, card=folder / "README.md"
    )
    assert entry in zoo.list()
    assert isinstance(zoo.load_team("random", "simple_tag_v3"), RandomTeam)
    with pytest.raises(ValueError, match="outside the zoo folder"):
        zoo.add_entry(kind="team", algo="x", env="y", file=__file__, card=folder / "README.md")
    with pytest.raises(ValueError, match=r"unknown zoo entry kind 'victim'"):
        zoo.add_entry(kind="victim", algo="x", env="y", file=team_file, card=folder / "README.md")


def test_missing_manifest(tmp_path, monkeypatch):
    monkeypatch.setenv(zoo.ZOO_ENV_VAR, str(tmp_path))
    with pytest.raises(zoo.ZooError, match="no zoo manifest"):
        zoo.list()


def test_zoo_team_round_trips_through_team_load():
    entry = zoo.get_entry("random/simple_spread_v3", kind="team")
    team = Team.load(zoo.verified_path(entry))
    obs, _ = make_env("simple_spread_v3").reset(seed=0)
    assert set(team.act(obs)) == set(obs)
    assert np.isclose(sum(team.action_probs(obs)["agent_0"]), 1.0)


@pytest.mark.parametrize(
    "entry_id", ["maddpg/simple_spread_v3", "maddpg/simple_adversary_v3", "qmix/smax_3m"]
)
def test_loading_a_team_leaves_torchs_global_random_stream_alone(entry_id):
    # the networks built to receive the saved weights must not draw from the caller's generator
    th = pytest.importorskip("torch")
    th.manual_seed(123)
    expected = th.rand(4)
    th.manual_seed(123)
    team = zoo.load_team_id(entry_id)
    assert th.equal(th.rand(4), expected)
    assert team.source == f"zoo:{entry_id}"


def test_an_attack_on_a_loaded_zoo_team_remembers_its_id(tmp_path):
    """The public API's ``attack.save(p); type(attack).load(p)`` for an attack made against
    ``zoo.load_team(...)``, without ``team=`` again: the loaded team's ``source`` is the reference saved."""
    from sb3_marlsec.attacks import make_attack

    team = zoo.load_team("random", "simple_spread_v3")
    assert team.source == "zoo:random/simple_spread_v3"
    attack = make_attack("random", team=team, env_name="simple_spread_v3", compromised="agent_0", rate=0.5)
    attack.save(tmp_path / "a.npz")
    back = type(attack).load(tmp_path / "a.npz")
    obs, _ = make_env("simple_spread_v3").reset(seed=0)
    assert back.rate == 0.5 and set(back.team.act(obs)) == set(obs)


@pytest.mark.parametrize("env", ["simple_spread_v3", "simple_adversary_v3"])
def test_zoo_attackers_load_frozen_and_act(env):
    team = zoo.load_team("maddpg", env)
    before = team.parameters()
    obs, _ = make_env(env).reset(seed=0)
    for name in ("random", "timed", "counterfactual", "zero_sum"):
        if f"{name}-white/{env}" not in {e.id for e in zoo.list()}:
            continue
        attack = zoo.load_attack(name, env, box="white")
        assert attack.name == name and attack.compromised == "agent_0"
        attack.rate = 1.0
        action, attacked = attack.act(obs)
        assert attacked and attack.action_space.contains(np.asarray(action, dtype=np.float32))
    for box in ("white", "black"):  # the learned-timing variants: they choose their steps within the budget
        if zoo.attack_id("zero_sum", env, box, "learned") not in {e.id for e in zoo.list()}:
            continue
        attack = zoo.load_attack("zero_sum", env, box=box, timing="learned")
        assert attack.timing.name == "learned" and attack.rate == 0.25
        episode = make_env(env)
        obs, _ = episode.reset(seed=0)
        attack.reset(seed=0)
        hits = 0
        while episode.agents:
            actions = team.act(obs)
            actions["agent_0"], attacked = attack.act(obs, actions)
            hits += attacked
            obs, *_ = episode.step(actions)
        assert hits <= attack.timing.budget == 6
    after = zoo.load_team("maddpg", env).parameters()
    assert all(np.array_equal(before[k], after[k]) for k in before)


def _add_many(root: str, worker: int, n: int) -> None:
    folder = Path(root) / "random" / "simple_tag_v3"
    for i in range(n):
        zoo.add_entry(
            kind="team",
            algo=f"w{worker}i{i}",
            env="simple_tag_v3",
            file=folder / "team.npz",
            card=folder / "README.md",
            root=root,
        )


def test_parallel_additions_never_drop_an_entry(zoo_copy):
    folder = zoo_copy / "random" / "simple_tag_v3"
    RandomTeam.from_env(make_env("simple_tag_v3"), seed=0).save(folder / "team.npz")
    (folder / "README.md").write_text("# card\n")
    before = len(zoo.list())
    # threads, not forks (JAX may be loaded): each add_entry opens the lock file anew, and flock locks of
    # separate open() calls exclude each other within one process too
    with ThreadPoolExecutor(max_workers=4) as pool:
        list(pool.map(lambda w: _add_many(str(zoo_copy), w, 15), range(4)))
    assert len(zoo.list()) == before + 60  # every read-modify-write of the manifest kept the others' entries


def test_verify_reports_every_bad_entry(zoo_copy, capsys):
    from sb3_marlsec.cli import main

    for rel in ("random/simple_spread_v3/team.npz", "random/simple_adversary_v3/team.npz"):
        with open(zoo_copy / rel, "ab") as handle:
            handle.write(b"x")
    assert main(["zoo", "verify"]) == 2
    err = capsys.readouterr().err
    assert "'random/simple_spread_v3'" in err and "'random/simple_adversary_v3'" in err
    assert f"2 of {len(zoo.list())} zoo entries failed verification" in err


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('{"entries": [{"id": "a", "extra": 1}]}', "unexpected keyword argument"),
        ('{"entries": [', "JSONDecodeError"),
        ("[1, 2]", "entries"),
    ],
)
def test_unreadable_manifest_names_the_file(zoo_copy, text, needle):
    (zoo_copy / "manifest.json").write_text(text)
    with pytest.raises(zoo.ZooError, match=rf"zoo manifest '.*manifest.json' is not readable .*{needle}"):
        zoo.list()


def test_a_loaded_learned_attacker_exposes_its_sb3_policy():
    """``attack.policy`` is the attacker's SB3 policy: ``predict`` on ``m``'s observation gives the ``G_m``
    action that ``attack.act`` plays (mapped onto ``m``'s action space by ``attack.gm.to_env_action``)."""
    attack = zoo.load_attack("zero_sum", "simple_spread_v3", box="white")
    obs, _ = make_env("simple_spread_v3").reset(seed=4_000_000_000)
    action, _state = attack.policy.predict(obs[attack.compromised], deterministic=True)
    assert attack.gm.action_space.contains(action)
    attack.rate = 1.0
    attack.reset(seed=0)
    played, attacked = attack.act(obs)
    assert attacked and np.allclose(played, attack.gm.to_env_action(action))


def test_default_team_is_the_best_the_zoo_has_or_a_clear_error():
    assert zoo.default_team("simple_spread_v3") == "zoo:maddpg/simple_spread_v3"
    assert zoo.default_team("smax_3m") == "zoo:qmix/smax_3m"
    with pytest.raises(zoo.ZooError, match=r"the zoo has no team for 'simple_tag_v3' \(it has teams for \["):
        zoo.default_team("simple_tag_v3")


@pytest.mark.parametrize(
    "field, value", [("file", "../team.npz"), ("card", "/etc/hostname"), ("file", "a/../../x")]
)
def test_manifest_entries_outside_the_zoo_folder_are_refused(zoo_copy, field, value):
    import json

    manifest = zoo_copy / "manifest.json"
    data = json.loads(manifest.read_text())
    entry = next(e for e in data["entries"] if e["id"] == "random/simple_spread_v3")
    shutil.copy(zoo_copy / entry["file"], zoo_copy.parent / "team.npz")  # a file that exists out there
    entry[field] = value
    manifest.write_text(json.dumps(data))
    with pytest.raises(
        zoo.ZooError, match=rf"'random/simple_spread_v3': its {field} .* outside the zoo folder"
    ):
        if field == "file":
            zoo.load_team("random", "simple_spread_v3")
        else:
            _ = zoo.get_entry("random/simple_spread_v3").card_path


def test_verify_also_loads_every_entry(zoo_copy, capsys):
    """A crafted file whose manifest sha256 was updated to match passes the hash check; verify still
    fails it, because it loads every entry."""
    import json

    from conftest import td3_team

    from sb3_marlsec.cli import main
    from sb3_marlsec.serialization import load_artifact, save_artifact, sha256_file

    rel = "random/simple_spread_v3/team.npz"
    meta, arrays = load_artifact(td3_team(make_env("simple_spread_v3"), shared=True).save(zoo_copy / "t.npz"))
    meta["config"]["policies"]["policy_0"]["kwargs"]["activation_fn"] = "pathlib:Path.touch"
    save_artifact(
        zoo_copy / rel, {k: v for k, v in meta.items() if k not in ("format", "format_version")}, arrays
    )
    manifest = zoo_copy / "manifest.json"
    data = json.loads(manifest.read_text())
    next(e for e in data["entries"] if e["file"] == rel)["sha256"] = sha256_file(zoo_copy / rel)
    manifest.write_text(json.dumps(data))
    assert main(["zoo", "verify"]) == 2
    err = capsys.readouterr().err
    assert (
        "zoo entry 'random/simple_spread_v3': 'pathlib:Path.touch' is not an allowed activation_fn class"
        in err
    )


def test_random_bytes_are_not_an_artefact_and_no_advice_to_unpickle(tmp_path):
    path = tmp_path / "random.npz"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ValueError, match=r"is not an sb3_marlsec artefact") as info:
        Team.load(path)
    assert "pickle" not in str(info.value) and "trust" not in str(info.value)
