"""The kernel-independent parts of the compiled assembly loops: evaluation of the solution,
the auxiliary fields and the basis at quadrature points, element matrices by blocks, and
their insertion into PETSc matrices.

The loops themselves are templates specialised per kernel by plexem.fem.codegen
(plexem.fem.templates.pointwise for the kernels below, plexem.fem.templates.mixed for the
condensed mixed mechanics).  They never know which law they integrate: they evaluate the
solution and the auxiliary fields at each quadrature point, call the pointwise kernel, and
scatter.

Kernel signatures (PETSc's pointwise convention, all arrays preallocated by the loop):
  residual(u, gu, a, ga, x, k, f0, f1)        f0[c] against phi, f1[c, d] against dphi/dx_d
  jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3)
      g0[c, e]       test value   x trial value
      g1[c, e, d]    test value   x trial d/dx_d
      g2[c, e, d]    test d/dx_d  x trial value
      g3[c, e, d, f] test d/dx_d  x trial d/dx_f
  boundary kernels take the outward unit normal n after x.
  functional(u, gu, a, ga, x, k) -> float
with u (ncomp), gu (ncomp x 3) the solution and its gradient, a (naux), ga (naux x 3) the
auxiliary fields (nodal Q1 aux interpolated, then per-cell aux, then per-point aux; only
the nodal part has gradients), x the physical point, k the constants array.
Kernels must overwrite every entry of their outputs (the loops zero nothing); blocks the
kernel leaves at zero are skipped in the element matrix, which keeps vector problems cheap.

Jacobian loops accumulate an element matrix by component blocks, ``kb[k, l, a, b]`` (test
component k at node a, trial component l at node b; P0 components use node 0 only), and
``active[k, l]`` records which blocks the kernel touched in this element.  They add it to
the matrix in one of these ways (``mode``, ``add_element``):
  INSERT_LOCAL  every row with MatSetValuesLocal (any matrix type; the first assembly,
                which fixes the nonzero pattern);
  INSERT_CSR    rows owned by this rank straight into the values of an assembled AIJ
                matrix (its diagonal block Ad and, in parallel, off-diagonal block Ao),
                positions found by searching the CSR column indices; cells with rows owned
                by other ranks are listed for
  INSERT_GHOST  those rows only, with MatSetValuesLocal (PETSc's stash);
  INSERT_MAP    as INSERT_CSR, through positions found once (``build_insertion_map``: per
                cell and element entry its place in Ad, or -(place in Ao) - 2, or -1 for
                none), so no search and no check per entry.  The map costs 4 bytes per
                element entry, about 0.8 times the matrix's own storage on Q1 hexahedra.
Per local dof the CSR loops read ``rowl`` (row in the owned block, ROW_CONSTRAINED or
ROW_GHOST), ``cold`` (column in Ad, or -1) and ``colo`` (if not in Ad: compressed column in
Ao, COL_CONSTRAINED for a Dirichlet dof, COL_MISSING if in neither block).

Inside the loops, rows of the tabulations and per-cell arrays are taken with
plexem.views.row/row2 and the kernels' array arguments passed through plexem.views.unowned:
numba's own views and the arguments of an inlined function cost an atomic reference
increment and decrement each, at every quadrature point (plexem.views).
"""

import numba
import numpy as np

from plexem.petsc import ADD_VALUES, mat_set_values_local

INSERT_LOCAL, INSERT_CSR, INSERT_GHOST, INSERT_MAP = 0, 1, 2, 3
ROW_CONSTRAINED, ROW_GHOST = -1, -2
COL_CONSTRAINED, COL_MISSING = -1, -2
# Returned by the CSR loops when an entry is not in the matrix's nonzero pattern.
MISSING = -1
# The ``pos`` of loops that insert without a map (read-only, as every map is: one compiled
# signature).
NO_MAP = np.zeros((0, 0), dtype=np.int32)
NO_MAP.flags.writeable = False


