"""Geometric multigrid with cell-Vanka smoothing on the mechanics Jacobian (a diagnostic, not
a benchmark of record; scaling/README.md, "Session 11", has its figures):

    python scaling/mech_gmg_probe.py cube|beam [-levels 3] [-gamma 100] [-g_* PETSc options]

Solves the 16^3 active cube or the cantilever of bench_mech.py (110 x 11 x 11), assembles
the Jacobian J at the converged state and solves J x = b (b random) with FGMRES
preconditioned by PCMG built from PETSc's own pieces, on one rank:

- coarse boxes of half the cells per direction (cube 16^3, 8^3, 4^3; cantilever 110 x 11 x
  11, 55 x 6 x 6, 28 x 3 x 3, which are not nested), with the same boundary conditions;
- interpolation: trilinear for the Q1 displacement (a fine vertex takes the values of the
  coarse cell it lies in), injection for the P0 pressure (a fine cell takes the value of
  the coarse cell holding its centroid), checked on a trilinear field it must reproduce;
  Galerkin coarse operators (``-g_pc_mg_galerkin``);
- smoothers: PCASM with one subdomain per cell of the level's mesh (its 8 vertices'
  displacement dofs and its pressure: the classical cell-Vanka patch of Q1/P0), each
  solved exactly (``-g_mg_levels_sub_pc_type svd``: PETSc's own LU meets the zero pressure
  pivot), applied multiplicatively (``-g_mg_levels_pc_asm_local_type multiplicative``) or
  additively (the default of PCASM); MUMPS LU on the coarsest level.

``-gamma g`` applies the multigrid to the augmented-Lagrangian transform of J instead
(mech_factor_probe.py's ``-al``: T J = [A + g B^T W B, B^T; B, 0], W the inverse P0 mass,
right-hand side T b; the same solution): the displacement block of J is indefinite at
these states (the spherical rest stress), which the patch solves cannot survive.
Printed: the set-up seconds, FGMRES iterations to 1e-4 and 1e-8 (of the transformed
residual), seconds per iteration, and the true relative residual of J x = b at the end.

PCASM's many small blocks are slow; what a compiled smoother would cost is measured apart:
one multiplicative cell-Vanka sweep over the finest level (``vanka_sweep``, numba: per
cell, the patch rows' residual from the CSR matrix, the patch's dense inverse, the
update), the extraction and inversion of its patch matrices, and one MatMult of the
finest operator (minimum of 5).
"""

import sys
import time

import numba
import numpy as np

from plexem.petsc import init

PETSc = init(sys.argv)

from mech_factor_probe import (  # noqa: E402
    converged_solver,
    inverse_pressure_mass,
    iterations_to,
    monitored_solve,
)

from plexem import options  # noqa: E402
from plexem.mesh.build import create_box  # noqa: E402
from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver  # noqa: E402

FACES = {"cube": [(16, 16, 16), (8, 8, 8), (4, 4, 4), (2, 2, 2)],
         "beam": [(110, 11, 11), (55, 6, 6), (28, 3, 3), (14, 2, 2)]}
UPPER = {"cube": (1.0, 1.0, 1.0), "beam": (10.0, 1.0, 1.0)}
DEFAULTS = {"g_ksp_type": "fgmres", "g_ksp_rtol": 1e-8, "g_ksp_max_it": 100,
            "g_ksp_gmres_restart": 100, "g_pc_mg_galerkin": "both",
            "g_mg_levels_ksp_type": "richardson", "g_mg_levels_ksp_max_it": 2,
            "g_mg_levels_pc_type": "asm", "g_mg_levels_pc_asm_local_type": "multiplicative",
            "g_mg_levels_sub_ksp_type": "preonly", "g_mg_levels_sub_pc_type": "svd",
            "g_mg_coarse_pc_type": "lu", "g_mg_coarse_pc_factor_mat_solver_type": "mumps"}


