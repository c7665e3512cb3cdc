"""Backend throughput: single-process steps/s and real-time factor per regime, and the speed-up of
collecting with 2 processes over 1, measured in the same run.

    .venv/bin/python scripts/bench_backend.py specs/hmmwv.yaml [--seconds 5] [--episodes 150] [--soil-baseline]
        [--numpy-baseline]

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


def collection_speedup(spec_path: str, episodes: int) -> tuple[float, float]:
    spec = load_spec(spec_path, "smoke", [f"collection.episodes.flat={episodes}"])
    times = []
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as runs:
            start = time.perf_counter()
            collect(spec, runs, workers=workers)
            times.append(time.perf_counter() - start)
    return times[0], times[1]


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
    one, two = collection_speedup(args.spec, args.episodes)
    print(
        f"collection of the smoke profile (+{args.episodes} flat episodes): 1 process {one:.1f} s, "
        f"2 processes {two:.1f} s, speed-up {one / two:.2f}x"
    )


if __name__ == "__main__":
    main()
