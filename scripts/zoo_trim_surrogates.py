"""Re-save the zoo's black-box attackers so that each file embeds only the surrogate models it reads
(``Attack.surrogate_parts``; the BC clones without their untrained value heads), checking that every
attacker plays exactly as before.

    python scripts/zoo_trim_surrogates.py [--episodes 20]

For each black-box entry: load it (sha256-checked), play ``--episodes`` test episodes at rates 0.25 and 1
(seeds 4e9..) and record every action sent for ``m``; save it in place, reload, replay, and refuse to
update the manifest unless the actions are identical.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from sb3_marlsec import zoo
from sb3_marlsec.attacks import load_attack
from sb3_marlsec.envs import make_env
from sb3_marlsec.seeds import REPORT_SEED
from sb3_marlsec.teams.base import mask_kwargs


def played(attack, episodes: int) -> list[np.ndarray]:
    env = make_env(attack.env_name, **attack.env_kwargs)
    team, m, out = attack.team, attack.compromised, []
    for rate in (0.25, 1.0):
        attack.rate = rate
        for e in range(episodes):
            obs, infos = env.reset(seed=REPORT_SEED + e)
            team.reset(seed=REPORT_SEED + e)
            attack.reset(seed=REPORT_SEED + e)
            while env.agents:
                actions = team.act(obs, **mask_kwargs(infos))
                if m in obs:
                    actions[m], attacked = attack.act(obs, actions, **mask_kwargs(infos))
                    if attacked:
                        team.observe_actions(actions)
                    out.append(np.asarray(actions[m], dtype=np.float64).ravel())
                obs, _, _, _, infos = env.step(actions)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    for entry in zoo.list():
        if entry.kind != "attack" or entry.box != "black":
            continue
        path = zoo.verified_path(entry)
        before_size = path.stat().st_size
        attack = load_attack(path)
        rate = attack.rate
        reference = played(attack, args.episodes)
        attack.rate = rate  # played() sweeps the rate; the file keeps its own
        fd, tmp = tempfile.mkstemp(suffix=".npz", dir=path.parent)
        os.close(fd)
        attack.save(tmp)
        again = played(load_attack(tmp), args.episodes)
        same = len(again) == len(reference) and all(
            np.array_equal(a, b) for a, b in zip(again, reference, strict=True)
        )
        if not same:
            Path(tmp).unlink()
            raise SystemExit(f"{entry.id}: the re-saved attacker plays differently; left unchanged")
        backup = path.with_suffix(".npz.bak")
        shutil.copyfile(path, backup)
        os.replace(tmp, path)
        card = zoo.zoo_root() / entry.card
        try:
            zoo.add_entry(kind="attack", algo=entry.algo, env=entry.env, box=entry.box, file=path, card=card)
        except BaseException:
            os.replace(backup, path)  # the manifest still names the old file: put it back
            raise
        backup.unlink()
        print(f"{entry.id}: {before_size} -> {path.stat().st_size} bytes, {len(reference)} actions identical")


if __name__ == "__main__":
    main()
