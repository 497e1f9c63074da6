import json
import math
import zipfile

import numpy as np
import pytest
from gymnasium import spaces

from sb3_marlsec import serialization as ser
from sb3_marlsec.evaluation import mean_ci
from sb3_marlsec.evaluation.stats import format_ci
from sb3_marlsec.runs import folder


def test_round_trip(tmp_path):
    path = ser.save_artifact(tmp_path / "a.npz", {"x": [1, 2]}, {"w": np.arange(3.0)})
    meta, arrays = ser.load_artifact(path)
    assert meta["x"] == [1, 2] and meta["format"] == "sb3_marlsec"
    np.testing.assert_array_equal(arrays["w"], np.arange(3.0))
    assert path.stat().st_mode & 0o777 == 0o666 & ~ser._umask()  # not mkstemp's 0600


@pytest.mark.parametrize("damage", ["truncate", "empty", "flip", "not_zip", "npy", "bare_meta"])
def test_damaged_files_are_refused_by_name(tmp_path, damage):
    """Truncated, emptied or bit-flipped artefacts raise ValueError naming the file (no zipfile/EOF error)."""
    path = ser.save_artifact(tmp_path / "a.npz", {"x": 1}, {"w": np.arange(64.0)})
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "empty":
        data = bytearray()
    elif damage == "flip":
        data[len(data) // 3] ^= 0xFF  # inside the stored array: the zip's CRC-32 no longer matches
    elif damage == "npy":  # one array saved with np.save under the artefact's name
        np.save(tmp_path / "b.npy", np.arange(3))
        data = bytearray((tmp_path / "b.npy").read_bytes())
    elif damage == "bare_meta":  # the metadata member without its .npy header
        with zipfile.ZipFile(tmp_path / "c.zip", "w") as archive:
            archive.writestr("__meta__.npy", b'{"format": "sb3_marlsec"}')
        data = bytearray((tmp_path / "c.zip").read_bytes())
    else:
        data = bytearray(b"not an npz at all")
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"'.*a.npz' (is not an sb3_marlsec artefact|has an unreadable)"):
        ser.load_artifact(path)


def test_writing_onto_a_folder_is_refused(tmp_path):
    with pytest.raises(IsADirectoryError, match="is a folder; give a file name"):
        ser.atomic_write_bytes(tmp_path, b"x")
    assert list(tmp_path.iterdir()) == []  # no temporary file left


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = ser.save_artifact(tmp_path / "a.npz", {"v": 1})
    with pytest.raises(TypeError, match="JSON"):
        ser.save_artifact(path, {"v": object()})
    with pytest.raises(TypeError, match="dtype=object"):
        ser.save_artifact(path, {"v": 2}, {"bad": np.array([object()], dtype=object)})

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(ser.os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        ser.save_artifact(path, {"v": 3})
    monkeypatch.undo()
    assert ser.load_artifact(path)[0]["v"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["a.npz"]  # no temporary left behind


@pytest.mark.parametrize(
    "space",
    [
        spaces.Box(0, 1, (5,), np.float32),
        spaces.Box(-np.inf, np.inf, (3,), np.float32),
        spaces.Discrete(4, start=1),
        spaces.MultiDiscrete([2, 3]),
    ],
)
def test_space_round_trip(space):
    assert ser.space_from_json(ser.space_to_json(space)) == space


def test_unsupported_space():
    with pytest.raises(TypeError, match="supported: Box, Discrete, MultiDiscrete"):
        ser.space_to_json(spaces.Tuple([spaces.Discrete(2)]))


def test_mean_ci():
    ci = mean_ci([1.0, 2.0, 3.0, 4.0])
    assert ci.mean == 2.5 and ci.n == 4
    assert ci.half_width == pytest.approx(3.182446 * np.std([1, 2, 3, 4], ddof=1) / 2, rel=1e-5)
    assert math.isnan(mean_ci([1.0]).half_width) and math.isnan(mean_ci([]).mean)


def test_one_sample_has_no_ci_in_text_or_json():
    """A single episode has no CI: printed as "n/a" (not "nan"), written to JSON as null (``NaN`` is not
    JSON), NumPy scalars as plain numbers."""
    assert str(mean_ci([1.0])) == "1.000 ± n/a (n=1)" and str(mean_ci([1.0, 3.0])).startswith("2.000 ± 12.")
    assert format_ci(2.5, None, 2) == "2.50 ± n/a" and format_ci(2.5, 0.125) == "2.500 ± 0.125"
    data = {"a": [np.float32("nan"), np.float64(1.5), np.inf], "b": (np.int64(3), -np.inf, "x", None, True)}
    safe = ser.json_safe({**data, "c": np.array([[1.0, np.nan]])})
    assert safe == {"a": [None, 1.5, None], "b": [3, None, "x", None, True], "c": [[1.0, None]]}
    assert type(safe["b"][0]) is int and type(safe["a"][1]) is float
    json.loads(json.dumps(safe), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))


def test_read_best_recovers_from_a_kill_between_the_best_artefact_and_its_description(tmp_path):
    read_best, write_best, save_artifact = folder.read_best, folder.write_best, ser.save_artifact

    best_json, artefact, log = (
        tmp_path / "best.json",
        tmp_path / "best_team.npz",
        tmp_path / "evaluations.jsonl",
    )
    assert read_best(best_json, artefact, log, "m") is None
    save_artifact(artefact, {"n": 1})
    first = {"metric": "m", "value": 1.0, "timesteps": 100, "m": 1.0}
    log.write_text(json.dumps(first) + "\n")
    write_best(best_json, artefact, first)
    assert read_best(best_json, artefact, log, "m")["timesteps"] == 100
    save_artifact(artefact, {"n": 2})  # the next best's artefact, then a kill before best.json
    with open(log, "a") as handle:
        handle.write(json.dumps({"timesteps": 200, "m": 3.0}) + "\n" + '{"timesteps": 3')  # and a torn line
    recovered = read_best(best_json, artefact, log, "m")
    assert recovered["timesteps"] == 200 and recovered["value"] == 3.0 and recovered["metric"] == "m"
    folder.append_jsonl(log, {"timesteps": 300, "m": 2.0})  # not an improvement; the torn line ended first
    assert json.loads(log.read_text().splitlines()[-1])["timesteps"] == 300
    assert read_best(best_json, artefact, log, "m")["timesteps"] == 200  # best.json was rewritten
    best_json.write_text(json.dumps(first))  # a run from before the sha256: taken as it is
    assert read_best(best_json, artefact, log, "m") == first


def test_a_run_removes_the_partial_writes_a_kill_left(tmp_path):
    from sb3_marlsec.cli import main

    out = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--attack",
                "random",
                "--env",
                "simple_spread_v3",
                "--out",
                str(out),
                "--hp",
                "calibration_episodes=2",
                "eval_episodes=1",
            ]
        )
        == 0
    )
    partial = out / ".attack.npz.k1ll3d.tmp"
    partial.write_bytes(b"half a file")
    assert folder.remove_partial_writes(out) == [partial] and not partial.exists()
    partial.write_bytes(b"half a file")
    main(["train", "--attack", "random", "--env", "simple_spread_v3", "--out", str(out), "--resume"])
    assert not partial.exists() and (out / "attack.npz").is_file()
