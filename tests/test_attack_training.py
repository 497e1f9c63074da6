"""``marlsec train`` (attack_training), ``evaluate --from``, ``report`` and ``enjoy``: tiny real runs."""

import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
import yaml

from sb3_marlsec import zoo
from sb3_marlsec.attacks import LearnedAttack, ReplacingAttack, load_attack
from sb3_marlsec.cli import main
from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import evaluate_attack
from sb3_marlsec.report import markdown_table
from sb3_marlsec.resolve import resolve_attack
from sb3_marlsec.runs import attack as attack_training
from sb3_marlsec.runs.attack import train_attack

ENV = "simple_spread_v3"
TEAM = "zoo:maddpg/simple_spread_v3"
TINY = {
    "learning_starts": 50,
    "batch_size": 32,
    "buffer_size": 2000,
    "policy_kwargs": {"net_arch": [16]},
    "eval_freq": 100,
    "eval_episodes": 2,
    "checkpoint_freq": 100,
}
#: a tiny PPO attacker with the learned timing (``timing="learned"``)
TINY_GATED = {
    "timing": "learned",
    "n_steps": 64,
    "batch_size": 32,
    "n_epochs": 1,
    "policy_kwargs": {"net_arch": [16]},
    "eval_freq": 64,
    "eval_episodes": 2,
    "checkpoint_freq": 64,
}
TINY_TIMED = {"calibration_episodes": 4, "table_episodes": 1, "anchor_episodes": 2, "eval_episodes": 2}


def params(team):
    return team.parameters()


def test_train_writes_a_loadable_attacker_and_keeps_the_team_frozen(tmp_path):
    out = tmp_path / "run"
    result = train_attack("zero_sum", ENV, team=TEAM, timesteps=250, out=out, overrides=TINY)
    before = params(zoo.load_team("maddpg", ENV))
    assert result.num_timesteps == 250
    for name in ("config.yml", "attack.npz", "best_attack.npz", "best.json", "learner.pt"):
        assert (out / name).is_file(), name
    assert (out / "replay_buffer.npz").is_file() and any((out / "tb").iterdir())
    config = yaml.safe_load((out / "config.yml").read_text())
    assert (
        config["team"] == TEAM and config["compromised"] == "agent_0" and config["run"]["n_timesteps"] == 250
    )
    assert config["hyperparams"]["batch_size"] == 32 and "eval_freq" not in config["hyperparams"]
    records = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    assert [r["timesteps"] for r in records] == [100, 200, 250]
    best = json.loads((out / "best.json").read_text())
    assert best["team_reward"] == min(r["team_reward"] for r in records)
    attack = load_attack(out / "attack.npz")
    assert isinstance(attack, LearnedAttack) and attack.num_timesteps == 250
    obs, _ = make_env(ENV).reset(seed=3)
    action, attacked = attack.act(obs)
    assert attacked and np.all((action >= 0) & (action <= 1))
    after = params(result.attack.team)
    assert before and before.keys() == after.keys()
    assert all(np.array_equal(before[k], after[k]) for k in before)


def test_resume_continues_without_losing_progress(tmp_path):
    out = tmp_path / "run"
    train_attack("zero_sum", ENV, team=TEAM, timesteps=150, out=out, overrides=TINY, tensorboard=False)
    with pytest.raises(ValueError, match="already holds an attacker"):
        train_attack("zero_sum", ENV, team=TEAM, timesteps=300, out=out, overrides=TINY)
    # a resumed run trains what it was started with: other hyperparameters or another attack are refused
    with pytest.raises(ValueError, match=r"--resume cannot change 'gamma' \(saved 0.95, given 0.5\)"):
        train_attack("zero_sum", ENV, timesteps=300, out=out, resume=True, overrides={"gamma": 0.5})
    with pytest.raises(ValueError, match="was trained with rate 1.0, not 0.5: resume it without --rate"):
        train_attack("zero_sum", ENV, timesteps=300, out=out, resume=True, rate=0.5)
    with pytest.raises(ValueError, match="was trained with algo 'DDPG', not 'PPO'"):
        train_attack("zero_sum", ENV, timesteps=300, out=out, resume=True, algo="PPO")
    with pytest.raises(ValueError, match="--resume: 'bogus' is not a hyperparameter of this run; its"):
        train_attack("zero_sum", ENV, timesteps=300, out=out, resume=True, overrides={"bogus": 1})
    with pytest.raises(ValueError, match="is a zero_sum run on simple_spread_v3, not counterfactual on"):
        train_attack("counterfactual", ENV, timesteps=300, out=out, resume=True)
    assert load_attack(out / "attack.npz").num_timesteps == 150  # nothing was touched
    # repeating the saved values is fine (the run keys may change)
    result = train_attack(
        "zero_sum", ENV, timesteps=300, out=out, resume=True, tensorboard=False, overrides=TINY
    )
    assert result.num_timesteps == 300 and result.attack.learner.replay_buffer.size() >= 300
    assert load_attack(out / "attack.npz").num_timesteps == 300
    steps = [json.loads(line)["timesteps"] for line in (out / "evaluations.jsonl").read_text().splitlines()]
    assert steps == [100, 150, 200, 300]
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        train_attack("zero_sum", ENV, out=tmp_path / "none", resume=True)


