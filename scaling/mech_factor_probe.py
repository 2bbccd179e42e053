"""Cheaper factorisations of the mechanics Jacobian as GMRES preconditioners (a diagnostic,
not a benchmark of record; scaling/README.md, "Session 9", has its figures):

    python scaling/mech_factor_probe.py beam|cube [-shifts 1e3,1e4,1e6] [-blr 1e-4,1e-3] \
        [-al 1e2,1e3,1e4]

Solves the cantilever of bench_mech.py (110 x 11 x 11) or the 16^3 active cube, assembles
the Jacobian J at the converged state and solves J x = b (b random) with GMRES (restart 30)
to 1e-8, preconditioned by MUMPS factorisations of

- J (LU), and with block low-rank compression (``-blr``: CNTL(7) values, ICNTL(35) = 2);
- sym(J) - |K|/s on the pressure diagonal (``-shifts``: the values of s, in kPa), by LDL^T:
  a quasi-definite matrix when the displacement block is positive definite, whose
  symmetric factorisation needs no delayed pivots;
- the displacement block of the augmented-Lagrangian transform of J (``-al``: the values of
  gamma, in kPa).  With J = [A B^T; B 0] (B the pressure rows; the pressure block is zero)
  and W the inverse P0 pressure mass, [I gamma B^T W; 0 I] J = [A + gamma B^T W B, B^T;
  B, 0] exactly, so J^-1 r = (T J)^-1 T r: the Newton iterates are those of J, unlike
  ``-mech_augmented_lagrangian``, which changes the residual.  The block upper-triangular
  preconditioner of T J with -W^-1/gamma for its Schur complement (exact as gamma grows)
  needs one solve with A + gamma B^T W B, whose MUMPS factorisation (LDL^T of its symmetric
  part, declared positive definite) has no pressure dofs and no zero pivots.

Printed per preconditioner: set-up seconds, MUMPS' flop estimate (RINFOG(3)), entries in
the factors (INFOG(29)), delayed pivots (INFOG(13)), GMRES iterations to 1e-4 and 1e-8,
seconds per iteration.
"""

import sys
import time

import numpy as np

from plexem.petsc import init

PETSc = init(sys.argv)

from plexem import options  # noqa: E402
from plexem.mesh.build import create_box  # noqa: E402
from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver  # noqa: E402


def converged_solver(which):
    """The bench's cantilever or 16^3 active cube, solved (MechanicsSolver)."""
    frame = np.r_[1.0, 0, 0, 0, 1, 0, 0, 0, 1]
    if which == "beam":
        mesh = create_box((110, 11, 11), (0, 0, 0), (10, 1, 1))
        bcs = [BoundaryCondition("dirichlet", "xmin"),
               BoundaryCondition("pressure", "zmin", 0.004)]
        ms = MechanicsSolver(mesh, np.tile(frame, (mesh.num_cells, 1)), bcs,
                             material="guccione", active="none",
                             material_values={"C": 2.0, "bf": 8.0, "bt": 2.0, "bfs": 4.0})
    else:
        mesh = create_box((16, 16, 16), (0, 0, 0), (1, 1, 1))
        bcs = [BoundaryCondition("normal", lab) for lab in ("xmin", "ymin", "zmin")]
        ms = MechanicsSolver(mesh, np.tile(frame, (mesh.num_cells, 1)), bcs)
        ms.set_activation(np.full(mesh.num_vertices, -0.1))
    ms.solve()
    return ms


def pressure_volumes(ms):
    """A global Vec: the cell volume at each pressure dof, 0 elsewhere."""
    s = ms.space
    lvec = s.create_local_vec()
    gvec = s.create_global_vec()
    lvec.zeroEntries()
    lvec.getArray()[s.field_offsets(1)] = ms.form.geometry.wdet.sum(axis=1)
    s.dm.localToGlobal(lvec, gvec, addv=PETSc.InsertMode.INSERT_VALUES)
    return gvec