@numba.njit(cache=True)
def element_layout(fam, off, stride, ndof):
    """(component, node, point) of each element dof: node 0..7 for Q1 and 0 for P0; point
    is the node for Q1 dofs and 8 (the cell) for P0 dofs, i.e. dofs sharing a point are the
    ones PETSc numbers consecutively."""
    comp = np.zeros(ndof, dtype=np.int64)
    node = np.zeros(ndof, dtype=np.int64)
    point = np.zeros(ndof, dtype=np.int64)
    for k in range(fam.shape[0]):
        if fam[k] == 0:
            for b in range(8):
                j = off[k] + b * stride[k]
                comp[j] = k
                node[j] = b
                point[j] = b
        else:
            comp[off[k]] = k
            point[off[k]] = 8
    return comp, node, point


@numba.njit(cache=True, inline="always")
def _position(xc, phi_q, x):
    """x = the physical point of the reference point with basis values phi_q."""
    for i in range(3):
        s = 0.0
        for b in range(8):
            s += phi_q[b] * xc[b, i]
        x[i] = s


@numba.njit(cache=True, inline="always")
def _gather(dofs, uloc, ue):
    """ue = the element's entries of the local vector uloc."""
    for i in range(dofs.shape[0]):
        ue[i] = uloc[dofs[i]]


@numba.njit(cache=True, inline="always")
def _corners(cv, coords, xc):
    """xc = the coordinates of the cell's 8 vertices."""
    for b in range(8):
        for i in range(3):
            xc[b, i] = coords[cv[b], i]


@numba.njit(cache=True, inline="always")
def _basis_t(phi_q, dphi_q, invj_q, tb):
    """tb[0] = basis values, tb[1 + d] = physical d/dx_d (4 x 8, so loops over trial nodes
    run over contiguous memory)."""
    for b in range(8):
        tb[0, b] = phi_q[b]
        for d in range(3):
            tb[1 + d, b] = (dphi_q[b, 0] * invj_q[0, d] + dphi_q[b, 1] * invj_q[1, d]
                            + dphi_q[b, 2] * invj_q[2, d])


@numba.njit(cache=True, inline="always")
def _point_t(xc, phi_q, dphi_q, invj_q, x, tb):
    """x = physical point and tb the basis table of _basis_t."""
    _position(xc, phi_q, x)
    _basis_t(phi_q, dphi_q, invj_q, tb)


@numba.njit(cache=True, inline="always")
def _solution_t(ue, fam, off, stride, tb, u, gu, value, grad):
    """u (if ``value``) and gu (if ``grad``) at a point from the element values ue and the
    basis table tb.  The loops pass compile-time constants (what the kernel reads), so
    numba drops the parts not asked for."""
    ncomp = fam.shape[0]
    for k in range(ncomp):
        if fam[k] == 0:
            s = 0.0
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
            for b in range(8):
                v = ue[off[k] + b * stride[k]]
                if value:
                    s += tb[0, b] * v
                if grad:
                    g0 += tb[1, b] * v
                    g1 += tb[2, b] * v
                    g2 += tb[3, b] * v
        else:
            s = ue[off[k]]
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
        if value:
            u[k] = s
        if grad:
            gu[k, 0] = g0
            gu[k, 1] = g1
            gu[k, 2] = g2


@numba.njit(cache=True, inline="always")
def _aux_t(c, q, tb, aux_n, aux_c, aux_q, cv, a, ga, value, grad):
    """The auxiliary fields a (if ``value``) and their gradients ga (if ``grad``) at point q
    of cell c: nodal ones interpolated, then per cell, then per point."""
    nn = aux_n.shape[1]
    for k in range(nn):
        s = 0.0
        g0 = 0.0
        g1 = 0.0
        g2 = 0.0
        for b in range(8):
            v = aux_n[cv[b], k]
            if value:
                s += tb[0, b] * v
            if grad:
                g0 += tb[1, b] * v
                g1 += tb[2, b] * v
                g2 += tb[3, b] * v
        if value:
            a[k] = s
        if grad:
            ga[k, 0] = g0
            ga[k, 1] = g1
            ga[k, 2] = g2
    nc = aux_c.shape[1]
    for k in range(nc):
        if value:
            a[nn + k] = aux_c[c, k]
        if grad:
            ga[nn + k, 0] = 0.0
            ga[nn + k, 1] = 0.0
            ga[nn + k, 2] = 0.0
    for k in range(aux_q.shape[2]):
        if value:
            a[nn + nc + k] = aux_q[c, q, k]
        if grad:
            ga[nn + nc + k, 0] = 0.0
            ga[nn + nc + k, 1] = 0.0
            ga[nn + nc + k, 2] = 0.0


