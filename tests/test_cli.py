import json
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_marlsec.cli import main

#: ``marlsec train`` into a folder that must not be made: its mistakes are refused before anything is written
TRAIN_NOWHERE = ["train", "--attack", "zero_sum", "--env", "simple_spread_v3", "--out", "/no/run", "--hp"]


def run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_zoo_list_prints_the_table(capsys):
    code, out, _ = run(["zoo", "list"], capsys)
    assert code == 0 and "random/simple_spread_v3" in out and out.splitlines()[0].startswith("id")
    code, out, _ = run(["zoo", "list", "--json"], capsys)
    listed = {e["id"]: e for e in json.loads(out)}
    assert code == 0 and "random/simple_adversary_v3" in listed
    entry = listed["random/simple_adversary_v3"]  # API.md's fields: path (absolute) and card
    assert Path(entry["path"]).is_file() and Path(entry["path"]).name == Path(entry["file"]).name
    code, out, _ = run(["zoo", "verify"], capsys)
    assert code == 0 and "verified" in out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["train", "--attack", "bogus", "--env", "simple_spread_v3"], "invalid choice: 'bogus'"),
        (["train-team", "--algo", "maddpg", "--env", "nope"], "invalid choice: 'nope'"),
        (["train-team", "--algo", "qmix", "--env", "simple_spread_v3"], "valid: ['smax_3m']"),
        (["train-team", "--algo", "maddpg", "--env", "smax_3m"], "valid: the MPE scenarios"),
        (["evaluate", "--rates", "0,2"], "rates must lie in [0, 1]"),
        (
            ["evaluate", "--env", "simple_v3", "--attack", "zero_sum"],
            "the zoo has no zero_sum-white/simple_v3 attacker",
        ),
        (
            ["evaluate", "--env", "simple_v3", "--attack", "zero_sum", "--box", "black"],
            "the zoo has no zero_sum-black/simple_v3 attacker",
        ),
        (["recon", "--env", "simple_v3", "--airl-timesteps", "-1"], "--airl-timesteps must be >= 0"),
        (
            [
                "train",
                "--attack",
                "timed",
                "--env",
                "simple_spread_v3",
                "--box",
                "black",
                "--surrogate",
                "/no/s.npz",
            ],
            "no surrogate at '/no/s.npz'",
        ),
        (["recon", "--env", "simple_spread_v3", "--episodes", "1"], "--episodes must be >= 2"),
        (["train", "--attack", "zero_sum", "--env", "simple_v3", "--algo", "A2C"], "unknown --algo 'A2C'"),
        (
            ["train", "--attack", "zero_sum", "--env", "simple_v3", "--timesteps", "0"],
            "--timesteps must be >= 1",
        ),
        (["evaluate", "--env", "simple_v3", "--from", "x"], "no saved attack at 'x'"),  # --attack implied
        (["evaluate", "--env", "simple_v3", "--from", "x", "--attack", "all"], "--from holds one attack"),
        (["evaluate", "--env", "simple_v3", "--timing", "learned"], "--timing needs one --attack"),
        (["enjoy", "--env", "simple_v3"], "name the attack (--attack) or give a saved one (--from)"),
        (["report", "--from", "/no/such/run"], "no saved attack at '/no/such/run'"),
        (["evaluate", "--env", "simple_v3", "--seed", "-1"], "seed must be a non-negative integer, got '-1'"),
        (
            ["enjoy", "--env", "simple_v3", "--attack", "random", "--seed", "x"],
            "non-negative integer, got 'x'",
        ),
        (
            ["train-team", "--algo", "maddpg", "--env", "simple_v3", "--seed", "99"],
            "seed 99: its training episodes (env seeds 1000000000..) would be the evaluation episodes",
        ),
        (
            ["evaluate", "--env", "simple_spread_v3", "--attack", "timed", "--timing", "learned"],
            "timing 'learned' is for learned attacks",
        ),
        (
            [*TRAIN_NOWHERE, "timing=x"],
            "unknown timing 'x' for a learned attack",
        ),
        (["report", "--envs", "nope"], "unknown --envs ['nope']"),
        (["report", "--envs", ","], "--envs is empty"),
        (["report", "--results", "/no/such/results.json"], "is not a file"),
        (
            [*TRAIN_NOWHERE, "bogus=3"],
            "unknown DDPG hyperparameter(s) ['bogus']",
        ),
        (
            [*TRAIN_NOWHERE, "tau=abc"],
            "DDPG hyperparameter 'tau' must be a number, got 'abc'",
        ),
        ([*TRAIN_NOWHERE, "gamma="], "DDPG hyperparameter 'gamma' needs a value (got an empty one)"),
        ([*TRAIN_NOWHERE, "policy_kwargs=abc"], "'policy_kwargs' must be a mapping"),
        (
            ["train-team", "--algo", "maddpg", "--env", "simple_v3", "--hp", "env_kwargs=abc"],
            "env_kwargs must be a mapping of scenario keywords",
        ),
        (
            [*TRAIN_NOWHERE, "eval_freq=x"],
            "eval_freq must be an integer >= 1, got 'x'",
        ),
        (
            [
                "train-team",
                "--algo",
                "maddpg",
                "--env",
                "simple_v3",
                "--out",
                "/no/run",
                "--hp",
                "batch_size=2.5",
            ],
            "MADDPG hyperparameter 'batch_size' must be an integer, got 2.5",
        ),
        (
            ["evaluate", "--env", "simple_spread_v3", "--attack", "random", "--compromised", "agent_7"],
            "unknown compromised agent 'agent_7'; valid: ['agent_0', 'agent_1', 'agent_2']",
        ),
        (
            [
                "evaluate",
                "--env",
                "simple_adversary_v3",
                "--attack",
                "random",
                "--team",
                "zoo:maddpg/simple_spread_v3",
            ],
            "the team does not fit 'simple_adversary_v3'",
        ),
        (["frobnicate"], "invalid choice: 'frobnicate'"),
        (["demo", "--team", "zoo:maddpg/none"], "unknown zoo team 'maddpg/none'"),
        (["demo", "--team", "/no/such/team.npz"], "no such artefact file"),
        (["demo", "--compromised", "agent_7", "--timesteps", "10"], "unknown compromised agent 'agent_7'"),
        ([], "required"),
    ],
)
def test_user_mistakes_exit_2_with_one_line(argv, needle, capsys):
    code, out, err = run(argv, capsys)
    assert code == 2, err
    assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not Path(TRAIN_NOWHERE[-2]).exists()  # and nothing was written


