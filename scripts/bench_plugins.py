"""Plugin timings (once printed by tests): the tracked backend's steps/s, batched arm FK and the FK shield.

    .venv/bin/python scripts/bench_plugins.py [--seconds 4] [--envs 4096] [--repeats 5]

Each figure comes with a baseline measured in the same run, so the ratio means something on a busy
machine: the tracked backend against bare `mj_step` on a copy of its own model and state (the cost of
the backend's Python around the physics), float32 FK against float64, the shield's `filter` against
one `clearance` call (about `checks` of them), its compiled clearance terms against its torch code, and
its `project` fallback against checking every candidate. Every timing is the best of `--repeats` after
a warm-up.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import mujoco
import numpy as np
import torch

from plugins.shields.fk_clearance import FkBoxClearance
from plugins.shields.fk_clearance_params import FkBoxClearanceParams
from plugins.shields.reference import CheckEverything
from plugins.tracked import arm
from plugins.tracked.backend import COMMANDS, TrackedBackend, TrackedParams, TrackedRegime
from plugins.tracked.kinematics import arm_kinematics, shield_params


def best_of(repeats: int, call: Callable[[], object]) -> float:
    """Seconds of the fastest of `repeats` calls, after one untimed call."""
    call()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return min(times)


def command(mode: str) -> np.ndarray:
    """A constant command in catalog order: driving on a curve, or holding a reach pose."""
    values = {"driver.steering": 0.3, "driver.throttle": 0.7, "driver.braking": 0.0}
    q = arm.HOME if mode == "drive" else np.array([0.3, 0.6, -1.5, -0.3])
    values |= {f"arm.q_cmd.{joint}": float(q[i]) for i, joint in enumerate(arm.JOINTS)}
    return np.array([values[name] for name in COMMANDS.names])


def tracked_steps(seconds: float, sample_dt: float = 0.02) -> None:
    """Single-process steps/s of `mujoco.tracked` per mode, and of bare mj_step on the same model."""
    backend = TrackedBackend(TrackedParams(settle_s=0.2))
    for mode in ("drive", "reach"):
        sim = backend.make(TrackedRegime(mode=mode), 0, sample_dt)
        sim.reset()
        cmd, steps = command(mode), round(seconds / sample_dt)

        def backend_run(sim: object = sim, cmd: np.ndarray = cmd, steps: int = steps) -> None:
            for _ in range(steps):
                sim.step(cmd)  # type: ignore[attr-defined]

        elapsed = best_of(1, backend_run)
        model = sim.model  # type: ignore[attr-defined]
        data = mujoco.MjData(model)
        mujoco.mj_copyData(data, model, sim.data)  # type: ignore[attr-defined]
        substeps = sim.substeps  # type: ignore[attr-defined]

        def bare(
            model: mujoco.MjModel = model, data: mujoco.MjData = data, n: int = steps * substeps
        ) -> None:
            for _ in range(n):
                mujoco.mj_step(model, data)

        physics = best_of(1, bare)
        sim.close()
        print(f"mujoco.tracked {mode}: {steps / elapsed:8.0f} steps/s at sample_dt {sample_dt} "
              f"(bare mj_step: {steps / physics:8.0f}; backend/bare time {elapsed / physics:.2f})")  # fmt: skip


def arm_kinematics_call(envs: int, repeats: int) -> None:
    """One batched FK call at `envs` configurations, float64 and float32."""
    q = torch.tensor(np.random.default_rng(1).uniform(arm.LOWER, arm.UPPER, (envs, len(arm.JOINTS))))
    kinematics = arm_kinematics()
    times = {
        dtype: best_of(repeats, lambda b=q.to(dtype): kinematics(b))
        for dtype in (torch.float64, torch.float32)
    }
    print(f"arm kinematics at {envs} envs: float64 {times[torch.float64] * 1e3:.2f} ms, float32 "
          f"{times[torch.float32] * 1e3:.2f} ms (float32/float64 {times[torch.float32] / times[torch.float64]:.2f})")  # fmt: skip


def fk_shield(envs: int, repeats: int) -> None:
    """The shield's clearance and filter at `envs` configurations, float64 and float32; then the `project`
    fallback (the arm spec's) on proposals 0.3 rad off, against checking every candidate."""
    guard = FkBoxClearance(FkBoxClearanceParams.model_validate(shield_params()))
    rng = np.random.default_rng(7)
    q = torch.tensor(rng.uniform(arm.LOWER, arm.UPPER, (envs, len(arm.JOINTS))))
    for dtype in (torch.float64, torch.float32):
        batch = q.to(dtype)
        clearance = best_of(repeats, lambda b=batch: guard.clearance(b))
        filtering = best_of(repeats, lambda b=batch: guard.filter(b, b + 0.05))
        print(f"fk_box_clearance at {envs} envs, {dtype}: clearance {clearance * 1e3:.1f} ms, filter "
              f"({guard.params.checks} checks) {filtering * 1e3:.1f} ms (filter/clearance {filtering / clearance:.1f})")  # fmt: skip
    batch = q.float()
    compiled = best_of(repeats, lambda: guard.clearance(batch))
    kernel, guard.compiled = guard.compiled, None
    plain = best_of(repeats, lambda: guard.clearance(batch))
    guard.compiled = kernel
    print(
        f"fk_box_clearance clearance at {envs} envs, float32: compiled terms {compiled * 1e3:.1f} ms, "
        f"torch terms {plain * 1e3:.1f} ms ({plain / compiled:.2f}x)"
    )
    params = FkBoxClearanceParams.model_validate(shield_params(fallback="project"))
    current = q.float()
    proposed = current + 0.3 * torch.tensor(rng.normal(size=current.shape), dtype=torch.float32)
    rejected = int(guard.filter(current, proposed)[1].sum())
    fast = best_of(repeats, lambda: FkBoxClearance(params).filter(current, proposed))
    plain = best_of(repeats, lambda: CheckEverything(params).filter(current, proposed))
    print(
        f"fk_box_clearance project fallback at {envs} envs, float32, {rejected} rejected: filter "
        f"{fast * 1e3:.1f} ms, checking every candidate {plain * 1e3:.1f} ms ({plain / fast:.2f}x)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="simulated seconds per tracked mode")
    parser.add_argument("--envs", type=int, default=4096, help="batch of the FK and shield timings")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per figure (the best is shown)")
    args = parser.parse_args()
    tracked_steps(args.seconds)
    arm_kinematics_call(args.envs, args.repeats)
    fk_shield(args.envs, args.repeats)


if __name__ == "__main__":
    main()
