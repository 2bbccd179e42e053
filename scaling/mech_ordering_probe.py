"""What a sparse direct factorisation of the mechanics Jacobian costs, under MUMPS' own
ordering and under a geometric nested dissection (a diagnostic, not a test):

    python scaling/mech_ordering_probe.py -n 16 [-factor lu|cholesky] [-pressure_after last]

The Jacobian of mech_linear_probe.py's state (the active cube's exact solution plus 1e-6
noise) is factorised by MUMPS twice: with MUMPS' choice of ordering (PORD in Debian, which
has neither METIS nor SCOTCH), and permuted into a nested-dissection order handed to MUMPS
as the pivot order (ICNTL(7) = 1, through PETSc's "natural" ordering of the permuted
matrix).  The dissection bisects the vertices by coordinate along the longest extent,
separators (left vertices with a right neighbour) last; each cell's pressure follows the
``-pressure_after`` (last | first) of its vertices, so that it is never eliminated before
a displacement it couples to (its diagonal is zero).  Printed: set-up seconds, MUMPS'
estimated flops (RINFOG(3)), entries in the factors (INFOG(29)), delayed pivots (INFOG(13)).
"""

import sys
import time

import numpy as np

from plexem.petsc import init

PETSc = init(sys.argv)

from mech_linear_probe import probe_state  # noqa: E402

from plexem import options  # noqa: E402


def vertex_adjacency(cell_vertices, nv):
    rows = np.repeat(cell_vertices, 8, axis=1).ravel().astype(np.int64)
    cols = np.tile(cell_vertices, (1, 8)).ravel()
    key = np.unique(rows * nv + cols)
    return np.searchsorted(key // nv, np.arange(nv + 1)), key % nv


def nested_dissection(coords, cell_vertices, leaf=64):
    """Vertex elimination order: recursive coordinate bisection, separators last."""
    nv = len(coords)
    ptr, nbr = vertex_adjacency(cell_vertices, nv)
    right_of = np.full(nv, -1)  # the split whose right part holds the vertex
    order = []
    stack = [("split", np.arange(nv))]
    split = 0
    while stack:  # depth first: left part, right part, then the separator
        kind, verts = stack.pop()
        if kind == "emit" or len(verts) <= leaf:
            order.extend(verts.tolist())
            continue
        x = coords[verts]
        axis = np.argmax(x.max(axis=0) - x.min(axis=0))
        left = x[:, axis] < np.median(x[:, axis])
        split += 1
        right_of[verts[~left]] = split
        lv = verts[left]
        sep = np.array([(right_of[nbr[ptr[v]:ptr[v + 1]]] == split).any() for v in lv],
                       dtype=bool)
        stack += [("emit", lv[sep]), ("split", verts[~left]), ("split", lv[~sep])]
    return np.array(order)


def factorise(mat, factor, ordering=None):
    ksp = PETSc.KSP().create(comm=mat.comm)
    ksp.setOperators(mat)
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType(factor)
    pc.setFactorSolverType("mumps")
    if ordering:
        pc.setFactorOrdering(ordering)
    t = time.perf_counter()
    pc.setUp()
    seconds = time.perf_counter() - t
    f = pc.getFactorMatrix()
    return seconds, f.getMumpsRinfog(3), f.getMumpsInfog(29), f.getMumpsInfog(13)


def main():
    n = options.get_int("n", 16, minimum=2)
    factor = options.get_string("factor", "lu", choices=("lu", "cholesky"))
    after = options.get_string("pressure_after", "last", choices=("last", "first"))
    if PETSc.COMM_WORLD.getSize() != 1:
        raise SystemExit("mech_ordering_probe.py runs on one rank")
    ms = probe_state(n, -0.1, 1e-6, 0.0)
    mesh, space = ms.mesh, ms.space
    lg = np.asarray(space.dm.getLGMap().getIndices())
    size = ms.matrix.getSize()[0]
    vorder = nested_dissection(mesh.coordinates, mesh.cell_vertices)
    vpos = np.empty(len(vorder))
    vpos[vorder] = np.arange(len(vorder))
    key = np.full(size, -1.0)
    off = space.field_offsets(0)
    for d in range(3):
        g = lg[off + d]
        key[g[g >= 0]] = 3 * vpos[g >= 0] + 0.1 * d
    cell_pos = vpos[mesh.cell_vertices]
    cell_pos = cell_pos.max(axis=1) if after == "last" else cell_pos.min(axis=1)
    key[lg[space.field_offsets(1)]] = 3 * cell_pos + 0.5
    perm = PETSc.IS().createGeneral(np.argsort(key, kind="stable").astype(PETSc.IntType),
                                    comm=PETSc.COMM_SELF)
    permuted = ms.matrix.createSubMatrix(perm, perm)
    for name, mat, ordering in (("MUMPS' ordering", ms.matrix, None),
                                ("nested dissection", permuted, "natural")):
        s, flops, entries, delayed = factorise(mat, factor, ordering)
        PETSc.Sys.Print(f"n {n}, {factor}, {name}: set-up {s:.3f} s, {flops:.3g} flops, "
                        f"{entries} entries in the factors, {delayed} delayed pivots")


if __name__ == "__main__":
    main()
