"""Q1 and P0 fields between a mesh and its regular refinement (plexem.mesh.refine), rank by
rank: what lets the EP run on a finer mesh than the mechanics (-coupling_ep_refine).

DMPlex's regular refinement splits each hexahedron into 8, places the new vertices at the
midpoints of edges, faces and cells, and keeps every fine cell on the rank of its parent.  So
each rank holds, for each of its coarse cells, the fine vertices at the 27 reference points
{-1, 0, 1}^3 of that cell, and the Q1 interpolation of a coarse field at such a vertex is
the mean of the coarse values at the corners of the edge, face or cell it was made from.
The fine vertices are found by position (the trilinear image of those reference points,
which is where the refinement puts them on a mesh whose boundary is not snapped onto a
curved surface), so no numbering convention of the refinement is assumed, and a fine mesh
that is not such a refinement is refused.

- ``prolong``: coarse vertex values -> fine vertex values (the coarse Q1 interpolant: on a
  fine cell it is the coarse trilinear field itself, so the fine gradients at the fine Gauss
  points are the coarse ones there);
- ``inject``: fine vertex values -> coarse vertex values (the coarse vertices are fine ones);
- ``cell_values``: coarse cell values -> fine cells (the parent's value), and
  ``restrict_cells`` back (a fine cell's value to its parent).
"""

import numpy as np

from plexem.fem.reference import XI_NODES
from plexem.mesh.core import MeshError
from plexem.mesh.positions import rows_by_position

# The 27 reference points {-1, 0, 1}^3 of a hexahedron and the Q1 weights of its 8 corners
# there (XI_NODES order, that of Mesh.cell_vertices).
_POINTS = np.array([[a, b, c] for c in (-1, 0, 1) for b in (-1, 0, 1) for a in (-1, 0, 1)],
                   dtype=float)
_WEIGHTS = np.prod((1.0 + _POINTS[:, None, :] * XI_NODES[None, :, :]) / 2.0, axis=2)
_CORNERS = np.array([int(np.flatnonzero((_POINTS == xi).all(axis=1))[0]) for xi in XI_NODES])
_CENTRE = int(np.flatnonzero((_POINTS == 0).all(axis=1))[0])


class RefinementTransfer:
    """Transfers between ``coarse`` and ``fine`` = refine_mesh(coarse, 1) on every rank
    (the module docstring)."""

    def __init__(self, coarse, fine):
        if coarse.comm.size != fine.comm.size:
            raise MeshError("refinement transfer: the meshes live on different communicators")
        self.coarse, self.fine = coarse, fine
        corners = coarse.coordinates[coarse.cell_vertices]  # ncells x 8 x 3
        points = np.einsum("pk,ckd->cpd", _WEIGHTS, corners)  # ncells x 27 x 3
        rows = rows_by_position(fine.coordinates, points.reshape(-1, 3))
        rows = rows.reshape(coarse.num_cells, 27)
        found, first = np.unique(rows[rows >= 0], return_index=True)
        flat = np.flatnonzero((rows >= 0).ravel())[first]
        bad = int((rows < 0).sum()) + (fine.num_vertices - len(found))
        if coarse.comm.allreduce(bad):
            raise MeshError(f"{fine.name} is not the regular refinement of {coarse.name} on "
                            "every rank (its vertices are not at the midpoints of the coarse "
                            "edges, faces and cells): -coupling_ep_refine needs a mesh whose "
                            "refinement is not snapped onto curved surfaces")
        cell, point = flat // 27, flat % 27
        # Per fine vertex: the 8 coarse vertices and weights of its Q1 interpolation.
        self._vertices = coarse.cell_vertices[cell]
        self._weights = _WEIGHTS[point]
        self._inject = np.full(coarse.num_vertices, -1, dtype=np.int64)
        for k, p in enumerate(_CORNERS):
            self._inject[coarse.cell_vertices[:, k]] = rows[:, p]
        # A fine cell's parent: the coarse cell whose centre is one of its vertices.
        centre_of = np.full(fine.num_vertices, -1, dtype=np.int64)
        centre_of[rows[:, _CENTRE]] = np.arange(coarse.num_cells)
        parents = centre_of[fine.cell_vertices]
        if fine.num_cells and not ((parents >= 0).sum(axis=1) == 1).all():
            raise MeshError(f"{fine.name}: a cell does not hold exactly one coarse cell centre")
        self.parent = parents.max(axis=1) if fine.num_cells else np.zeros(0, dtype=np.int64)

    def prolong(self, values):
        """Coarse vertex values (ncoarse or ncoarse x k) at the fine vertices."""
        values = np.asarray(values, dtype=float)
        out = np.einsum("fk,fk...->f...", self._weights, values[self._vertices])
        return np.ascontiguousarray(out)

    def inject(self, values):
        """Fine vertex values (nfine or nfine x k) at the coarse vertices."""
        return np.ascontiguousarray(np.asarray(values)[self._inject])

    def cell_values(self, values):
        """Coarse cell values (ncoarse or ncoarse x k) on the fine cells."""
        return np.ascontiguousarray(np.asarray(values)[self.parent])

    def restrict_cells(self, values):
        """Fine cell values that are constant on each parent back to the coarse cells."""
        values = np.asarray(values)
        out = np.empty((self.coarse.num_cells,) + values.shape[1:], dtype=values.dtype)
        out[self.parent] = values
        return out
