"""The ring MMS meshes, level by level: cells, quality, coordinate checksum, and the P0 best
approximation of the exact pressure (the smallest L2 error any cellwise constant pressure
can have on that mesh).

    python docs/results/mms_ring/ring_meshes.py [--size 0.125] [--levels 4]
"""

import argparse

from plexem.experiments.mms_ring import p0_best_approximation
from plexem.mesh.identity import coordinate_checksum
from plexem.mesh.quality import cell_quality
from plexem.mesh.ring import RING_LAYOUTS, ring_arrays, ring_generator


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=float, default=0.125, help="-mesh_size of level 0")
    parser.add_argument("--levels", type=int, default=4, help="-mms_refinements")
    args = parser.parse_args()
    if not args.size > 0 or args.levels < 1:
        parser.error("--size must be positive and --levels at least 1")
    print("| layout | cells | smallest scaled Jacobian | largest aspect ratio | "
          "P0 best approximation of p | checksum |")
    print("|---|---|---|---|---|---|")
    for layout in RING_LAYOUTS:
        for k in range(args.levels):
            points, hexes, _ = ring_arrays(args.size / 2 ** k, layout=layout)
            scaled, aspect = cell_quality(points, hexes)
            print(f"| {ring_generator(layout)} | {len(hexes):,} | {scaled.min():.3f} | "
                  f"{aspect.max():.2f} | {p0_best_approximation(points, hexes):.3e} | "
                  f"{coordinate_checksum(points)[:16]} |")


if __name__ == "__main__":
    main()
