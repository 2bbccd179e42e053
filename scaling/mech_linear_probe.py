"""One mechanics linear solve next to the active cube's solution, to try linear-solver
options without running Newton (docs/benchmarks.md, "Tuning the mechanics linear solver"):

    python scaling/mech_linear_probe.py -options_file run/mech.opts -sizes 8,16 [-eps 1e-6] \
        [-fibre_offset 0] [any -mech_* option, e.g. -mech_fieldsplit_displacement_pc_type lu]

The state is the exact solution of bench_mech.py's problem, u = (F_A - I) X (stress-free,
p = 0, every fibre at the (I4f - 1)_+ switch) plus ``eps`` times Gaussian noise, so the
fibre stiffness of the tangent is on at about half of the points, as in the last Newton
iterations.  ``-fibre_offset d`` adds d x to the fibre component of u, which stretches
every fibre by about d (d > 0: the fibre stiffness on at every point; d < 0: off at every
point; 0: on at about half).  The Jacobian there is solved twice with a random right-hand
side by the solver's KSP as configured by the options; printed per size: Krylov
iterations, the converged reason and the seconds of the first (with set-up) and second
solve.
"""

import sys
import time

import numpy as np

from plexem.petsc import init

PETSc = init(sys.argv)

from plexem import options  # noqa: E402
from plexem.mesh.build import create_box  # noqa: E402
from plexem.physics.activation import ACTIVATION, I_GAMMA0, I_K0  # noqa: E402
from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver  # noqa: E402


def probe_state(n, xi, eps, offset):
    """The solver with its Jacobian assembled at the probe state."""
    mesh = create_box((n, n, n), (0, 0, 0), (1, 1, 1))
    fibres = np.tile(np.r_[1.0, 0, 0, 0, 1, 0, 0, 0, 1], (mesh.num_cells, 1))
    bcs = [BoundaryCondition("normal", lab) for lab in ("xmin", "ymin", "zmin")]
    ms = MechanicsSolver(mesh, fibres, bcs)
    ms.set_activation(np.full(mesh.num_vertices, xi))
    ms.load_factor = 1.0
    ms._update_loads()
    act = ACTIVATION.array(ACTIVATION.values(None))
    gf = act[I_GAMMA0] * xi
    gn = act[I_K0] * gf
    gs = 1.0 / ((1.0 + gf) * (1.0 + gn)) - 1.0
    space = ms.space
    lvec = space.create_local_vec()
    lvec.zeroEntries()
    off = space.field_offsets(0)
    arr = lvec.getArray()
    rng = np.random.default_rng(1 + mesh.comm.rank)
    for d, g in enumerate((gf + offset, gs, gn)):
        arr[off + d] = g * mesh.coordinates[:, d] + eps * rng.standard_normal(len(off))
    x = ms.solution
    space.dm.localToGlobal(lvec, x, addv=PETSc.InsertMode.INSERT_VALUES)
    ms.snes.computeJacobian(x, ms.matrix, ms.matrix)
    return ms


def probe(n, xi, eps, offset):
    ms = probe_state(n, xi, eps, offset)
    x = ms.solution
    ksp = ms.snes.getKSP()
    ksp.setOperators(ms.matrix, ms.matrix)
    rhs = x.duplicate()
    rhs.setRandom()
    dx = x.duplicate()
    times = []
    for _ in range(2):
        t = time.perf_counter()
        ksp.solve(rhs, dx)
        times.append(time.perf_counter() - t)
    PETSc.Sys.Print(f"n {n}: dofs {x.getSize()}, {ksp.getIterationNumber()} Krylov iterations, "
                    f"reason {ksp.getConvergedReason()}, {times[0]:.3f} s (with set-up), "
                    f"{times[1]:.3f} s")


def main():
    sizes = options.get_int_list("sizes", [8, 16], minimum=2)
    xi = options.get_real("xi", -0.1)
    eps = options.get_real("eps", 1e-6, nonnegative=True)
    offset = options.get_real("fibre_offset", 0.0)
    for n in sizes:
        probe(n, xi, eps, offset)


if __name__ == "__main__":
    main()
