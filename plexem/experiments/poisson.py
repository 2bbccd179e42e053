"""Poisson convergence study with a manufactured solution (verifies the FE core).

  -div(grad u) = f  (or -div((1 + u^2) grad u) = f with -poisson_problem nonlinear)
  u = u_ex on the labelled boundary, u_ex = sin(2x) cos(3y) exp(z)  (plexem.physics.poisson)
on the mesh from -mesh_type (box or ring), refined -poisson_refinements times.  Solved by
the SNES/KSP of prefix -poisson_ (CG + GAMG from run/poisson_mms.opts).  Errors in L2 and
H1 (3^3 Gauss points), least-squares rates, written to summary.json; the finest solution
and its error to poisson.xdmf.
"""

import numpy as np

from plexem import options
from plexem.experiments.common import convergence_rate
from plexem.fem.assembly import Form, integrate
from plexem.fem.space import DirichletBC, Field, FunctionSpace
from plexem.io.summary import write_summary
from plexem.mesh.core import BOX_FACE_NAMES
from plexem.mesh.options import mesh_from_options
from plexem.physics import poisson
from plexem.solvers.nonlinear import NonlinearSolver

RING_LABELS = ("inner", "outer", "top", "bottom")

KERNELS = {
    "linear": (poisson.f_linear, poisson.g_linear),
    "nonlinear": (poisson.f_nonlinear, poisson.g_nonlinear),
}


def solve(mesh, labels, problem="linear", prefix="poisson_"):
    """Solve one Poisson problem on ``mesh``; returns (space, u, newton iterations)."""
    bcs = [DirichletBC("u", label, value=poisson.exact_numpy) for label in labels]
    space = FunctionSpace(mesh, [Field("u", "Q1", 1)], bcs=bcs)
    residual, jacobian = KERNELS[problem]
    form = Form(space, residual, jacobian)
    solver = NonlinearSolver(form, prefix, defaults={
        "snes_rtol": "1e-10", "snes_atol": "1e-12", "ksp_type": "cg", "pc_type": "gamg",
        "ksp_rtol": "1e-12"})
    u = space.create_global_vec()
    u.zeroEntries()
    its = solver.solve(u, where=f"on mesh {mesh.name}")
    return space, u, its


def errors(space, u):
    """(L2 error, H1 error) of u against u_ex."""
    l2 = integrate(space, poisson.error_l2, u, quadrature_order=3)
    semi = integrate(space, poisson.error_h1, u, quadrature_order=3)
    return float(np.sqrt(l2)), float(np.sqrt(l2 + semi))


def run(output_dir, comm):
    nref = options.get_int("poisson_refinements", 3, minimum=2)
    problem = options.get_string("poisson_problem", "linear", choices=tuple(KERNELS))
    mesh_type = options.get_string("mesh_type", "box")
    default_labels = ",".join(RING_LABELS if mesh_type == "ring" else BOX_FACE_NAMES)
    labels = options.get_string("poisson_dirichlet", default_labels).split(",")
    h, el2, eh1, its, dofs, meshes = [], [], [], [], [], []
    for k in range(nref):
        mesh = mesh_from_options(refinement=k)
        space, u, n = solve(mesh, labels, problem)
        e0, e1 = errors(space, u)
        h.append(mesh.cell_diameter())
        el2.append(e0)
        eh1.append(e1)
        its.append(n)
        dofs.append(u.getSize())
        meshes.append(mesh.identity())
        if comm.rank == 0:
            print(f"[poisson] level {k}: h = {h[-1]:.4g}, dofs = {dofs[-1]}, Newton {n}, "
                  f"L2 error {e0:.4e}, H1 error {e1:.4e}", flush=True)
    summary = {
        "experiment": "poisson_mms", "problem": problem, "mesh_type": mesh_type,
        "ranks": comm.size, "h": h, "dofs": dofs, "newton_its": its,
        "error_l2": el2, "error_h1": eh1,
        "rate_l2": convergence_rate(h, el2), "rate_h1": convergence_rate(h, eh1),
        "meshes": meshes, "mesh": meshes[-1],
    }
    _write_fields(output_dir, space, u)
    write_summary(output_dir, summary, comm)
    if comm.rank == 0:
        print(f"[poisson] rates: L2 {summary['rate_l2']:.2f}, H1 {summary['rate_h1']:.2f}")
    return summary


def _write_fields(output_dir, space, u):
    """The finest solution and its pointwise error, as poisson.xdmf (+ .h5)."""
    from plexem.io.xdmf import XDMFWriter

    mesh = space.mesh
    uloc = space.global_to_local(u)
    vals = space.field_array(uloc, "u")[:, 0]
    err = vals - poisson.exact_numpy(mesh.coordinates)
    with XDMFWriter(f"{output_dir}/poisson.xdmf", mesh) as out:
        out.write(0.0, {"u": ("vertex", vals[:, None]), "error": ("vertex", err[:, None])})
