"""Backend throughput: single-process steps/s and real-time factor per regime, and the speed-up of
collecting with 2 processes over 1, measured in the same run.

    .venv/bin/python scripts/bench_backend.py specs/hmmwv.yaml [--seconds 5] [--episodes 8] [--soil-baseline]

The stepping loop alone is timed, after an untimed warm-up, in one process (the paper's measure).
`--soil-baseline` times every regime again with the vehicle's soil footprint in plain numpy
(`plugins.vehicle.soil.reference`) and prints the compiled footprint's speed-up per regime.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from abstractor.bench_env import backend_steps
from abstractor.data.collect import collect
from abstractor.spec import load_spec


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec")
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds timed per regime")
    parser.add_argument("--episodes", type=int, default=8, help="flat episodes per collection run")
    parser.add_argument(
        "--soil-baseline", action="store_true", help="also time the plain-numpy soil footprint"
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
    one, two = collection_speedup(args.spec, args.episodes)
    print(
        f"collection of the smoke profile (+{args.episodes} flat episodes): 1 process {one:.1f} s, "
        f"2 processes {two:.1f} s, speed-up {one / two:.2f}x"
    )


if __name__ == "__main__":
    main()
