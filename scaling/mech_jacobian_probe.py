"""Where the mechanics Jacobian's time goes (a probe, not a benchmark of record).

    python scaling/mech_jacobian_probe.py beam|cube [-mech_dof_ordering nested_dissection]
    mpirun -n 2 python scaling/mech_jacobian_probe.py beam|cube

Solves the cantilever of bench_mech.py (110 x 11 x 11) or the 16^3 active cube, then times
at the converged state: Form.assemble_jacobian and the residual (minimum / median of 7),
the pointwise tangent and stress alone over as many random points, the compiled cell loop
with and without insertion (every row marked constrained), and the cells traversed in
natural and in nested-dissection order.  scaling/README.md, "Session 8", has its figures.
On several ranks only the first two (every rank timed between barriers: the slowest
counts), "Session 11".
"""

import sys
import time

import numpy as np

from plexem.petsc import init

PETSc = init(sys.argv)
import numba  # noqa: E402
from mech_factor_probe import converged_solver  # noqa: E402

from plexem.fem import loops  # noqa: E402
from plexem.fem.ordering import nested_dissection  # noqa: E402

which = sys.argv[1] if len(sys.argv) > 1 else "beam"
ms = converged_solver(which)  # the cantilever or the 16^3 active cube, solved
mesh = ms.mesh
form = ms.form
u = ms.solution
mat = ms.matrix


comm = PETSc.COMM_WORLD.tompi4py()


def best(f, k=7):
    ts = []
    for _ in range(k):
        comm.Barrier()
        t = time.perf_counter()
        f()
        comm.Barrier()
        ts.append(time.perf_counter() - t)
    return min(ts), np.median(ts)


PETSc.Sys.Print(
    f"{comm.size} rank(s): jacobian (assemble_jacobian) min/median ms:",
    [round(x * 1e3, 1) for x in best(lambda: form.assemble_jacobian(u, mat))],
)
PETSc.Sys.Print(
    "residual min/median ms:",
    [round(x * 1e3, 1) for x in best(lambda: form.assemble_residual(u, ms.residual_vec))],
)
if comm.size > 1:
    sys.exit(0)
kern = ms.stress_jacobian
kres = ms.stress_residual
npts = mesh.num_cells * 8
rng = np.random.default_rng(1)
Fs = np.eye(3) + 0.05 * rng.standard_normal((npts, 3, 3))
aux = np.zeros(10)
aux[1:10] = np.eye(3).ravel()
consts = ms.constants


@numba.njit
def lawloop(Fs, a, k, ker):
    G = np.empty((3, 3))
    dG = np.empty((3, 3, 3, 3))
    work = np.empty(320)
    x = np.zeros(3)
    s = 0.0
    for p in range(Fs.shape[0]):
        ker(Fs[p], a, x, k, G, dG, work)
        s += dG[0, 0, 0, 0]
    return s


@numba.njit
def resloop(Fs, a, k, ker):
    G = np.empty((3, 3))
    work = np.empty(320)
    x = np.zeros(3)
    s = 0.0
    for p in range(Fs.shape[0]):
        ker(Fs[p], a, x, k, G, work)
        s += G[0, 0]
    return s


lawloop(Fs[:2], aux, consts, kern)
resloop(Fs[:2], aux, consts, kres)
print(
    "law tangent over all points min/median ms:",
    [round(x * 1e3, 1) for x in best(lambda: lawloop(Fs, aux, consts, kern))],
)
print(
    "law stress over all points min/median ms:",
    [round(x * 1e3, 1) for x in best(lambda: resloop(Fs, aux, consts, kres))],
)
orig_cells = form._jac_aij
tim = {"cells": 0.0, "n": 0}


def wrapped(*a):
    t = time.perf_counter()
    r = orig_cells(*a)
    tim["cells"] += time.perf_counter() - t
    tim["n"] += 1
    return r


form._jac_aij = wrapped
for _ in range(5):
    form.assemble_jacobian(u, mat)
print("cell loop per call ms", tim["cells"] / tim["n"] * 1e3)
t = time.perf_counter()
for _ in range(5):
    mat.zeroEntries()
print("zeroEntries ms", (time.perf_counter() - t) / 5 * 1e3)
print("nnz", mat.getInfo()["nz_used"], "size", mat.getSize())
cap = {}


def capture(*a):
    cap["a"] = a
    return orig_cells(*a)


form._jac_aij = capture
form.assemble_jacobian(u, mat)
a = list(cap["a"])
nbase = 16
print("mode", a[nbase])
a[nbase] = loops.INSERT_CSR  # (not the map, which ignores rowl)
a[nbase + 2] = np.full_like(a[nbase + 2], -1)  # rowl: all constrained -> no insertion


def run():
    orig_cells(*a)


print("compute only (no insertion) min/median ms", [round(x * 1e3, 1) for x in best(run)])

kind, index = nested_dissection(mesh.coordinates, mesh.cell_vertices)
ndcells = index[kind == 1].astype(a[0].dtype)
assert len(ndcells) == len(a[0])
a_full = list(cap["a"])
a_full[nbase] = loops.INSERT_CSR  # searched positions: the map's rows follow the cells
nat = a_full[0].copy()


def run_with(cells, insert):
    b = list(a_full if insert else a)
    b[0] = cells
    return lambda: orig_cells(*b)


for rep in range(3):
    for name, cells in (("natural", nat), ("nd", ndcells)):
        for ins in (True, False):
            print(
                rep,
                name,
                "insert" if ins else "compute",
                [round(x * 1e3, 1) for x in best(run_with(cells, ins), 5)],
            )
