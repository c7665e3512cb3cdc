"""Backend throughput: single-process steps/s and real-time factor per regime, and the speed-up of
collecting with 2 processes over 1, measured in the same run.

    .venv/bin/python scripts/bench_backend.py specs/hmmwv.yaml [--seconds 5] [--episodes 150]
        [--default-episodes 40] [--repeats 3] [--soil-baseline] [--numpy-baseline]

The collection speed-up is measured twice: on the smoke profile's 4 s episodes (150 flat ones; the
per-episode costs outside the simulator weigh most there) and on the default profile's full-length
episodes (40 flat), each as `--repeats` alternating 1-process / 2-process pairs.

The stepping loop alone is timed, after an untimed warm-up, in one process (the paper's measure).
`--soil-baseline` times every regime again with the vehicle's soil footprint in plain numpy
(`plugins.vehicle.soil.reference`) and prints the compiled footprint's speed-up per regime.
`--numpy-baseline` times every regime again with the whole vehicle step in plain numpy (the
substep, driveline, tyres and soil reference paths the tests check the compiled ones against).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from typing import TypeVar

from abstractor.bench_env import backend_steps
from abstractor.data.collect import collect
from abstractor.spec import load_spec

T = TypeVar("T")


def steps_per_second(spec_path: str, seconds: float) -> list[tuple[str, float, float]]:
    rates = backend_steps(load_spec(spec_path), seconds)
    return [(name, r["steps_per_s"], r["real_time_factor"]) for name, r in rates.items()]


def collection_speedup(
    spec_path: str, episodes: int, repeats: int = 1, profile: str | None = "smoke"
) -> list[tuple[float, float]]:
    """(1-process, 2-process) wall times of the same collection (`profile` with only `episodes` flat
    episodes), `repeats` pairs run alternately."""
    # The default profile's collection is replaced by flat episodes only; smoke keeps its few others.
    override = (
        f"collection.episodes={{flat: {episodes}}}"
        if profile is None
        else f"collection.episodes.flat={episodes}"
    )
    spec = load_spec(spec_path, profile, [override])
    pairs = []
    for _ in range(repeats):
        times = []
        for workers in (1, 2):
            with tempfile.TemporaryDirectory() as runs:
                start = time.perf_counter()
                collect(spec, runs, workers=workers)
                times.append(time.perf_counter() - start)
        pairs.append((times[0], times[1]))
    return pairs


def with_reference_paths(run: Callable[[], T]) -> T:
    """`run()` with the vehicle's compiled paths (substep, driveline, tyres, soil) switched to plain numpy."""
    from plugins.vehicle.backend import VehicleSim
    from plugins.vehicle.driveline import Driveline
    from plugins.vehicle.soil import SoilGrid
    from plugins.vehicle.tyres import TyreContact

    classes = (VehicleSim, Driveline, SoilGrid, TyreContact)
    for cls in classes:
        cls.compiled = False
    try:
        return run()
    finally:
        for cls in classes:
            cls.compiled = True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec")
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds timed per regime")
    parser.add_argument(
        "--episodes",
        type=int,
        default=150,
        help="flat episodes per collection run (enough that the workers' start-up, about a second, is "
        "amortised as in a real collection)",
    )
    parser.add_argument(
        "--soil-baseline", action="store_true", help="also time the plain-numpy soil footprint"
    )
    parser.add_argument(
        "--numpy-baseline", action="store_true", help="also time the vehicle's whole step in plain numpy"
    )
    parser.add_argument(
        "--default-episodes",
        type=int,
        default=40,
        help="flat episodes of the default profile (its full-length maneuvers, as `abstractor run` collects "
        "them) per collection run; 0 skips this measurement",
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="1-process / 2-process collection pairs, run alternately (the median ratio is the figure: one "
        "pair varies by 10-20 %% on a shared machine)",
    )
    args = parser.parse_args()
    print(f"{'regime':<10}{'steps/s':>12}{'real-time factor':>20}")
    rates = steps_per_second(args.spec, args.seconds)
    for name, rate, rtf in rates:
        print(f"{name:<10}{rate:>12.0f}{rtf:>19.2f}x")
    if args.soil_baseline:
        from plugins.vehicle.soil import SoilGrid

        SoilGrid.compiled = False
        print(f"{'regime':<10}{'numpy soil steps/s':>20}{'compiled / numpy':>18}")
        for (name, rate, _), (_, baseline, _) in zip(
            rates, steps_per_second(args.spec, args.seconds), strict=True
        ):
            print(f"{name:<10}{baseline:>20.0f}{rate / baseline:>17.2f}x")
        SoilGrid.compiled = True
    if args.numpy_baseline:
        baseline_rates = with_reference_paths(lambda: steps_per_second(args.spec, args.seconds))
        print(f"{'regime':<10}{'numpy steps/s':>15}{'numpy real-time':>17}{'compiled / numpy':>18}")
        for (name, rate, _), (_, baseline, rtf) in zip(rates, baseline_rates, strict=True):
            print(f"{name:<10}{baseline:>15.0f}{rtf:>16.2f}x{rate / baseline:>17.2f}x")
    runs = (
        (f"the smoke profile (+{args.episodes} flat episodes)", "smoke", args.episodes),
        (f"the default profile's episodes ({args.default_episodes} flat)", None, args.default_episodes),
    )
    for what, profile, episodes in runs:
        if episodes <= 0:
            continue
        pairs = collection_speedup(args.spec, episodes, args.repeats, profile)
        for one, two in pairs:
            print(
                f"collection of {what}: 1 process {one:.1f} s, 2 processes {two:.1f} s, speed-up {one / two:.2f}x"
            )
        ratios = sorted(one / two for one, two in pairs)
        print(f"2-process speed-up, {what}, over {len(pairs)} pairs: median {ratios[len(ratios) // 2]:.2f}x "
              f"(range {ratios[0]:.2f}-{ratios[-1]:.2f}x)")  # fmt: skip


if __name__ == "__main__":
    main()