def test_interrupted_run_is_checkpointed_and_resumes(tmp_path, monkeypatch):
    out = tmp_path / "run"
    original = attack_training._RunCallback._on_step

    def interrupt(self):
        if self.model.num_timesteps >= 120:
            raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(attack_training._RunCallback, "_on_step", interrupt)
    with pytest.raises(KeyboardInterrupt):
        train_attack("zero_sum", ENV, team=TEAM, timesteps=400, out=out, overrides=TINY, tensorboard=False)
    assert load_attack(out / "attack.npz").num_timesteps == 120
    monkeypatch.setattr(attack_training._RunCallback, "_on_step", original)
    result = train_attack("zero_sum", ENV, out=out, resume=True, tensorboard=False)
    assert result.num_timesteps == 400


def test_a_signal_stops_at_the_next_step_with_consistent_files(tmp_path, monkeypatch, capsys):
    # SIGTERM mid-run: the run stops at the next learner step, after that step's own evaluation and
    # checkpoint; the files agree on the step count and a resumed run loses no evaluation
    out = tmp_path / "run"
    original = attack_training._RunCallback._on_step

    def signal_at_130(self):
        if self.model.num_timesteps == 130:
            os.kill(os.getpid(), signal.SIGTERM)
        return original(self)

    monkeypatch.setattr(attack_training._RunCallback, "_on_step", signal_at_130)
    with pytest.raises(KeyboardInterrupt, match="stopped at 130 steps"):
        train_attack("zero_sum", ENV, team=TEAM, timesteps=300, out=out, overrides=TINY, tensorboard=False)
    saved = load_attack(out / "attack.npz")
    assert saved.num_timesteps == 130 and json.loads((out / "best.json").read_text())["timesteps"] == 100
    assert load_attack(out / "best_attack.npz").num_timesteps == 100  # the evaluation at 100 wrote it
    monkeypatch.setattr(attack_training._RunCallback, "_on_step", original)
    (out / "replay_buffer.npz").unlink()  # as a kill between the checkpoint's files could leave it
    capsys.readouterr()
    result = train_attack("zero_sum", ENV, out=out, resume=True, tensorboard=False)
    assert "holds 0 transitions where the checkpoint (130 steps) had 130" in capsys.readouterr().err
    assert result.num_timesteps == 300
    steps = [json.loads(line)["timesteps"] for line in (out / "evaluations.jsonl").read_text().splitlines()]
    assert steps == [100, 200, 300]
    again = train_attack("zero_sum", ENV, out=out, resume=True, tensorboard=False)  # finished: no new record
    assert again.num_timesteps == 300 and len((out / "evaluations.jsonl").read_text().splitlines()) == 3