def inverse_pressure_mass(ms):
    """W, the inverse of the P0 pressure mass (diagonal: 1 / |K|) on the pressure dofs, as a
    Vec and as a diagonal AIJ matrix."""
    volumes = pressure_volumes(ms)
    sub = volumes.getSubVector(ms.is_pressure)
    w = sub.copy()
    volumes.restoreSubVector(ms.is_pressure, sub)
    w.reciprocal()
    wmat = PETSc.Mat().createAIJ((w.getSizes(), w.getSizes()), nnz=(1, 0))
    wmat.setUp()
    wmat.setDiagonal(w)
    wmat.assemble()
    return w, wmat


def monitored_solve(ksp, rhs):
    """Solve with ``ksp``; returns the solution, the residual norms it monitored and the
    seconds the solve took."""
    norms = []
    ksp.setMonitor(lambda k, it, r: norms.append(r))
    x = rhs.duplicate()
    t = time.perf_counter()
    ksp.solve(rhs, x)
    return x, norms, time.perf_counter() - t


def iterations_to(norms, tols=(1e-4, 1e-8)):
    """The first iteration whose residual norm is below tol times the first, per tol
    (None: never)."""
    return [next((i for i, r in enumerate(norms) if r < tol * norms[0]), None)
            for tol in tols]


def solve(jac, pmat, factor, rhs, label, mumps):
    """GMRES on jac preconditioned by MUMPS' ``factor`` of pmat under the MUMPS options
    ``mumps`` (name -> value, without -mat_mumps_); prints the statistics."""
    opts = PETSc.Options()
    for key, val in mumps.items():
        opts.setValue(f"-mat_mumps_{key}", val)
    ksp = PETSc.KSP().create()
    ksp.setOperators(jac, pmat)
    ksp.setType("gmres")
    ksp.setTolerances(rtol=1e-8, max_it=200)
    pc = ksp.getPC()
    pc.setType(factor)
    pc.setFactorSolverType("mumps")
    ksp.setFromOptions()
    t = time.perf_counter()
    pc.setUp()
    setup = time.perf_counter() - t
    f = pc.getFactorMatrix()
    _, norms, seconds = monitored_solve(ksp, rhs)
    for key in mumps:
        opts.delValue(f"-mat_mumps_{key}")
    its = iterations_to(norms)

    PETSc.Sys.Print(f"{label}: set-up {setup:.3f} s, {f.getMumpsRinfog(3):.3g} flops, "
                    f"{f.getMumpsInfog(29)} entries, {f.getMumpsInfog(13)} delayed pivots, "
                    f"GMRES {its[0]} / {its[1]} iterations to 1e-4 / 1e-8, "
                    f"{seconds / max(len(norms), 1):.4f} s per iteration")
    ksp.destroy()


class AugmentedLagrangianPC:
    """petsc4py Python PC: y = P^-1 T r, P = [A_g B^T; 0 -W^-1/gamma] (module doc)."""

    def __init__(self, ms, jac, gamma):
        is_u, is_p = ms.is_displacement, ms.is_pressure
        self.is_u, self.is_p, self.gamma = is_u, is_p, gamma
        self.b_rows = jac.createSubMatrix(is_p, is_u)
        self.b_cols = jac.createSubMatrix(is_u, is_p)
        self.w, wmat = inverse_pressure_mass(ms)
        block = jac.createSubMatrix(is_u, is_u)
        block.axpy(gamma, wmat.PtAP(self.b_rows))
        transpose = block.copy()
        transpose.transpose()
        block.axpy(1.0, transpose)
        block.scale(0.5)
        block.setOption(PETSc.Mat.Option.SPD, True)
        self.ksp = PETSc.KSP().create()
        self.ksp.setOperators(block)
        self.ksp.setType("preonly")
        pc = self.ksp.getPC()
        pc.setType("cholesky")
        pc.setFactorSolverType("mumps")
        t = time.perf_counter()
        pc.setUp()
        self.setup = time.perf_counter() - t
        self.factor = pc.getFactorMatrix()
        self.ru, self.u = block.createVecs()
        self.p = self.w.duplicate()

    def apply(self, pc, r, y):
        ru, rp = r.getSubVector(self.is_u), r.getSubVector(self.is_p)
        self.p.pointwiseMult(self.w, rp)
        self.b_rows.multTranspose(self.p, self.ru)  # T r: r_u + gamma B^T W r_p
        self.ru.aypx(self.gamma, ru)
        self.p.scale(-self.gamma)  # p = (-W^-1 / gamma)^-1 r_p
        self.b_cols.mult(self.p, self.u)
        self.ru.axpy(-1.0, self.u)
        self.ksp.solve(self.ru, self.u)
        r.restoreSubVector(self.is_u, ru)
        r.restoreSubVector(self.is_p, rp)
        for iset, part in ((self.is_u, self.u), (self.is_p, self.p)):
            sub = y.getSubVector(iset)
            part.copy(sub)
            y.restoreSubVector(iset, sub)