def coarse_space(which, faces):
    """The mechanics space of the bench's problem on a box of ``faces`` cells."""
    mesh = create_box(faces, (0, 0, 0), UPPER[which])
    frames = np.tile(np.r_[1.0, 0, 0, 0, 1, 0, 0, 0, 1], (mesh.num_cells, 1))
    if which == "beam":
        bcs = [BoundaryCondition("dirichlet", "xmin"),
               BoundaryCondition("pressure", "zmin", 0.004)]
        ms = MechanicsSolver(mesh, frames, bcs, material="guccione", active="none",
                             material_values={"C": 2.0, "bf": 8.0, "bt": 2.0, "bfs": 4.0})
    else:
        ms = MechanicsSolver(mesh, frames, [BoundaryCondition("normal", lab)
                                            for lab in ("xmin", "ymin", "zmin")])
    return ms.space


class Level:
    """A space with its global dof numbers (-1: constrained) per vertex component and per
    cell pressure."""

    def __init__(self, space, faces, upper):
        self.space, self.mesh = space, space.mesh
        self.h = np.asarray(upper, dtype=float) / np.asarray(faces)
        self.faces = np.asarray(faces)
        lg = np.asarray(space.dm.getLGMap().getIndices())
        self.lg = lg
        self.size = space.create_global_vec().getSize()
        self.displacement = lg[space.field_offsets(0)[:, None] + np.arange(3)]  # nverts x 3
        self.pressure = lg[space.field_offsets(1)]  # ncells
        self.centroids = self.mesh.coordinates[self.mesh.cell_vertices].mean(axis=1)

    def cell_patches(self):
        """Per cell, the sorted global dofs of its Vanka patch."""
        dofs = self.lg[self.space.cell_dofs]
        return [PETSc.IS().createGeneral(np.sort(r[r >= 0]).astype(PETSc.IntType))
                for r in dofs]

    def grid_index(self, points, cells):
        """Box-grid indices of ``points``: of the cell holding each (cells) or of the
        vertex at each (not cells)."""
        s = points / self.h
        if cells:
            return np.minimum(np.floor(s + 1e-12).astype(int), self.faces - 1)
        return np.rint(s).astype(int)


def interpolation(fine, coarse):
    """The fine x coarse AIJ interpolation: trilinear Q1, P0 injection."""
    xc = coarse.mesh.coordinates
    vertex = -np.ones(tuple(coarse.faces + 1), dtype=np.int64)
    vertex[tuple(coarse.grid_index(xc, cells=False).T)] = np.arange(len(xc))
    cell = -np.ones(tuple(coarse.faces), dtype=np.int64)
    cell[tuple(coarse.grid_index(coarse.centroids, cells=True).T)] = \
        np.arange(len(coarse.centroids))
    xf = fine.mesh.coordinates
    base = coarse.grid_index(xf, cells=True)
    t = xf / coarse.h - base
    rows, cols, vals = [], [], []
    for corner in range(8):
        o = np.array([(corner >> k) & 1 for k in range(3)])
        w = np.prod(np.where(o == 1, t, 1 - t), axis=1)
        cv = vertex[tuple((base + o).T)]
        r, c = fine.displacement, coarse.displacement[cv]
        keep = (r >= 0) & (c >= 0) & (w[:, None] > 1e-14)
        rows.append(r[keep])
        cols.append(c[keep])
        vals.append(np.broadcast_to(w[:, None], r.shape)[keep])
    rows.append(fine.pressure)
    cols.append(coarse.pressure[cell[tuple(coarse.grid_index(fine.centroids, cells=True).T)]])
    vals.append(np.ones(len(fine.pressure)))
    rows, cols, vals = (np.concatenate(a) for a in (rows, cols, vals))
    order = np.lexsort((cols, rows))
    rows, cols, vals = rows[order], cols[order], vals[order]
    ia = np.searchsorted(rows, np.arange(fine.size + 1)).astype(PETSc.IntType)
    return PETSc.Mat().createAIJ((fine.size, coarse.size),
                                 csr=(ia, cols.astype(PETSc.IntType), vals))