def test_timed_run_calibrates_and_stores_the_threshold(tmp_path):
    out = tmp_path / "timed"
    result = train_attack("timed", ENV, team=TEAM, rate=0.5, out=out, overrides=TINY_TIMED)
    attack = load_attack(out / "attack.npz")
    assert isinstance(attack, ReplacingAttack) and attack.name == "timed"
    assert attack.timing.beta == pytest.approx(result.attack.timing.beta)
    assert np.array_equal(attack.timing.rate_table, result.attack.timing.rate_table)
    anchors = attack.timing.anchors
    assert anchors is not None and sorted(anchors[0]) == [0.25, 0.5, 0.75]
    attack.rate = 0.25
    assert attack.timing.beta == anchors[1][list(anchors[0]).index(0.25)]
    with pytest.raises(ValueError, match=r"no hyperparameters \['learning_rate'\]"):
        train_attack("timed", ENV, team=TEAM, out=tmp_path / "t2", overrides={"learning_rate": 1.0})
    with pytest.raises(ValueError, match="unknown attack 'nope'"):
        train_attack("nope", ENV)


@pytest.fixture
def attack_zoo(tmp_path, monkeypatch):
    """A zoo copy holding all four (tiny) attackers for simple_spread_v3."""
    root = tmp_path / "zoo"
    shutil.copytree(zoo.zoo_root(), root)
    monkeypatch.setenv("MARLSEC_ZOO", str(root))
    for name in ("random", "timed", "counterfactual", "zero_sum"):
        run = tmp_path / "runs" / name
        overrides = TINY if name in ("counterfactual", "zero_sum") else TINY_TIMED
        train_attack(name, ENV, team=TEAM, timesteps=120, out=run, overrides=overrides, tensorboard=False)
        folder = root / "attacks" / f"{name}-white" / ENV
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(run / "attack.npz", folder / "attack.npz")
        (folder / "README.md").write_text("tiny test attacker\n")
        zoo.add_entry(
            kind="attack",
            algo=name,
            env=ENV,
            box="white",
            file=folder / "attack.npz",
            card=folder / "README.md",
        )
    return tmp_path


def test_report_sweeps_the_zoo_and_writes_table_and_plot(attack_zoo, capsys):
    out = attack_zoo / "report"
    code = main(
        ["report", "--envs", ENV, "--box", "white", "--episodes", "2", "--rates", "0,1", "--out", str(out)]
    )
    text, err = capsys.readouterr()
    assert code == 0, err
    assert (out / "attack_rates.png").stat().st_size > 1000 and (out / "results.json").is_file()
    md = (out / "report.md").read_text()
    for name in ("random", "timed", "counterfactual", "zero_sum"):
        assert f"| {name} |" in md
    assert "| attack | 0% | 100% |" in md and "the paper 0.489" in md
    # re-render from the saved results without measuring again
    code = main(["report", "--results", str(out / "results.json"), "--out", str(attack_zoo / "again")])
    assert code == 0 and (attack_zoo / "again" / "report.md").read_text() == md


def test_evaluate_from_a_run_folder_and_enjoy_gif(attack_zoo, capsys):
    run = attack_zoo / "runs" / "zero_sum"
    code = main(
        [
            "evaluate",
            "--env",
            ENV,
            "--attack",
            "zero_sum",
            "--from",
            str(run),
            "--episodes",
            "2",
            "--rates",
            "0,1",
        ]
    )
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "zero_sum" in out
    # a saved attack of another box or env, or a surrogate beside it, is refused by name (not ignored)
    base = ["evaluate", "--attack", "zero_sum", "--from", str(run), "--episodes", "2", "--rates", "1"]
    for extra, message in (
        (["--env", ENV, "--box", "black"], "holds a white-box attack, not black-box"),
        (
            ["--env", "simple_adversary_v3"],
            "holds an attack on 'simple_spread_v3', not on 'simple_adversary_v3'",
        ),
        (["--env", ENV, "--surrogate", "s.npz"], "carries the surrogate it was made with"),
    ):
        assert main([*base, *extra]) == 2
        assert message in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"attack rate must be in \[0, 1\], got 1.5"):
        evaluate_attack(
            ENV,
            load_attack(run / "best_attack.npz").team,
            load_attack(run / "best_attack.npz"),
            rates=[0.5, 1.5],
            n_episodes=10**9,
        )  # refused before any episode is played
    gif = attack_zoo / "ep.gif"
    code = main(
        ["enjoy", "--env", ENV, "--attack", "timed", "--rate", "0.5", "--gif", str(gif), "--seed", "7"]
    )
    out, err = capsys.readouterr()
    assert code == 0, err
    from PIL import Image

    with Image.open(gif) as image:
        assert image.n_frames == 25
    assert "ATTACK" in out and "attacked" in out