def solve_augmented(ms, jac, rhs, gamma):
    """GMRES (right-preconditioned, restart 100) on jac with AugmentedLagrangianPC."""
    ctx = AugmentedLagrangianPC(ms, jac, gamma)
    ksp = PETSc.KSP().create()
    ksp.setOperators(jac)
    ksp.setType("gmres")
    ksp.setGMRESRestart(100)
    ksp.setPCSide(PETSc.PC.Side.RIGHT)
    ksp.setTolerances(rtol=1e-8, max_it=200)
    pc = ksp.getPC()
    pc.setType("python")
    pc.setPythonContext(ctx)
    _, norms, seconds = monitored_solve(ksp, rhs)
    f = ctx.factor
    its = iterations_to(norms)
    PETSc.Sys.Print(f"augmented Lagrangian gamma {gamma:g}, LDL^T of the displacement block: "
                    f"set-up {ctx.setup:.3f} s, {f.getMumpsRinfog(3):.3g} flops, "
                    f"{f.getMumpsInfog(29)} entries, {f.getMumpsInfog(13)} delayed pivots, "
                    f"GMRES {its[0]} / {its[1]} iterations to 1e-4 / 1e-8, "
                    f"{seconds / max(len(norms), 1):.4f} s per iteration")
    ksp.destroy()


def main():
    which = sys.argv[1] if len(sys.argv) > 1 and not sys.argv[1].startswith("-") else "beam"
    if which not in ("beam", "cube"):
        raise SystemExit(f"mech_factor_probe.py: beam or cube expected, got {which}")
    if PETSc.COMM_WORLD.getSize() != 1:
        raise SystemExit("mech_factor_probe.py runs on one rank")
    shifts = options.get_real_list("shifts", [1e3, 1e4, 1e6])
    blr = options.get_real_list("blr", [])
    gammas = options.get_real_list("al", [])
    ms = converged_solver(which)
    jac = ms.matrix
    ms.form.assemble_jacobian(ms.solution, jac)
    rhs = jac.createVecLeft()
    rhs.getArray()[:] = np.random.default_rng(0).standard_normal(rhs.getLocalSize())
    solve(jac, jac, "lu", rhs, "LU of J", {})
    for tol in blr:
        solve(jac, jac, "lu", rhs, f"BLR LU of J, CNTL(7) {tol:g}",
              {"icntl_35": 2, "cntl_7": tol})
    for gamma in gammas:
        solve_augmented(ms, jac, rhs, gamma)
    transpose = jac.copy()
    transpose.transpose()
    sym = jac.copy()
    sym.axpy(1.0, transpose)
    sym.scale(0.5)
    transpose.axpy(-1.0, jac)
    frob = PETSc.NormType.FROBENIUS
    PETSc.Sys.Print(f"|J^T - J|_F / |J|_F = {transpose.norm(frob) / jac.norm(frob):.3g}")
    volumes = pressure_volumes(ms)
    for s in shifts:
        pmat = sym.copy()
        diag = pmat.getDiagonal()
        diag.axpy(-1.0 / s, volumes)
        pmat.setDiagonal(diag)
        pmat.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        solve(jac, pmat, "cholesky", rhs, f"LDL^T of sym(J) - |K|/{s:g} on the pressure", {})


if __name__ == "__main__":
    main()