# Trilinear displacement fields that vanish where each problem constrains them (the cube's
# rollers: u_x at x = 0, u_y at y = 0, u_z at z = 0; the cantilever: u at x = 0).
TRILINEAR = {
    "cube": lambda x, y, z: (x * (1 + 2 * y), y * (3 - z), z * (1 + x)),
    "beam": lambda x, y, z: (x * (1 + 2 * y), x * (3 - z), x * (1 + y * z)),
}


def interpolation_error(which, fine, coarse, interp):
    """max |P u_c - u_f| over the free displacement dofs of TRILINEAR[which]: 0 up to
    rounding for a correct interpolation."""
    def nodal(level):
        field = np.stack(TRILINEAR[which](*level.mesh.coordinates.T), axis=1)
        vec = PETSc.Vec().createSeq(level.size)
        vec.zeroEntries()
        free = level.displacement >= 0
        vec.setValues(level.displacement[free].astype(PETSc.IntType), field[free])
        vec.assemble()
        return vec, level.displacement[free]
    uc, _ = nodal(coarse)
    uf, rows = nodal(fine)
    out = uf.duplicate()
    interp.mult(uc, out)
    return float(np.abs((out - uf).getArray()[rows]).max())


def augmented(ms, jac, rhs, gamma):
    """(T J, T b) of the module doc."""
    isp = ms.is_pressure
    rows = jac.createSubMatrix(isp, PETSc.IS().createStride(jac.getSize()[0], 0, 1))
    w, wmat = inverse_pressure_mass(ms)
    out = jac.copy()
    out.axpy(gamma, wmat.PtAP(rows), structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
    bp = rhs.getSubVector(isp)
    w.pointwiseMult(w, bp)
    rhs.restoreSubVector(isp, bp)
    trhs = rhs.duplicate()
    rows.multTranspose(w, trhs)
    trhs.aypx(gamma, rhs)
    return out, trhs


@numba.njit(cache=True)
def patch_matrices(ia, ja, a, patches, out):
    """out[c] = the dense patch matrix of cell c (rows and columns ``patches[c]``, -1
    padded: identity there)."""
    n = patches.shape[1]
    for c in range(patches.shape[0]):
        for i in range(n):
            for j in range(n):
                out[c, i, j] = 0.0
            r = patches[c, i]
            if r < 0:
                out[c, i, i] = 1.0
                continue
            for k in range(ia[r], ia[r + 1]):
                col = ja[k]
                for j in range(n):
                    if patches[c, j] == col:
                        out[c, i, j] = a[k]


@numba.njit(cache=True)
def vanka_sweep(ia, ja, a, patches, inverses, b, x):
    """One multiplicative sweep: for each cell, x[patch] += inverse (b - A x)[patch]."""
    n = patches.shape[1]
    r = np.zeros(n)
    for c in range(patches.shape[0]):
        for i in range(n):
            row = patches[c, i]
            if row < 0:
                r[i] = 0.0
                continue
            s = b[row]
            for k in range(ia[row], ia[row + 1]):
                s -= a[k] * x[ja[k]]
            r[i] = s
        for i in range(n):
            row = patches[c, i]
            if row < 0:
                continue
            d = 0.0
            for j in range(n):
                d += inverses[c, i, j] * r[j]
            x[row] += d


def time_compiled_smoother(level, op):
    """Seconds of one compiled Vanka sweep, of the patch set-up, and of one MatMult."""
    dofs = level.lg[level.space.cell_dofs]
    patches = np.where(dofs >= 0, dofs, -1).astype(np.int64)
    ia, ja, a = op.getValuesCSR()
    blocks = np.empty((len(patches), patches.shape[1], patches.shape[1]))
    x, b = op.createVecs()
    b.getArray()[:] = 1.0
    xa, ba = x.getArray(), b.getArray(readonly=True)

    def best(f):
        ts = []
        for _ in range(5):
            t = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t)
        return min(ts)

    def inverses():
        patch_matrices(ia, ja, a, patches, blocks)
        return np.linalg.inv(blocks)

    inv = inverses()
    vanka_sweep(ia, ja, a, patches, inv, ba, xa)  # compile
    setup = best(inverses)
    sweep = best(lambda: vanka_sweep(ia, ja, a, patches, inv, ba, xa))
    mult = best(lambda: op.mult(b, x))
    PETSc.Sys.Print(f"compiled multiplicative Vanka on the finest level ({len(patches)} "
                    f"cells): {sweep * 1e3:.1f} ms per sweep, patch set-up {setup * 1e3:.1f} "
                    f"ms, MatMult {mult * 1e3:.2f} ms")


