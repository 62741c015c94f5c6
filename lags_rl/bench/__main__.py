"""``python -m lags_rl.bench``: run the benchmark groups, print a table, write JSON."""

from __future__ import annotations

import argparse
import os
import platform
import sys
from pathlib import Path

from envs import GridMap, find_maps
from envs.atomic import write_json_atomic
from envs.task import EMBEDDED_MAPS
from .registry import BENCHMARKS
from .simulation import bench_simulator  # noqa: F401  (importing a group module registers its groups)
from .training import bench_train  # noqa: F401


def machine_info() -> dict[str, object]:
    return {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lags_rl.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer runs (a smoke check, noisier numbers)")
    parser.add_argument("--out", type=Path, help="write the results as JSON to this file")
    parser.add_argument("--maps", nargs="+", default=[str(EMBEDDED_MAPS / "test")], help="map files or folders")
    parser.add_argument("--only", help=f"comma-separated groups (default: all of {', '.join(BENCHMARKS)})")
    args = parser.parse_args(argv)
    groups = args.only.split(",") if args.only else list(BENCHMARKS)
    unknown = [g for g in groups if g not in BENCHMARKS]
    if unknown:
        parser.error(f"unknown benchmark group(s) {', '.join(unknown)} (known: {', '.join(BENCHMARKS)})")
    try:
        maps = [GridMap.from_png(p) for p in find_maps(args.maps)]
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    result: dict[str, object] = {"machine": machine_info(), "quick": args.quick}
    for group in groups:
        records = BENCHMARKS[group](maps, args.quick)
        result[group] = records
        for r in records:
            extra = f"  ({r['points_per_s']} points/s)" if "points_per_s" in r else ""
            if "frames_per_s" in r:
                extra = f"  {r['frames_per_s']} frames/s, learner busy {r['learner_busy']:.0%}"
            if "advantage_ms" in r:
                extra = f"  per update of {r['frames']} decisions, its advantages {r['advantage_ms']} ms"
            if "speedup" in r:
                extra = f"  alone; two at once {r['pair_ms']} ms each: speedup {r['speedup']} of 2"
            if "overhead_per_batch_ms" in r:
                extra += f", overhead {r['overhead_per_batch_ms']} ms per batch"
            if "learner_update_share" in r:
                extra = "  " + ", ".join(f"{k[:-6]} {r[k]:.0%}" for k in r if k.endswith("_share")) + " of the wall time (profiled)"
            if "cpu_ms" in r:
                extra = f"  cpu {r['cpu_ms']} ms, p90 {r['p90_ms']} ms"
                if "own_cpu_ms" in r:
                    extra += f", cpu without the distance field {r['own_cpu_ms']} ms"
            if "mi_recall" in r:
                extra = f"  dense {r['dense_ms']} ms, recall {r['mi_recall']} (min {r['mi_recall_min']})"
                if "lattice_recall" in r:
                    extra += f"; lattice {r['lattice_ms']} ms cold, recall {r['lattice_recall']} (min {r['lattice_recall_min']})"
            print(f"{group:10s} {r['name']:16s} {r['map']:18s} {r['median_ms']:9.3f} ms  x{r['runs']}{extra}")
    if args.out:
        write_json_atomic(args.out, result)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