def test_markdown_table_marks_goals():
    row = {
        "rate": 1.0,
        "realised_rate": {"mean": 1.0, "half_width": 0.0, "n": 2},
        "team_reward": {"mean": -50.0, "half_width": 1.0, "n": 2},
        "metrics": {"occupied_landmarks": {"mean": 0.3, "half_width": 0.1, "n": 2}},
        "drop": 0.5,
    }
    results = {"env": ENV, "episodes": 2, "seed": 0, "attacks": {"x": {"box": "white", "rows": [row]}}}
    text = markdown_table(results)
    assert "0.300 ± 0.100" in text and "(+50.0%)" in text and "goal <= 0.489 met" in text


def test_markdown_table_skips_cells_outside_the_rate_tolerance():
    """A row whose realised rate is more than 0.05 from its nominal one is marked and never the strongest."""

    def row(realised, value):
        return {
            "rate": 1.0,
            "realised_rate": {"mean": realised, "half_width": 0.0, "n": 2},
            "team_reward": {"mean": -50.0, "half_width": 1.0, "n": 2},
            "metrics": {"occupied_landmarks": {"mean": value, "half_width": 0.1, "n": 2}},
            "drop": 0.5,
        }

    attacks = {
        "x": {"box": "white", "rows": [row(0.43, 0.1)]},
        "y": {"box": "white", "rows": [row(0.96, 0.6)]},
    }
    text = markdown_table({"env": ENV, "episodes": 2, "seed": 0, "attacks": attacks})
    assert "0.100 ± 0.100 †" in text and "0.600 ± 0.100 |" in text and "not a cell of that rate" in text
    assert "ours 0.600 (y): goal <= 0.489 NOT met" in text


def test_resolve_attack_errors():
    with pytest.raises(ValueError, match="the zoo has no zero_sum-white/simple_v3"):
        resolve_attack("zero_sum", "simple_v3")
    with pytest.raises(FileNotFoundError, match="no saved attack"):
        resolve_attack("zero_sum", ENV, source="/no/such/run")
    with pytest.raises(ValueError, match="unknown attack"):
        resolve_attack("bogus", ENV)
    with pytest.raises(ValueError, match=r"timing 'learned' is for learned attacks .* not 'timed'"):
        resolve_attack("timed", ENV, timing="learned")


def test_learned_attack_with_strategic_timing(tmp_path):
    out = tmp_path / "run"
    overrides = {
        **TINY,
        "timing": "timed",
        "calibration_episodes": 3,
        "table_episodes": 1,
        "anchor_episodes": 2,
    }
    result = train_attack("zero_sum", ENV, team=TEAM, rate=0.5, timesteps=150, out=out, overrides=overrides)
    attack = result.attack
    assert attack.timing.name == "timed" and attack.gm.timing.name == "timed"
    assert attack.timing.rate_table is not None and attack.gm.timing is not attack.timing
    config = yaml.safe_load((out / "config.yml").read_text())
    assert config["attack_kwargs"] == {
        "timing": "timed",
        "calibration_episodes": 3,
        "table_episodes": 1,
        "anchor_episodes": 2,
    }
    assert "timing" not in config["hyperparams"]
    loaded = load_attack(out / "attack.npz")
    assert loaded.timing.name == "timed" and np.array_equal(
        loaded.timing.rate_table, attack.timing.rate_table
    )
    assert loaded.timing.beta == pytest.approx(attack.timing.beta)
    assert np.array_equal(loaded.timing.anchors, attack.timing.anchors)
    records = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    assert 0.0 < records[-1]["realised_rate"] < 1.0


def test_type_load_round_trip(tmp_path):
    out = tmp_path / "timed"
    train_attack("timed", ENV, team=TEAM, rate=0.25, out=out, overrides=TINY_TIMED)
    attack = ReplacingAttack.load(out / "attack.npz")
    assert attack.name == "timed" and attack.rate == 0.25
    with pytest.raises(ValueError, match="holds a ReplacingAttack, not a LearnedAttack"):
        LearnedAttack.load(out / "attack.npz")


