"""The full phantom recipe end to end (target: <= 60 s on a 2-core machine), its re-run with
every step skipped by hash, and, in the same run, the same work as separate ``workbench``
commands (what a user would script by hand) for comparison.

    python benchmarks/bench_pipeline.py [--recipe pipeline/phantom_arm.toml]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def by_hand(folder: Path) -> float:
    """phantom -> segment x2 -> reconstruct x2 -> match, as separate CLI calls."""
    wb = [sys.executable, "-m", "workbench.cli"]
    p = folder / "phantom"
    commands = [
        ["phantom", p],
        ["segment", p / "ct.nii.gz", "--contours", p / "rough_ct.json", "--out", folder / "fitted_ct.json", "--quiet"],
        ["segment", p / "cryo", "--contours", p / "rough_cryo.json", "--out", folder / "fitted_cryo.json", "--quiet"],
        ["reconstruct", folder / "fitted_ct.json", "--out", folder / "surfaces_ct"],
        ["reconstruct", folder / "fitted_cryo.json", "--out", folder / "surfaces_cryo"],
        ["match", "--fixed", p / "landmarks_ct.csv", "--moving", p / "landmarks_cryo.csv", "--out", folder / "t.json"],
    ]
    start = time.perf_counter()
    for command in commands:
        subprocess.run(wb + [str(c) for c in command], check=True, capture_output=True)
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", type=Path, default=REPO / "pipeline" / "phantom_arm.toml")
    args = parser.parse_args()
    from workbench.pipeline.run import run_recipe

    with tempfile.TemporaryDirectory(dir=REPO) as scratch:
        run_dir = Path(scratch) / "run"
        start = time.perf_counter()
        result = run_recipe(args.recipe, run_dir)
        total = time.perf_counter() - start
        print(f"{'step':<18} {'seconds':>8}")
        for step in result.steps:
            print(f"{step.name:<18} {step.seconds:>8.2f}")
        print(f"{'total':<18} {total:>8.2f}   (target <= 60 s)")
        start = time.perf_counter()
        again = run_recipe(args.recipe, run_dir)
        print(f"re-run, unchanged: {time.perf_counter() - start:.2f} s, {sum(s.skipped for s in again.steps)}/{len(again.steps)} steps skipped")
        manual = by_hand(Path(scratch) / "by_hand")
        print(f"same work as separate workbench commands (without assemble/evaluate): {manual:.2f} s")
        metrics = json.loads((run_dir / "metrics.json").read_text())
        assembly = metrics.get("assembly_mm", {}).get("cryo_to_ct", {})
        print("matched cryosection components vs CT (mean / p95 mm): " + ", ".join(f"{k} {v['mean']:.2f} / {v['p95']:.2f}" for k, v in assembly.items()))
        tre = metrics.get("matching_mm", {}).get("cryo_to_ct", {}).get("tre_at_surface_vertices", {})
        print(f"landmark transform error at the surfaces: mean {tre.get('mean')} mm, max {tre.get('max')} mm")


if __name__ == "__main__":
    main()
