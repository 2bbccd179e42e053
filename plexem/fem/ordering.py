"""A nested-dissection order of a hexahedral mesh's points, for the dof numbering that a
direct solver factorises.

A sparse LU's fill and flops are decided by the elimination order.  MUMPS, as Debian
builds it, has no METIS or SCOTCH ordering: its best, PORD, gives the Q1/P0 u-p Jacobian
of a 16^3 cube 14.7 M factor entries and 1.0e10 flops.  Numbering the dofs in a nested-
dissection order of the mesh and letting MUMPS keep it (the mechanics solver then sets the
PCFactor ordering ``natural``, which PETSc hands to MUMPS as ICNTL(7) = 1, PERM_IN) needs
13.1 M and 7.6e9 there (docs/benchmarks.md, "Mechanics").

The dissection is geometric (recursive coordinate bisection, George 1973): a subdomain's
vertices are split at the median coordinate of its longest extent, and the separator is
the set of vertices on the upper side that share a cell with a vertex on the lower side.
Each side is ordered first (recursively), the separator last.  A cell (its P0 dofs) goes
with the lower side if it has a vertex there, else with the upper side: then it touches
only its side and the separator, so no cell enters a separator.  The order is valid for
any mesh (it is a permutation); whether it beats the solver's own is the mesh's affair:
measured better on the cube, no slower on the cantilever (more flops, fewer entries), worse
on the ring of the MMS (8.5e9 flops against 5.7e9), whose coordinate cuts cross the cells
obliquely.
"""

import numpy as np


def nested_dissection(coords, cell_vertices, leaf=8):
    """The vertices and cells of a mesh in nested-dissection order.

    ``coords``: vertex coordinates (nv x 3); ``cell_vertices``: the vertices of each cell
    (nc x k, local vertex indices).  Returns ``(kind, index)`` as two arrays of length
    nv + nc: kind 0 for a vertex, 1 for a cell, in elimination order.  Subdomains of at
    most ``leaf`` vertices are not dissected further (their vertices first, then their
    cells).
    """
    coords = np.asarray(coords, dtype=float)
    cell_vertices = np.asarray(cell_vertices)
    nv, nc = coords.shape[0], cell_vertices.shape[0]
    side = np.full(nv, -1, dtype=np.int8)  # 0 lower, 1 upper, -1 outside the subdomain
    kinds, indices = [], []

    def emit(verts, cells):
        kinds.extend([np.zeros(len(verts), dtype=np.int8), np.ones(len(cells), dtype=np.int8)])
        indices.extend([verts, cells])

    none = np.zeros(0, dtype=np.int64)
    # An explicit stack (no recursion limit): (split?, verts, cells); a separator is emitted
    # as it is, with no cells.
    stack = [(True, np.arange(nv), np.arange(nc))]
    while stack:
        split, verts, cells = stack.pop()
        if not split or len(verts) <= leaf:
            emit(verts, cells)
            continue
        x = coords[verts]
        axis = int(np.argmax(x.max(axis=0) - x.min(axis=0)))
        values = x[:, axis]
        median = np.partition(values, len(values) // 2)[len(values) // 2]
        upper = values >= median
        if upper.all() or not upper.any():  # all on one coordinate: nothing to split
            emit(verts, cells)
            continue
        side[verts] = upper
        cs = side[cell_vertices[cells]]  # len(cells) x k
        lower_cell = (cs == 0).any(axis=1)
        # Separator: upper vertices of cells that have a lower vertex.
        mark = np.zeros(nv, dtype=bool)
        cut = cell_vertices[cells[lower_cell]]
        mark[cut[side[cut] == 1]] = True
        side[verts] = -1
        sep = verts[mark[verts]]
        lower_v = verts[~upper]
        upper_v = verts[upper & ~mark[verts]]
        # Order: lower side, upper side, separator (the stack pops the last pushed first).
        stack.append((False, sep, none))
        stack.append((True, upper_v, cells[~lower_cell]))
        stack.append((True, lower_v, cells[lower_cell]))
    return np.concatenate(kinds), np.concatenate(indices)


def point_permutation(mesh, leaf=8):
    """The nested-dissection order of ``mesh``'s DMPlex chart (PetscSectionSetPermutation's
    argument: position i holds the chart-relative point laid out i-th): vertices and
    cells as ``nested_dissection`` orders them, then every other point (edges, faces:
    they carry no dofs here)."""
    pstart, pend = mesh.dm.getChart()
    kind, index = nested_dissection(mesh.coordinates, mesh.cell_vertices, leaf)
    points = np.where(kind == 0, index + mesh.vstart, index + mesh.cstart) - pstart
    rest = np.ones(pend - pstart, dtype=bool)
    rest[points] = False
    return np.concatenate([points, np.flatnonzero(rest)]).astype(np.int64)