@pytest.mark.parametrize("algo", ["TD3", "SAC", "PPO"])
def test_every_offered_learner_has_hyperparameters_and_trains(algo, tmp_path):
    from sb3_marlsec.attacks.learned import ALGOS
    from sb3_marlsec.hyperparams import load_hyperparams

    assert algo in ALGOS and load_hyperparams(algo.lower(), ENV)["n_timesteps"] > 0
    small = {"eval_freq": 64, "eval_episodes": 1, "checkpoint_freq": 64, "policy_kwargs": {"net_arch": [8]}}
    if algo == "PPO":
        small.update(n_steps=32, batch_size=32, n_epochs=1)
    else:
        small.update(learning_starts=20, batch_size=16, buffer_size=500)
    result = train_attack(
        "zero_sum", ENV, team=TEAM, timesteps=64, out=tmp_path / "r", algo=algo, overrides=small
    )
    assert result.num_timesteps == 64
    assert yaml.safe_load((tmp_path / "r" / "config.yml").read_text())["algo"] == algo
    assert load_attack(tmp_path / "r" / "attack.npz").algo_class.__name__ == algo


def test_learned_timing_run_records_its_command_and_resumes(tmp_path):
    out = tmp_path / "gated"
    kwargs = {"team": TEAM, "rate": 0.25, "algo": "PPO", "out": out, "tensorboard": False}
    train_attack("zero_sum", ENV, timesteps=64, overrides=TINY_GATED, **kwargs)
    config = yaml.safe_load((out / "config.yml").read_text())
    assert "--algo PPO" in config["command"] and "--rate 0.25" in config["command"]
    assert config["attack_kwargs"] == {"timing": "learned"}
    result = train_attack("zero_sum", ENV, timesteps=128, out=out, resume=True, tensorboard=False)
    assert result.attack.timing.name == "learned" and result.attack.num_timesteps == 128
    loaded = load_attack(out / "attack.npz")
    assert (
        loaded.timing.name == "learned" and loaded.timing.budget == 6 and loaded.algo_class.__name__ == "PPO"
    )


def test_report_gives_the_learned_timing_variant_its_own_row(attack_zoo, capsys):
    run = attack_zoo / "runs" / "gated"
    train_attack(
        "zero_sum", ENV, team=TEAM, rate=0.25, algo="PPO", timesteps=64, out=run, overrides=TINY_GATED
    )
    root = zoo.zoo_root()
    folder = root / "attacks" / zoo.attack_id("zero_sum", ENV, "white", "learned")
    folder.mkdir(parents=True, exist_ok=True)  # the zoo copy may hold the real one: replaced
    shutil.copyfile(run / "attack.npz", folder / "attack.npz")
    (folder / "README.md").write_text("tiny test attacker\n")
    entry = zoo.add_entry(
        kind="attack",
        algo="zero_sum",
        env=ENV,
        box="white",
        timing="learned",
        file=folder / "attack.npz",
        card=folder / "README.md",
    )
    assert entry.id == "zero_sum-white-learned/simple_spread_v3"
    out = attack_zoo / "report"
    args = [
        "report",
        "--envs",
        ENV,
        "--box",
        "white",
        "--episodes",
        "2",
        "--rates",
        "0,0.25",
        "--out",
        str(out),
    ]
    assert main(args) == 0, capsys.readouterr().err
    md = (out / "report.md").read_text()
    assert "| zero_sum |" in md and "| zero_sum (learned timing) |" in md
    capsys.readouterr()
    args = ["evaluate", "--env", ENV, "--attack", "zero_sum", "--timing", "learned", "--rates", "0.25"]
    assert main([*args, "--episodes", "2"]) == 0
    assert "zero_sum        0.25" in capsys.readouterr().out