@numba.njit(cache=True, inline="always")
def _add_blocks(kb, active, w, fam, tb, g0, g1, g2, g3):
    """kb[k, l] += w * (test basis) G_kl (trial basis) for the blocks with a nonzero G_kl.

    Blocks the kernel leaves at zero cost nothing: a block is zeroed when it first becomes
    active in the element.  Per test node a the coefficients h0 (of the trial value) and
    h1..h3 (of the trial gradient) are formed first, so each entry costs at most four
    multiply-adds.
    """
    ncomp = fam.shape[0]
    for k in range(ncomp):
        qk = fam[k] == 0
        nk = 8 if qk else 1
        for l in range(ncomp):
            ql = fam[l] == 0
            # A P0 test function has no gradient and a P0 trial function none either, so
            # g2 only matters for Q1 tests, g1 for Q1 trials, g3 for Q1 x Q1.
            # Bitwise ors, not short-circuit ones: comparisons without branches.
            val = g0[k, l] != 0.0
            if qk:
                val = val | (g2[k, l, 0] != 0.0) | (g2[k, l, 1] != 0.0) | (g2[k, l, 2] != 0.0)
            grad = False
            if ql:
                grad = (g1[k, l, 0] != 0.0) | (g1[k, l, 1] != 0.0) | (g1[k, l, 2] != 0.0)
                if qk:
                    for d in range(3):
                        grad = (grad | (g3[k, l, d, 0] != 0.0) | (g3[k, l, d, 1] != 0.0)
                                | (g3[k, l, d, 2] != 0.0))
            if not (val or grad):
                continue
            # kb is indexed in full rather than through views of a block or a row, which
            # numba would have to reference-count.
            if not active[k, l]:
                active[k, l] = True
                for a_ in range(nk):
                    for b in range(8):
                        kb[k, l, a_, b] = 0.0
            v0 = w * g0[k, l]
            for a_ in range(nk):
                if qk:
                    p0, p1, p2, p3 = tb[0, a_], tb[1, a_], tb[2, a_], tb[3, a_]
                else:
                    p0, p1, p2, p3 = 1.0, 0.0, 0.0, 0.0
                h0 = 0.0
                if val:
                    h0 = p0 * v0
                    if qk:
                        h0 += w * (p1 * g2[k, l, 0] + p2 * g2[k, l, 1] + p3 * g2[k, l, 2])
                if not ql:
                    kb[k, l, a_, 0] += h0
                    continue
                h1 = 0.0
                h2 = 0.0
                h3 = 0.0
                if grad:
                    h1 = w * (p0 * g1[k, l, 0] + p1 * g3[k, l, 0, 0] + p2 * g3[k, l, 1, 0]
                              + p3 * g3[k, l, 2, 0])
                    h2 = w * (p0 * g1[k, l, 1] + p1 * g3[k, l, 0, 1] + p2 * g3[k, l, 1, 1]
                              + p3 * g3[k, l, 2, 1])
                    h3 = w * (p0 * g1[k, l, 2] + p1 * g3[k, l, 0, 2] + p2 * g3[k, l, 1, 2]
                              + p3 * g3[k, l, 2, 2])
                if val and grad:
                    for b in range(8):
                        kb[k, l, a_, b] += (h0 * tb[0, b] + h1 * tb[1, b] + h2 * tb[2, b]
                                            + h3 * tb[3, b])
                elif grad:
                    for b in range(8):
                        kb[k, l, a_, b] += h1 * tb[1, b] + h2 * tb[2, b] + h3 * tb[3, b]
                else:
                    for b in range(8):
                        kb[k, l, a_, b] += h0 * tb[0, b]


