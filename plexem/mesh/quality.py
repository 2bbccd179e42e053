"""Hexahedral mesh quality: scaled Jacobian and edge aspect ratio per cell (Verdict's
definitions, the ones ParaView's Mesh Quality filter reports).

- Scaled Jacobian of a cell: the minimum over its 8 corners of det[e1, e2, e3] /
  (|e1| |e2| |e3|), e1..e3 the three edges leaving the corner in right-handed order; 1 for
  a cube, <= 0 for an inverted or degenerate corner.
- Aspect ratio (edge ratio) of a cell: its longest edge over its shortest edge.
"""

import numpy as np

# For each VTK hexahedron vertex, its three neighbours in right-handed order.
HEX_CORNER_EDGES = np.array([
    [1, 3, 4], [2, 0, 5], [3, 1, 6], [0, 2, 7],
    [7, 5, 0], [4, 6, 1], [5, 7, 2], [6, 4, 3],
])
HEX_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                      [0, 4], [1, 5], [2, 6], [3, 7]])


def cell_quality(coordinates, cell_vertices):
    """(scaled Jacobian, aspect ratio) of each cell, two arrays of length ncells."""
    x = coordinates[cell_vertices]  # ncells x 8 x 3
    e = x[:, HEX_CORNER_EDGES, :] - x[:, :, None, :]  # ncells x 8 corners x 3 edges x 3
    det = np.einsum("ckd,ckd->ck", np.cross(e[:, :, 0], e[:, :, 1]), e[:, :, 2])
    lengths = np.linalg.norm(e, axis=-1).prod(axis=-1)
    scaled = (det / lengths).min(axis=1)
    edges = np.linalg.norm(x[:, HEX_EDGES[:, 1]] - x[:, HEX_EDGES[:, 0]], axis=-1)
    return scaled, edges.max(axis=1) / edges.min(axis=1)


def quality_report(mesh):
    """Global min/max of the scaled Jacobian and aspect ratio (collective), as a dict for
    summary.json."""
    from mpi4py import MPI

    if mesh.num_cells:
        sj, ar = cell_quality(mesh.coordinates, mesh.cell_vertices)
        local = np.array([sj.min(), -sj.max(), ar.min(), -ar.max()])
    else:
        local = np.full(4, np.inf)
    mesh.comm.Allreduce(MPI.IN_PLACE, local, op=MPI.MIN)
    return {"scaled_jacobian_min": float(local[0]), "scaled_jacobian_max": float(-local[1]),
            "aspect_ratio_min": float(local[2]), "aspect_ratio_max": float(-local[3]),
            "cells": int(mesh.num_global_cells), "vertices": int(mesh.num_global_vertices)}