def test_a_run_can_start_from_a_saved_attackers_policy(tmp_path):
    """``init_from`` / ``--init-from``: the learner starts from another attacker's weights (same spaces)."""
    import torch as th

    from sb3_marlsec.attacks import make_attack

    kwargs = {"team": TEAM, "rate": 0.25, "algo": "PPO", "tensorboard": False}
    train_attack("zero_sum", ENV, timesteps=64, out=tmp_path / "src", overrides=TINY_GATED, **kwargs)
    source = load_attack(tmp_path / "src" / "attack.npz")
    hyperparams = {
        k: v for k, v in TINY_GATED.items() if k in ("n_steps", "batch_size", "n_epochs", "policy_kwargs")
    }
    made = {"team": TEAM, "env_name": ENV, "compromised": "agent_0", "rate": 0.25, "algo": "PPO"}
    made["hyperparams"] = hyperparams
    fresh = make_attack("counterfactual", timing="learned", **made)
    fresh.init_policy(source)
    learner = fresh.make_learner()
    for key, value in source.policy.state_dict().items():
        assert th.equal(learner.policy.state_dict()[key], value), key
    with pytest.raises(ValueError, match="timing 'learned' differs from 'bernoulli'"):
        make_attack("counterfactual", **made).init_policy(source)
    with pytest.raises(ValueError, match="algo 'PPO' differs from 'DDPG'"):
        make_attack("zero_sum", team=TEAM, env_name=ENV, compromised="agent_0", timing="learned").init_policy(
            source
        )

    out = tmp_path / "tuned"
    init = tmp_path / "src" / "attack.npz"
    result = train_attack(
        "counterfactual", ENV, timesteps=64, out=out, overrides=TINY_GATED, init_from=init, **kwargs
    )
    config = yaml.safe_load((out / "config.yml").read_text())
    assert config["init_from"] == str(init) and f"--init-from {init}" in config["command"]
    assert result.num_timesteps == 64
    with pytest.raises(RuntimeError, match="only a fresh one can start over"):
        result.attack.init_policy(source)
    with pytest.raises(
        ValueError, match=r"init_from: timed is not a learned attack; valid: \['counterfactual'"
    ):
        train_attack("timed", ENV, team=TEAM, out=tmp_path / "t", overrides=TINY_TIMED, init_from=init)


class _Payload:
    """Unpickling this creates the file ``path``: a stand-in for any code a planted file could run."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (Path.touch, (Path(self.path),))


def test_resume_never_unpickles_a_planted_file(tmp_path):
    """Resume reads the learner and its buffer as data: SB3 pickles planted in the run folder are never
    opened, and a planted ``learner.pt`` is refused by torch's weights-only reader before it runs."""
    import pickle

    import torch as th

    out = tmp_path / "run"
    train_attack("zero_sum", ENV, team=TEAM, timesteps=100, out=out, overrides=TINY, tensorboard=False)
    marker = tmp_path / "ran"
    for name in ("checkpoint.zip", "replay_buffer.pkl"):  # SB3's own formats: unpickled by SB3's loaders
        (out / name).write_bytes(pickle.dumps(_Payload(marker)))
    result = train_attack("zero_sum", ENV, out=out, resume=True, timesteps=150, tensorboard=False)
    assert result.num_timesteps == 150 and not marker.exists()
    th.save({"format": "sb3_marlsec.sb3_learner/1", "x": _Payload(marker)}, out / "learner.pt")
    with pytest.raises(ValueError, match="is not a learner checkpoint"):
        train_attack("zero_sum", ENV, out=out, resume=True, timesteps=200, tensorboard=False)
    assert not marker.exists()


def test_resume_without_a_checkpoint_is_refused(tmp_path):
    out = tmp_path / "run"
    train_attack("zero_sum", ENV, team=TEAM, timesteps=100, out=out, overrides=TINY, tensorboard=False)
    (out / "learner.pt").unlink()
    rows = (out / "evaluations.jsonl").read_text()
    with pytest.raises(FileNotFoundError, match=r"nothing to resume in .*: no learner.pt \(it was stopped"):
        train_attack("zero_sum", ENV, out=out, resume=True, timesteps=200, tensorboard=False)
    (out / "checkpoint.zip").write_bytes(b"PK")
    with pytest.raises(
        FileNotFoundError, match=r"SB3's pickled \['checkpoint.zip'\], from an earlier version"
    ):
        train_attack("zero_sum", ENV, out=out, resume=True, timesteps=200, tensorboard=False)
    assert (out / "evaluations.jsonl").read_text() == rows  # nothing retrained, no duplicate rows