@numba.njit(cache=True, inline="always")
def _expand(kb, active, comp, node, ke):
    """ke = the element matrix of the blocks (zero where no block is active)."""
    ndof = comp.shape[0]
    for i in range(ndof):
        k = comp[i]
        a_ = node[i]
        for j in range(ndof):
            l = comp[j]
            ke[i, j] = kb[k, l, a_, node[j]] if active[k, l] else 0.0


@numba.njit(cache=True, inline="always")
def _search(ja, lo, hi, c):
    """Position of column c in the sorted ja[lo:hi + 1], or -1.

    Independent searches (not chained through previous results) let the processor overlap
    them; on structured meshes their branches repeat from element to element.
    """
    while lo <= hi:
        mid = (lo + hi) >> 1
        v = ja[mid]
        if v < c:
            lo = mid + 1
        elif v > c:
            hi = mid - 1
        else:
            return mid
    return -1


# The insertion of an element matrix, called at the end of every Jacobian element loop of
# the templates with each array through plexem.views.unowned: these functions are inlined,
# and numba would otherwise increment and decrement the reference of each of their twenty
# array arguments per element, which costs as much as the insertion itself.
@numba.njit(cache=True, inline="always")
def _insert_csr(dofs, fam, off, stride, kb, active, comp, node, point, first, rep, rel, rowl,
                cold, colo, ia_d, ja_d, a_d, ia_o, ja_o, a_o):
    """Adds the active blocks of the element rows owned here to the CSR values a_d / a_o;
    returns (ghost_rows, missing): whether the element has rows owned elsewhere, and
    whether an entry is not in the pattern.

    PETSc numbers the dofs of one point (all fields and components at a vertex, or at the
    cell) consecutively and gives the rows of one point the same pattern, so an entry's
    position is searched once per pair of points: rel[block, pa, pb] is where the first
    column of point pb, first[block, pb], sits in the rows of point pa (rep[pa] is one of
    them), relative to the row start; an entry at column c is then at rel + c - first,
    checked against ja, with a plain search where the guess fails (e.g. at constraints).
    Block 0 is Ad, block 1 is Ao; point 8 is the cell (P0 dofs).
    """
    ncomp = fam.shape[0]
    ndof = dofs.shape[0]
    have_o = ia_o.shape[0] > 0
    ghost_rows = False
    missing = False
    for pb in range(9):
        first[0, pb] = -1
        first[1, pb] = -1
        rep[pb] = -1
    for jj in range(ndof):
        dof = dofs[jj]
        pb = point[jj]
        cd = cold[dof]
        co = colo[dof]
        if cd >= 0:
            if first[0, pb] < 0 or cd < first[0, pb]:
                first[0, pb] = cd
        elif co >= 0:
            if first[1, pb] < 0 or co < first[1, pb]:
                first[1, pb] = co
        r = rowl[dof]
        if r >= 0:
            if rep[pb] < 0:
                rep[pb] = r
        elif r == ROW_GHOST:
            ghost_rows = True
    for pa in range(9):
        r = rep[pa]
        if r < 0:
            continue
        for pb in range(9):
            if first[0, pb] >= 0:
                bd = ia_d[r]
                rel[0, pa, pb] = _search(ja_d, bd, ia_d[r + 1] - 1, first[0, pb]) - bd
            if have_o and first[1, pb] >= 0:
                bo = ia_o[r]
                rel[1, pa, pb] = _search(ja_o, bo, ia_o[r + 1] - 1, first[1, pb]) - bo
    for ii in range(ndof):
        r = rowl[dofs[ii]]
        if r < 0:
            continue
        kr = comp[ii]
        na = node[ii]
        pa = point[ii]
        bd = ia_d[r]
        ed = ia_d[r + 1]
        bo = 0
        eo = 0
        if have_o:
            bo = ia_o[r]
            eo = ia_o[r + 1]
        for lc in range(ncomp):
            if not active[kr, lc]:
                continue
            for b in range(8 if fam[lc] == 0 else 1):
                jj = off[lc] + b * stride[lc]
                dof = dofs[jj]
                pb = point[jj]
                v = kb[kr, lc, na, b]
                cd = cold[dof]
                if cd >= 0:
                    p = bd + rel[0, pa, pb] + cd - first[0, pb]
                    if p < bd or p >= ed or ja_d[p] != cd:
                        p = _search(ja_d, bd, ed - 1, cd)
                    if p >= 0:
                        a_d[p] += v
                    else:
                        missing = True
                    continue
                co = colo[dof]
                if co >= 0 and have_o:
                    p = bo + rel[1, pa, pb] + co - first[1, pb]
                    if p < bo or p >= eo or ja_o[p] != co:
                        p = _search(ja_o, bo, eo - 1, co)
                    if p >= 0:
                        a_o[p] += v
                    else:
                        missing = True
                elif co != COL_CONSTRAINED:
                    missing = True
    return ghost_rows, missing


