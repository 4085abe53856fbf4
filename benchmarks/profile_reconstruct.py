"""Where ``workbench reconstruct``'s time goes, stage by stage, on the three stacks of
``bench_reconstruct.py`` (small 160 x 160 x 12, phantom 256 x 256 x 24 x 5 labels, real-CT-sized
512 x 512 x 80), one thread, under cProfile (which adds a few per cent).

Stages: in-plane signed distance (narrow band: scipy's distance transform, the k-d tree's exact
distance in the band, the scan-line inside test), sub-grid clean-up, per slab the PCHIP
interpolation of the active columns and masked marching cubes, the caps, the join of the slabs
into one mesh, and the removal of specks; then, outside ``reconstruct``, remeshing (``finish``,
the command's default edge length) for comparison.

    python benchmarks/profile_reconstruct.py [--sizes small phantom ct] [--no-remesh]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

STAGES = {
    "signed distance": "signed_distance",
    "  distance transform (far field)": "distance_transform_edt",
    "  exact distance in the band": "_distance_to_polylines",
    "  inside test (scan lines)": "inside",
    "sub-grid clean-up": "_close_subgrid_features",
    "slab interpolation (PCHIP, active columns)": "_slab_volume",
    "marching cubes (slabs and caps)": "_slab_surface",
    "caps (fields)": "_cap_slabs",
    "join slabs": "_join",
    "drop specks": "_drop_specks",
}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="*", default=["small", "phantom", "ct"])
    parser.add_argument("--no-remesh", action="store_true")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_reconstruct import STACKS, small_stack

    from workbench.surfaces.reconstruct import finish, reconstruct

    reconstruct(small_stack()[0])  # warm-up: imports
    for name in args.sizes:
        document, _ = STACKS[name]()
        profile = cProfile.Profile()
        start = time.perf_counter()
        profile.enable()
        surfaces = reconstruct(document, workers=1)
        profile.disable()
        total = time.perf_counter() - start
        stats = pstats.Stats(profile).stats
        faces = sum(len(s.mesh.faces) for s in surfaces.values())
        print(f"\n{name}: {len(surfaces)} label(s), {len(document.contours)} contours, {faces} triangles; reconstruct {total:.2f} s")
        for stage, function in STAGES.items():
            seconds = sum(entry[3] for key, entry in stats.items() if key[2] == function)
            print(f"  {stage:<44} {seconds:7.2f} s  {100 * seconds / total:5.1f} %")
        if not args.no_remesh:
            start = time.perf_counter()
            for surface in surfaces.values():
                finish(surface)
            print(f"  {'(remesh to twice the pixel size, finish)':<44} {time.perf_counter() - start:7.2f} s")


if __name__ == "__main__":
    main()