def test_console_script_and_module_entry_points():
    done = subprocess.run(
        [sys.executable, "-m", "sb3_marlsec.train", "--attack", "nope", "--env", "simple_spread_v3"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "invalid choice: 'nope'" in done.stderr and "Traceback" not in done.stderr
    done = subprocess.run(
        [sys.executable, "-m", "sb3_marlsec.cli", "zoo", "list"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0 and "random/simple_spread_v3" in done.stdout


def test_demo_end_to_end_tiny(tmp_path, capsys):
    code, out, err = run(["demo", "--timesteps", "150", "--episodes", "3", "--out", str(tmp_path)], capsys)
    assert code == 0, err
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["team_frozen"] and results["attacked"]["episodes"] == 3
    assert (
        results["clean"]["realised_rate"]["mean"] == 0.0
        and results["attacked"]["realised_rate"]["mean"] == 1.0
    )
    assert (tmp_path / "attacker.zip").is_file() and "team reward drop" in out


def test_evaluate_prints_the_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "ev.json"
    code, stdout, err = run(
        [
            "evaluate",
            "--env",
            "simple_spread_v3",
            "--attack",
            "random",
            "--rates",
            "0,1",
            "--episodes",
            "3",
            "--json",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    assert "random" in stdout and "occupied_landmarks" in stdout
    rows = json.loads(out.read_text())["attacks"]["random"]
    assert [r["rate"] for r in rows] == [0.0, 1.0] and rows[1]["realised_rate"]["mean"] == 1.0


def test_one_episode_prints_no_ci_and_writes_strict_json(tmp_path, capsys):
    """One episode per cell: "± n/a" in the table (was "± nan"), null in the JSON (was ``NaN``)."""
    out = tmp_path / "ev.json"
    argv = ["evaluate", "--env", "simple_spread_v3", "--attack", "random", "--rates", "0", "--episodes", "1"]
    code, stdout, err = run([*argv, "--json", str(out)], capsys)
    assert code == 0, err
    assert "± n/a" in stdout and "nan" not in stdout
    payload = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert payload["attacks"]["random"][0]["team_reward"]["half_width"] is None


def test_bad_results_files_and_folder_outputs_exit_2(tmp_path, capsys):
    """``report --results`` of the wrong shape, and output paths that are folders: one line, exit 2."""
    shapes = {
        "object.json": {"x": 1},
        "no_attacks.json": [{"env": "simple_spread_v3"}],
        "empty.json": [],
        "text.json": None,
    }
    for name, content in shapes.items():
        (tmp_path / name).write_text("not json" if content is None else json.dumps(content))
        code, _, err = run(["report", "--results", str(tmp_path / name)], capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert ("is not a results.json" if content is not None else "is not JSON") in err
    folder = tmp_path / "folder"
    folder.mkdir()
    for argv in (
        ["evaluate", "--env", "simple_spread_v3", "--attack", "random", "--json", str(folder)],
        ["enjoy", "--env", "simple_spread_v3", "--attack", "random", "--gif", str(folder)],
    ):
        code, _, err = run(argv, capsys)
        assert code == 2 and "is a folder; give a file name" in err, err
    code, _, err = run(["report", "--out", str(tmp_path / "text.json")], capsys)  # a file, not a folder
    assert code == 2 and "is a file, not a folder for a report" in err, err
    assert list(folder.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["folder", *shapes])  # nothing else written


def _options(parser):
    """Every (command, action) of the parser and its subcommands, --help and --version aside."""
    import argparse

    found = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found += [(f"{name} {c}".strip(), a) for c, a in _options(sub)]
        elif action.option_strings and not isinstance(
            action, (argparse._HelpAction, argparse._VersionAction)
        ):
            found.append(("", action))
    return found


def test_every_option_has_help_that_shows_its_default():
    from sb3_marlsec.cli import _Help, build_parser

    parser = build_parser()
    options = _options(parser)
    assert len(options) > 60
    for command, action in options:
        assert action.help, f"{command} {action.option_strings[0]} has no help"
        if action.nargs != 0:  # a flag (store_true) needs no default shown
            shown = _Help("marlsec")._get_help_string(action)
            assert "default" in shown or action.required, f"{command} {action.option_strings[0]}: no default"
    rate = {c.split()[0]: a.option_strings for c, a in options if a.dest in ("rate", "rates", "attack_rate")}
    assert rate == {
        "train": ["--rate"],
        "enjoy": ["--rate"],
        "demo": ["--rate"],
        "evaluate": ["--rates"],
        "report": ["--rates"],
    }


def test_help_is_fast_because_nothing_heavy_is_imported():
    """``marlsec --help`` imports neither torch nor SB3 (it answered in 0.7 s on the 2-core machine, where
    importing them takes seconds)."""
    code = (
        "import sys; from sb3_marlsec.cli import build_parser; build_parser(); "
        "print(sorted(m for m in ('torch', 'stable_baselines3', 'jax') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    result = subprocess.run(
        [sys.executable, "-m", "sb3_marlsec.cli", "report", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "--overwrite" in result.stdout and "(default: 200)" in result.stdout


def test_report_writes_a_new_folder_under_runs_and_never_over_a_report(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    results = Path(__file__).resolve().parents[1] / "reports" / "results.json"
    code, _, err = run(["report", "--results", str(results)], capsys)
    assert code == 0, err
    made = list((tmp_path / "runs").glob("report-*/report.md"))
    assert len(made) == 1
    again = ["report", "--results", str(results), "--out", str(made[0].parent)]
    code, _, err = run(again, capsys)
    assert code == 2 and "already holds a report (report.md, attack_rates.png, results.json)" in err
    assert "--overwrite" in err
    before = made[0].stat().st_mtime_ns
    code, _, err = run([*again, "--overwrite"], capsys)
    assert code == 0 and made[0].stat().st_mtime_ns >= before


def test_long_commands_say_what_they_do_then_a_line_every_tenth(tmp_path, capsys):
    """Not a terminal (pytest captures stderr): the header names attack, team and rate before any
    progress; then one line per 10% of the decisions."""
    out = tmp_path / "run"
    hp = [
        "learning_starts=10",
        "batch_size=8",
        "buffer_size=200",
        "eval_freq=1000",
        "eval_episodes=1",
        "checkpoint_freq=1000",
        "policy_kwargs={net_arch: [8]}",
    ]
    code, _, err = run(
        [
            "train",
            "--attack",
            "zero_sum",
            "--env",
            "simple_spread_v3",
            "--rate",
            "0.5",
            "--timesteps",
            "100",
            "--out",
            str(out),
            "--no-tensorboard",
            "--hp",
            *hp,
        ],
        capsys,
    )
    assert code == 0, err
    lines = err.strip().splitlines()
    assert lines[0].startswith(
        "train: zero_sum (white box) on simple_spread_v3, team zoo:maddpg/simple_spread_v3"
    )
    assert "rate 0.50" in lines[0] and "100 decisions" in lines[0]
    progress = [line for line in lines if line.startswith("train zero_sum: ")]
    assert [p.split(":")[1].split("%")[0].strip() for p in progress] == [str(10 * k) for k in range(1, 11)]


def _sys_is_read_only():
    import tempfile

    try:
        with tempfile.TemporaryFile(dir="/sys"):
            return False
    except OSError:
        return True


@pytest.mark.skipif(not _sys_is_read_only(), reason="needs a folder nobody can write to (/sys on Linux)")
@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--attack", "random", "--env", "simple_spread_v3", "--out", "/sys/marlsec/run"],
        ["train-team", "--algo", "maddpg", "--env", "simple_spread_v3", "--out", "/sys/marlsec/run"],
        ["recon", "--env", "simple_spread_v3", "--out", "/sys/marlsec/surrogate.npz"],
        ["evaluate", "--env", "simple_spread_v3", "--attack", "random", "--json", "/sys/marlsec/e.json"],
        ["report", "--results", "reports/results.json", "--out", "/sys/marlsec/report"],
        ["enjoy", "--env", "simple_spread_v3", "--attack", "random", "--gif", "/sys/marlsec/e.gif"],
        ["demo", "--out", "/sys/marlsec/demo"],
    ],
)
def test_an_unwritable_destination_is_refused_before_any_work(argv, capsys, monkeypatch):
    """Even as root, /sys takes no new file: every writing command says so in one line, before it trains,
    measures or renders anything (a second or two, not the command's minutes)."""
    import time

    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    start = time.perf_counter()
    code, _, err = run(argv, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "cannot write '/sys/marlsec/" in err and "Permission denied" in err and "Traceback" not in err
    assert time.perf_counter() - start < 20


def test_os_errors_read_as_sentences():
    from sb3_marlsec.cli import _os_error_sentence

    assert _os_error_sentence(FileExistsError(17, "File exists", "runs/x")) == "'runs/x' already exists"
    assert _os_error_sentence(OSError(28, "No space left on device", "/d/f")) == (
        "cannot use '/d/f': no space left on device"
    )
    assert _os_error_sentence(FileNotFoundError("no saved attack at 'x'")) == "no saved attack at 'x'"


def test_a_folder_with_a_users_files_is_never_replaced(tmp_path, capsys):
    """``train-team --out DIR`` and ``train --out DIR`` refuse a folder that holds a team or a config the
    user made, naming the files, and leave them as they were."""
    for argv in (
        ["train-team", "--algo", "maddpg", "--env", "simple_spread_v3", "--timesteps", "50"],
        ["train", "--attack", "random", "--env", "simple_spread_v3"],
    ):
        folder = tmp_path / argv[0]
        folder.mkdir()
        (folder / "config.yml").write_text("mine: true\n")
        (folder / "team.npz").write_bytes(b"my team")
        code, _, err = run([*argv, "--out", str(folder)], capsys)
        assert code == 2 and "holds an earlier run's files" in err and "'config.yml'" in err, err
        assert (folder / "config.yml").read_text() == "mine: true\n" and (
            folder / "team.npz"
        ).read_bytes() == b"my team"


def test_hyperparameters_that_learn_nothing_are_refused_or_said(tmp_path, capsys):
    code, _, err = run([*TRAIN_NOWHERE[:-3], "--out", str(tmp_path / "r"), "--hp", "batch_size=0"], capsys)
    assert code == 2 and "'batch_size' must be >= 1, got 0" in err
    with pytest.warns(
        UserWarning, match=r"300 decisions make no update of the DDPG learner \(its first comes after 501"
    ):
        code, _, err = run(
            [
                *TRAIN_NOWHERE[:-3],
                "--out",
                str(tmp_path / "w"),
                "--timesteps",
                "300",
                "--no-tensorboard",
                "--hp",
                "eval_episodes=1",
            ],
            capsys,
        )
    assert code == 0, err


def test_an_argument_that_would_be_ignored_is_refused(capsys):
    argv = ["evaluate", "--env", "simple_spread_v3", "--attack", "zero_sum", "--box", "black"]
    code, _, err = run([*argv, "--surrogate", "s.npz"], capsys)
    assert code == 2 and "carries the surrogate it was trained with" in err and "drop --surrogate" in err