@numba.njit(cache=True, inline="always")
def _insert_map(maprow, dofs, kb, active, comp, node, rowl, a_d, a_o, pos):
    """Adds the element's active blocks through the positions of row ``maprow`` of ``pos``
    (rows owned elsewhere are -1 there); returns whether the element has such rows."""
    ndof = dofs.shape[0]
    ghost_rows = False
    for jj in range(ndof):
        if rowl[dofs[jj]] == ROW_GHOST:
            ghost_rows = True
    e = 0
    for ii in range(ndof):
        kr = comp[ii]
        na = node[ii]
        for jj in range(ndof):
            p = pos[maprow, e]
            e += 1
            lc = comp[jj]
            if p == -1 or not active[kr, lc]:
                continue
            v = kb[kr, lc, na, node[jj]]
            if p >= 0:
                a_d[p] += v
            else:
                a_o[-p - 2] += v
    return ghost_rows


# Not inlined: one compiled copy serves every Jacobian loop (numba compiles an inlined one
# into each, which the first run of each law pays for); add_element inlines its fast path.
@numba.njit(cache=True)
def insert_element(mode, mat, element, maprow, out, dofs, fam, off, stride, kb, active, comp,
                   node, point, ke, rows, first, rep, rel, rowl, cold, colo, ia_d, ja_d, a_d,
                   ia_o, ja_o, a_o, ghost, pos):
    """Adds the element matrix of blocks ``kb`` (``active``) of the element ``element`` as
    ``mode`` says (module doc; INSERT_MAP is add_element's own) and returns the loop's new
    ``out``: INSERT_CSR counts the elements with rows owned elsewhere, listed in ``ghost``,
    and returns MISSING for an entry outside the pattern; INSERT_LOCAL and INSERT_GHOST
    expand the blocks into ``ke`` and or the MatSetValuesLocal error codes (``rows``:
    scratch)."""
    if mode == INSERT_CSR:
        ghost_rows, missing = _insert_csr(dofs, fam, off, stride, kb, active, comp, node,
                                          point, first, rep, rel, rowl, cold, colo, ia_d, ja_d,
                                          a_d, ia_o, ja_o, a_o)
        if missing:
            return MISSING
        if ghost_rows:
            ghost[out] = element
            out += 1
        return out
    _expand(kb, active, comp, node, ke)
    ndof = dofs.shape[0]
    for i in range(ndof):
        ok = mode == INSERT_LOCAL or rowl[dofs[i]] == ROW_GHOST
        rows[i] = dofs[i] if ok else -1
    return out | mat_set_values_local(mat, ndof, rows.ctypes, ndof, dofs.ctypes, ke.ctypes,
                                      ADD_VALUES)


