"""The ring MMS meshes, level by level: cells, quality, coordinate checksum, and the P0 best
approximation of the exact pressure (the smallest L2 error any cellwise constant pressure
can have on that mesh).

    python docs/results/mms_ring/ring_meshes.py [--size 0.125] [--levels 4]
"""

import argparse

import numpy as np

from plexem.fem.geometry import cell_geometry
from plexem.fem.reference import Quadrature
from plexem.mesh.identity import coordinate_checksum
from plexem.mesh.quality import cell_quality
from plexem.mesh.ring import RING_LAYOUTS, ring_arrays, ring_generator


def p0_best_approximation(points, hexes):
    """||p - Pi_0 p||_L2 for the manufactured pressure x^4 - y^4 - z^4 (3^3 Gauss points)."""
    quad = Quadrature(3)
    _, detj = cell_geometry(points, hexes.astype(np.int32), quad.dphi)
    x = np.einsum("qa,cai->cqi", quad.phi, points[hexes])
    p = x[..., 0] ** 4 - x[..., 1] ** 4 - x[..., 2] ** 4
    w = detj * quad.weights
    mean = (p * w).sum(axis=1) / w.sum(axis=1)
    return float(np.sqrt(((p - mean[:, None]) ** 2 * w).sum()))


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
