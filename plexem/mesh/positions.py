"""Rows of one point set in another, matched by position: how what one run or partition
wrote (checkpoints, XDMF series) is read back on another partition of the same mesh, and how
a mesh finds its refinement's vertices (plexem.mesh.transfer)."""

import numpy as np


def rows_by_position(stored, points, scale=None):
    """Row of ``stored`` (n x 3) holding each of ``points`` (m x 3), -1 where none does.
    Coordinates are compared rounded to 1e-9 of ``scale`` (default: the largest stored
    coordinate, at least 1)."""
    stored = np.asarray(stored, dtype=float).reshape(-1, 3)
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if scale is None:
        scale = max(1.0, float(np.abs(stored).max()) if len(stored) else 1.0)
    rows = np.full(len(points), -1, dtype=np.int64)
    if not len(stored) or not len(points):
        return rows
    ks = np.rint(stored / (1e-9 * scale)).astype(np.int64)
    kp = np.rint(points / (1e-9 * scale)).astype(np.int64)
    order = np.lexsort(ks.T[::-1])
    # Lexicographic search through a structured view of the three int64 columns.
    dtype = np.dtype([("x", np.int64), ("y", np.int64), ("z", np.int64)])
    sv = np.ascontiguousarray(ks[order]).view(dtype).ravel()
    pv = np.ascontiguousarray(kp).view(dtype).ravel()
    pos = np.minimum(np.searchsorted(sv, pv), len(sv) - 1)
    hit = sv[pos] == pv
    rows[hit] = order[pos[hit]]
    return rows
