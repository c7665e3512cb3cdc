"""Record, or compare, what the shipped specs' tasks do: a refactor of tasks, shields, derived outputs or
backends that changes nothing gives the same arrays bit for bit.

    # in a checkout of each commit (e.g. `git worktree add /tmp/old <commit>`), from its root:
    /work/main/.venv/bin/python /path/to/scripts/task_trace.py record OUT.npz
    .venv/bin/python scripts/task_trace.py compare OLD.npz NEW.npz

`record` runs each spec's task (smoke profile) in its simulator from 3 recorded references, in
evaluation and training mode (seed 4), for 12 policy steps of seeded random raw actions, and stores the
observations, rewards and terminated/truncated flags. It imports the code of the working directory.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import torch

SPECS = ("hmmwv", "tracked_vehicle", "arm")
STEPS = 12


def record(path: str) -> None:
    sys.path.insert(0, os.getcwd())
    import tests.conftest  # noqa: F401 - the plugins, registered as the tests have them
    from abstractor.testing import SpecEnvironment

    out = {}
    for name in SPECS:

        class Env(SpecEnvironment):
            spec = os.path.join(os.getcwd(), "specs", f"{name}.yaml")
            profile = "smoke"
            num_envs = 3

        for evaluation in (True, False):
            env = Env().task_env({"evaluation": evaluation, "seed": 4})
            generator = torch.Generator().manual_seed(2)
            obs, rewards, done = [env.obs.clone()], [], []
            for _ in range(STEPS):
                o, r, terminated, truncated, _ = env.step(
                    torch.randn(env.num_envs, env.num_actions, generator=generator)
                )
                obs.append(o.clone())
                rewards.append(r.clone())
                done.append(torch.stack([terminated, truncated]).float())
            env.provider.close()
            key = f"{name}.{'evaluation' if evaluation else 'training'}"
            out[f"{key}.obs"] = torch.stack(obs).numpy()
            out[f"{key}.reward"] = torch.stack(rewards).numpy()
            out[f"{key}.done"] = torch.stack(done).numpy()
            print(
                f"{key}: observations {out[f'{key}.obs'].shape}, reward sum {out[f'{key}.reward'].sum():.6f}"
            )
    np.savez(path, **out)


def compare(old_path: str, new_path: str) -> int:
    old, new = np.load(old_path), np.load(new_path)
    differ = 0
    for key in sorted(set(old.files) | set(new.files)):
        if key not in old.files or key not in new.files:
            print(f"{key}: only in {'new' if key in new.files else 'old'}")
            differ += 1
            continue
        same = old[key].shape == new[key].shape and np.array_equal(old[key], new[key])
        gap = float(np.abs(old[key] - new[key]).max()) if old[key].shape == new[key].shape else float("nan")
        print(f"{key}: {'identical' if same else f'differs (largest gap {gap:.3g})'}")
        differ += not same
    print(
        f"{len(old.files) - differ if differ <= len(old.files) else 0} of {len(old.files)} arrays identical"
    )
    return 1 if differ else 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "record":
        record(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        raise SystemExit(compare(sys.argv[2], sys.argv[3]))
    else:
        raise SystemExit(__doc__)