@numba.njit(cache=True, inline="always")
def add_element(mode, mat, element, maprow, out, dofs, fam, off, stride, kb, active, comp, node,
                point, ke, rows, first, rep, rel, rowl, cold, colo, ia_d, ja_d, a_d, ia_o, ja_o,
                a_o, ghost, pos):
    """Adds the element matrix as ``mode`` says: INSERT_MAP (every assembly after the first;
    row ``maprow`` of the insertion map ``pos``, which holds every entry) here, inlined into
    the loop, the other modes through insert_element; returns the loop's new ``out``."""
    if mode == INSERT_MAP:
        if _insert_map(maprow, dofs, kb, active, comp, node, rowl, a_d, a_o, pos):
            ghost[out] = element
            out += 1
        return out
    return insert_element(mode, mat, element, maprow, out, dofs, fam, off, stride, kb, active,
                          comp, node, point, ke, rows, first, rep, rel, rowl, cold, colo, ia_d,
                          ja_d, a_d, ia_o, ja_o, a_o, ghost, pos)


@numba.njit(cache=True)
def build_insertion_map(cells, cell_dofs, rowl, cold, colo, ia_d, ja_d, ia_o, ja_o, pos):
    """pos[ci, i * ndof + j] = where entry (i, j) of the element matrix of cells[ci] goes
    (module doc, INSERT_MAP); returns MISSING if an entry of an owned row is not in the
    pattern (pos is then incomplete), else 0."""
    ndof = cell_dofs.shape[1]
    have_o = ia_o.shape[0] > 0
    for ci in range(cells.shape[0]):
        dofs = cell_dofs[cells[ci]]
        for i in range(ndof):
            r = rowl[dofs[i]]
            for j in range(ndof):
                e = i * ndof + j
                pos[ci, e] = -1
                if r < 0:
                    continue
                cd = cold[dofs[j]]
                co = colo[dofs[j]]
                if cd >= 0:
                    p = _search(ja_d, ia_d[r], ia_d[r + 1] - 1, cd)
                    if p < 0:
                        return MISSING
                    pos[ci, e] = p
                elif co >= 0 and have_o:
                    p = _search(ja_o, ia_o[r], ia_o[r + 1] - 1, co)
                    if p < 0:
                        return MISSING
                    pos[ci, e] = -p - 2
                elif co != COL_CONSTRAINED:
                    return MISSING
    return 0


@numba.njit(cache=True)
def add_diagonal_csr(rows, vals, rowl, cold, ia, ja, a):
    """a[row, row] += vals for the local dofs ``rows`` owned here (others are skipped);
    returns MISSING if a diagonal entry is not in the pattern, else 0."""
    for t in range(rows.shape[0]):
        dof = rows[t]
        r = rowl[dof]
        if r < 0:
            continue
        p = _search(ja, ia[r], ia[r + 1] - 1, cold[dof])
        if p < 0:
            return MISSING
        a[p] += vals[t]
    return 0


@numba.njit(cache=True, inline="always")
def _jacobian_scratch(ncomp, ndof, naux, mode, idx_dtype):
    """Work arrays of the Jacobian loops (ke and rows only where MatSetValuesLocal is used)."""
    nd = 1 if mode == INSERT_CSR else ndof
    return (np.empty(ndof), np.empty((ncomp, ncomp, 8, 8)),
            np.zeros((ncomp, ncomp), dtype=np.bool_), np.empty((nd, nd)),
            np.empty(ndof, dtype=idx_dtype), np.empty((2, 9), dtype=np.int64),
            np.empty(9, dtype=np.int64), np.zeros((2, 9, 9), dtype=np.int64), np.empty((8, 3)),
            np.empty((4, 8)), np.empty(3), np.empty(ncomp), np.empty((ncomp, 3)),
            np.empty(naux), np.empty((naux, 3)), np.zeros((ncomp, ncomp)),
            np.zeros((ncomp, ncomp, 3)), np.zeros((ncomp, ncomp, 3)),
            np.zeros((ncomp, ncomp, 3, 3)))