def main():
    which = sys.argv[1] if len(sys.argv) > 1 and not sys.argv[1].startswith("-") else "cube"
    if which not in FACES:
        raise SystemExit(f"mech_gmg_probe.py: cube or beam expected, got {which}")
    if PETSc.COMM_WORLD.getSize() != 1:
        raise SystemExit("mech_gmg_probe.py runs on one rank")
    nlev = options.get_int("levels", 3, minimum=2)
    gamma = options.get_real("gamma", 100.0, nonnegative=True)
    faces = FACES[which][:nlev]
    ms = converged_solver(which)
    jac = ms.matrix
    ms.form.assemble_jacobian(ms.solution, jac)
    levels = [Level(ms.space, faces[0], UPPER[which])]
    levels += [Level(coarse_space(which, f), f, UPPER[which]) for f in faces[1:]]
    rhs = jac.createVecLeft()
    rhs.getArray()[:] = np.random.default_rng(0).standard_normal(rhs.getLocalSize())
    op, trhs = augmented(ms, jac, rhs, gamma) if gamma > 0 else (jac, rhs)
    opts = PETSc.Options()
    for key, val in DEFAULTS.items():
        if not opts.hasName(key):
            opts.setValue(key, val)
    ksp = PETSc.KSP().create()
    ksp.setOperators(op)
    ksp.setOptionsPrefix("g_")
    pc = ksp.getPC()
    pc.setType("mg")
    pc.setMGLevels(nlev)
    for i in range(nlev - 1):  # PCMG's level nlev - 1 is the finest
        interp = interpolation(levels[i], levels[i + 1])
        PETSc.Sys.Print(f"interpolation {levels[i + 1].size} -> {levels[i].size} dofs: error "
                        f"{interpolation_error(which, levels[i], levels[i + 1], interp):.1e} on a "
                        "trilinear field")
        pc.setMGInterpolation(nlev - 1 - i, interp)
    ksp.setFromOptions()
    for i, level in enumerate(levels[:-1]):
        smoother = pc.getMGSmoother(nlev - 1 - i).getPC()
        smoother.setType("asm")
        patches = level.cell_patches()
        smoother.setASMLocalSubdomains(len(patches), patches)
    t = time.perf_counter()
    ksp.setUp()
    setup = time.perf_counter() - t
    x, norms, seconds = monitored_solve(ksp, trhs)
    res = rhs.duplicate()
    jac.mult(x, res)
    res.aypx(-1.0, rhs)
    its = iterations_to(norms)
    PETSc.Sys.Print(f"{which}, {nlev} levels {[lv.size for lv in levels]}, gamma {gamma:g}: "
                    f"set-up {setup:.2f} s, FGMRES {its[0]} / {its[1]} iterations to 1e-4 / "
                    f"1e-8, {seconds / max(len(norms) - 1, 1):.3f} s per iteration, true "
                    f"relative residual {res.norm() / rhs.norm():.2e} "
                    f"({ksp.getConvergedReason()})")
    time_compiled_smoother(levels[0], op)


if __name__ == "__main__":
    main()