@numba.njit(cache=True, inline="always")
def _evaluate(c, q, ue, fam, off, stride, phi_q, gphi, aux_n, aux_c, aux_q, cv, u, gu, a, ga):
    """Solution and aux at point q of cell c (gphi: physical basis gradients)."""
    ncomp = fam.shape[0]
    for k in range(ncomp):
        if fam[k] == 0:
            s = 0.0
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
            for b in range(8):
                v = ue[off[k] + b * stride[k]]
                s += phi_q[b] * v
                g0 += gphi[b, 0] * v
                g1 += gphi[b, 1] * v
                g2 += gphi[b, 2] * v
            u[k] = s
            gu[k, 0] = g0
            gu[k, 1] = g1
            gu[k, 2] = g2
        else:
            u[k] = ue[off[k]]
            gu[k, 0] = 0.0
            gu[k, 1] = 0.0
            gu[k, 2] = 0.0
    nn = aux_n.shape[1]
    for k in range(nn):
        s = 0.0
        g0 = 0.0
        g1 = 0.0
        g2 = 0.0
        for b in range(8):
            v = aux_n[cv[b], k]
            s += phi_q[b] * v
            g0 += gphi[b, 0] * v
            g1 += gphi[b, 1] * v
            g2 += gphi[b, 2] * v
        a[k] = s
        ga[k, 0] = g0
        ga[k, 1] = g1
        ga[k, 2] = g2
    nc = aux_c.shape[1]
    for k in range(nc):
        a[nn + k] = aux_c[c, k]
        ga[nn + k, 0] = 0.0
        ga[nn + k, 1] = 0.0
        ga[nn + k, 2] = 0.0
    for k in range(aux_q.shape[2]):
        a[nn + nc + k] = aux_q[c, q, k]
        ga[nn + nc + k, 0] = 0.0
        ga[nn + nc + k, 1] = 0.0
        ga[nn + nc + k, 2] = 0.0


@numba.njit(cache=True, inline="always")
def _point(xc, phi_q, gphi, dphi_q, invj_q, x):
    """x = the physical point and gphi[b, d] = d phi_b/dx_d at one reference point."""
    for i in range(3):
        s = 0.0
        for b in range(8):
            s += phi_q[b] * xc[b, i]
        x[i] = s
    for b in range(8):
        for d in range(3):
            gphi[b, d] = (dphi_q[b, 0] * invj_q[0, d] + dphi_q[b, 1] * invj_q[1, d]
                          + dphi_q[b, 2] * invj_q[2, d])


@numba.njit(cache=True, inline="always")
def _add_residual(re, w, fam, off, stride, phi_q, gphi, f0, f1):
    """re += w (f0 phi + f1 . grad phi) for every component (P0 ones: w f0)."""
    for k in range(fam.shape[0]):
        if fam[k] == 0:
            for b in range(8):
                re[off[k] + b * stride[k]] += w * (phi_q[b] * f0[k] + gphi[b, 0] * f1[k, 0]
                                                   + gphi[b, 1] * f1[k, 1]
                                                   + gphi[b, 2] * f1[k, 2])
        else:
            re[off[k]] += w * f0[k]


@numba.njit(cache=True, inline="always")
def _fields_at(c, q, ue, fam, off, stride, tb, aux_n, aux_c, aux_q, cv, u, gu, a, ga):
    """u, grad u and the auxiliary fields at point q of cell c; not the auxiliary fields'
    gradients (for kernels that take none: with nodal fibres that is 240 of the point's
    multiply-adds in the mechanics)."""
    _solution_t(ue, fam, off, stride, tb, u, gu, True, True)
    _aux_t(c, q, tb, aux_n, aux_c, aux_q, cv, a, ga, True, False)


# Public names of the per-point steps, for code that builds its own loops from them
# (scaling/assembly_alternatives.py).
point_geometry = _point
point_values = _evaluate
