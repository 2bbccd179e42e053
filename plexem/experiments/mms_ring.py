"""The paper's first test (section 4; docs/model.md "The paper's experiments", item 1):
convergence of the mixed incompressible hyperelasticity to a manufactured solution on the
ring.

Passive Holzapfel-Ogden (any -mech_material), fibres circumferential about y and sheets
radial.  Boundary conditions as in the paper: the normal displacement u.n = u_exact.n on the
curved faces ``inner``/``outer`` (exactly, by the nodal change of basis of
plexem.fem.frames; n is the discrete vertex normal, so the interpolant of u_exact satisfies
the constraint), the exact traction P_exact N on ``top``/``bottom`` and the exact
tangential traction on ``inner``/``outer``: both are in the one load vector
L[v] = int P_exact : grad v of plexem.physics.mechanics_mms, whose boundary term is the
traction on every face and, with v.n = 0 on the curved faces, only its tangential part there.
These conditions alone leave the rigid translation along y free (an exact null space of the
Jacobian) and the rotation about y determined only by the dead loads' moment (singular at
rest), and pinning one vertex leaves the discrete solution a rotation away (a dead load's
moment fixes the rotation only weakly), so u = u_exact is prescribed on a key, the outer
faces within 20 degrees of the +x axis (label ``key``; about the same region on every
level), and u.n = u_exact.n on the rest of the curved faces.
The -mms_refinements levels halve -mesh_size (-mesh_ring_layout polar|perturbed,
plexem.mesh.ring; run/mms_ring.opts uses the perturbed one, independent irregular meshes
like the paper's unstructured ones); errors of Pi and p in L2 and
of u in H1 (3^3 Gauss points), least-squares rates and the rates between successive
levels, mean Newton iterations, the unstable directions of each discrete equilibrium
(MechanicsSolver.unstable_directions: 0 for a local minimum of the energy), whether the
exact state is strongly elliptic (``exact_ellipticity``: the smallest margin and the
volume fraction where it is not), the identity of each level's mesh (``meshes``, and
``mesh`` for the finest converged one: plexem.mesh.identity), a PNG of error against dofs
(the paper's Figure 2, right) and the finest fields in mms_ring.xdmf.

-mms_amplitude s (default 1, the paper's) scales the manufactured displacement.  At s = 1 the
radial stretch at the outer radius is 1.5 and, with the paper's Holzapfel-Ogden parameters,
the exact stress grows exponentially towards the outer radius, far faster than these meshes
resolve (tests/test_mechanics.py, test_holzapfel_ogden_exact_stress_is_unresolved); worse,
that exact state is not strongly elliptic on part of the ring (ellipticity_margins), so the
continuous problem is ill-posed there.  Smaller amplitudes, or neo-Hookean, converge
(docs/results/mms_ring).

-mms_stop_at_failure error|report: a level whose Newton fails (after its step cuts) ends
the run with SolverDivergedError (``error``, the default), or with a message and a normal
return (``report``, run/mms_ring_paper.opts); either way summary.json then holds the
converged levels, ``complete: false``, ``failed_level`` and the ellipticity diagnosis.

The load steps (-mech_load_steps) follow the amplitude: the step to factor lam solves the
manufactured problem of amplitude lam s (solve_level).
"""

import numpy as np

from plexem import options
from plexem.experiments.common import convergence_rate, successive_rates
from plexem.fem.assembly import Aux, Form, integrate
from plexem.fem.codegen import specialise
from plexem.fem.geometry import cell_geometry
from plexem.fem.reference import Quadrature
from plexem.io.summary import write_summary
from plexem.mesh.build import face_centroids, label_points
from plexem.mesh.identity import mesh_identity
from plexem.mesh.options import mesh_from_options
from plexem.petsc.plex import stratum
from plexem.physics import hyperelasticity as he
from plexem.physics import mechanics_mms as mms
from plexem.physics.templates import mms_kernels
from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver
from plexem.solvers.nonlinear import SolverDivergedError

ENTRIES = ["load_residual", "error_stress_cell", "error_stress_point", "error_pressure",
           "error_displacement_h1"]
# -mms_stop_at_failure: what a level that does not converge does to the run.
STOP_AT_FAILURE = ("error", "report")


# The key: the outer faces whose centroid is within this angle of the +x axis (on the
# ring's polar grid, 20 cells around at the start, the faces spanning -18..18 degrees).
KEY_DEGREES = 20.0




def _label_key(mesh, name="key"):
    """Label ``name`` on the outer faces within KEY_DEGREES of the +x axis."""
    fstart, fend = mesh.dm.getHeightStratum(1)
    faces = stratum(mesh.dm, "outer")
    faces = faces[(faces >= fstart) & (faces < fend)]
    c = face_centroids(mesh.dm, faces) if len(faces) else np.zeros((0, 3))
    label_points(mesh.dm, name, faces[np.abs(np.degrees(np.arctan2(c[:, 2], c[:, 0])))
                                      < KEY_DEGREES])


def solve_level(mesh, material, amplitude=1.0):
    """Solve one level; returns the solver, the MMS kernels and their constants (the
    mechanics constants, then the amplitude), and the Newton iterations.

    The load steps (-mech_load_steps, halved on failure) follow the manufactured solution
    itself: the step to factor lam solves the manufactured problem of amplitude
    lam * ``amplitude`` (its boundary values and body load; MechanicsSolver.set_load_path),
    starting from the previous step's solution.  Scaling the amplitude-1 loads by lam
    instead asks at small lam for the huge stresses of the full solution (with
    Holzapfel-Ogden they grow exponentially with the amplitude) from an almost undeformed
    ring: at the paper's amplitude an element inverted at factor 1/128 on 80 cells."""
    fibres = mms.ring_frame(mesh.coordinates[mesh.cell_vertices].mean(axis=1))
    current = [amplitude]  # the amplitude of the load step being solved

    def exact(x):
        return mms.exact_displacement_numpy(x, current[0])

    def exact_normal(x, n):
        return np.einsum("ij,ij->i", exact(x), n)

    bcs = [BoundaryCondition("normal", lab, value=exact_normal) for lab in ("inner", "outer")]
    _label_key(mesh)
    bcs.append(BoundaryCondition("dirichlet", "key", value=exact))
    ms = MechanicsSolver(mesh, fibres, bcs, material=material)
    kernels = dict(zip(ENTRIES, specialise(mms_kernels,
                                           {"stress_kernel": ms.stress_residual}, ENTRIES)))
    consts = np.append(ms.constants, amplitude)
    load_form = Form(ms.space, kernels["load_residual"], None, constants=consts.copy(),
                     aux=ms.aux, quadrature_order=3)
    load = ms.space.create_global_vec()

    def path(lam):
        current[0] = lam * amplitude
        load_form.constants[-1] = current[0]
        load_form.assemble_residual(ms.solution, load)

    ms.set_body_load(load)
    ms.set_load_path(path)
    its = ms.solve(where=f"on mesh {mesh.name} ({mesh.num_global_cells} cells)")
    return ms, kernels, consts, its


def errors(ms, kernels, consts):
    space = ms.space
    mesh = ms.mesh
    nq = 27
    if ms.formulation == "three_field":
        pi = ms.cell_fields()["stress"]
        aux = Aux(mesh, nq, nodal=ms.aux.nodal, cell=np.hstack([ms.aux.cell, pi]))
        e_pi = integrate(space, kernels["error_stress_cell"], ms.solution, aux=aux,
                         constants=consts, quadrature_order=3)
    else:
        aux = Aux(mesh, nq, nodal=ms.aux.nodal, cell=ms.aux.cell)
        e_pi = integrate(space, kernels["error_stress_point"], ms.solution, aux=aux,
                         constants=consts, quadrature_order=3)
    aux = Aux(mesh, nq, nodal=ms.aux.nodal, cell=ms.aux.cell)
    e_p = integrate(space, kernels["error_pressure"], ms.solution, aux=aux,
                    constants=consts, quadrature_order=3)
    e_u = integrate(space, kernels["error_displacement_h1"], ms.solution, aux=aux,
                    constants=consts, quadrature_order=3)
    return float(np.sqrt(e_pi)), float(np.sqrt(e_p)), float(np.sqrt(e_u))


BOUNDARY_CONDITIONS = ("u.n = u_exact.n on inner/outer (exact, nodal change of basis), exact "
                       "traction on top/bottom and exact tangential traction on inner/outer "
                       "(in the load vector), u = u_exact on the outer faces within 20 "
                       "degrees of +x (fixes the rigid translation along y and rotation "
                       "about y)")


def _summary(material, formulation, amplitude, comm, levels, meshes, failure,
             ellipticity=None):
    """summary.json of the converged ``levels`` (dicts of h, cells, dofs, errors, Newton),
    with the rates once there are two; ``meshes``: mesh_identity of each converged level
    (``mesh``: the finest's); ``failure`` describes a level that did not converge (None:
    every level did); ``ellipticity``: exact_ellipticity's summary."""
    col = {key: [lev[key] for lev in levels]
           for key in ("h", "cells", "dofs", "error_pi_l2", "error_p_l2", "error_u_h1",
                       "newton_its", "unstable_directions")}
    out = {"experiment": "mms_ring", "material": material, "formulation": formulation,
           "amplitude": amplitude, "ranks": comm.size, **col,
           "newton_its_mean": float(np.mean(col["newton_its"])) if levels else None,
           "complete": failure is None, "failed_level": failure,
           "exact_ellipticity": ellipticity, "meshes": list(meshes),
           "mesh": meshes[-1] if meshes else None,
           "boundary_conditions": BOUNDARY_CONDITIONS}
    for key in ("pi_l2", "p_l2", "u_h1"):
        err = col[f"error_{key}"]
        two = len(levels) >= 2
        out[f"rate_{key}"] = convergence_rate(col["h"], err) if two else None
        out[f"successive_rates_{key}"] = successive_rates(col["h"], err) if two else []
    return out


def _ellipticity(ms, amplitude, comm):
    """exact_ellipticity of ``ms``'s law at ``amplitude``, computed on rank 0 (the law and
    the exact state only: the same on every mesh) and broadcast; printed once."""
    ellipticity = comm.bcast(exact_ellipticity(ms, amplitude) if comm.rank == 0 else None,
                             root=0)
    if comm.rank == 0:
        print(f"[mms_ring] exact state: smallest ellipticity margin "
              f"{ellipticity['min_margin']:.3g}, strong ellipticity lost on "
              f"{100 * ellipticity['volume_fraction_lost']:.1f}% of the ring", flush=True)
    return ellipticity


def _failure_message(output_dir, level, cells, converged, err, material, amplitude,
                     ellipticity):
    """One paragraph: which level failed, what summary.json holds, and whether the
    continuous problem is well posed at this amplitude (the ellipticity diagnosis)."""
    lost = ellipticity["volume_fraction_lost"]
    margin = ellipticity["min_margin"]
    if lost > 0:
        diagnosis = (f"the exact state of amplitude {amplitude:g} is not strongly elliptic "
                     f"with {material} on {100 * lost:.1f}% of the ring (smallest margin "
                     f"{margin:.3g}): the continuous problem is ill-posed there, so neither "
                     "finer levels nor a convergence rate can be expected")
    else:
        diagnosis = (f"the exact state of amplitude {amplitude:g} is strongly elliptic with "
                     f"{material} everywhere (smallest margin {margin:.3g}), so the failure "
                     "is the discrete problem's or its load path's (see unstable_directions "
                     "per level)")
    return (f"mms_ring: level {level} ({cells} cells) did not converge; "
            f"{output_dir}/summary.json holds the {converged} converged levels (complete: "
            f"false, failed_level, exact_ellipticity). Diagnosis: {diagnosis}. Newton: {err}")


def run(output_dir, comm):
    """All levels; summary.json is rewritten after each converged level, so a level that
    fails (Newton, after its step cuts) leaves the converged ones, their rates, the
    failure and the ellipticity diagnosis on disk.  Then, with -mms_stop_at_failure error
    (the default) the run raises SolverDivergedError; with ``report`` it prints the same
    message and returns normally (``complete`` is false in summary.json)."""
    nref = options.get_int("mms_refinements", 4, minimum=2)
    amplitude = options.get_real("mms_amplitude", 1.0, positive=True)
    material = options.get_string("mech_material", "holzapfel_ogden")
    stop = options.get_string("mms_stop_at_failure", "error", choices=STOP_AT_FAILURE)
    levels = []
    meshes = []  # mesh_identity of each converged level
    formulation = None
    ellipticity = None
    last = None  # the solver of the finest converged level
    for k in range(nref):
        mesh = mesh_from_options(refinement=k)
        identity = mesh_identity(mesh)
        try:
            ms, kernels, consts, n = solve_level(mesh, material, amplitude)
        except SolverDivergedError as err:
            if ellipticity is None:  # the first level failed: diagnose on a bare solver
                frames = mms.ring_frame(mesh.coordinates[mesh.cell_vertices].mean(axis=1))
                ellipticity = _ellipticity(MechanicsSolver(mesh, frames, [],
                                                           material=material),
                                           amplitude, comm)
            failure = {"level": k, "cells": mesh.num_global_cells, "mesh": identity,
                       "error": str(err)}
            summary = _summary(material, formulation, amplitude, comm, levels, meshes,
                               failure, ellipticity)
            write_summary(output_dir, summary, comm)
            _write_finest(output_dir, comm, summary, last)
            message = _failure_message(output_dir, k, mesh.num_global_cells, len(levels),
                                       err, material, amplitude, ellipticity)
            if stop == "error":
                raise SolverDivergedError(message) from None
            if comm.rank == 0:
                print(message, flush=True)
            return summary
        formulation = ms.formulation
        if ellipticity is None:
            # Whether the continuous problem is well posed at this amplitude (the law and
            # the exact state only, so once per run).
            ellipticity = _ellipticity(ms, amplitude, comm)
        e = errors(ms, kernels, consts)
        # Whether the discrete equilibrium is a local minimum of the energy (0) or a saddle
        # (its unstable directions): a continuation may leave an unstable branch.
        unstable = ms.unstable_directions() if ms.symmetric_jacobian else None
        levels.append({"h": mesh.cell_diameter(), "cells": mesh.num_global_cells,
                       "dofs": ms.solution.getSize(), "error_pi_l2": e[0], "error_p_l2": e[1],
                       "error_u_h1": e[2],
                       "newton_its": n / max(1, len(ms.newton_iterations)),
                       "unstable_directions": unstable})
        meshes.append(identity)
        last = ms
        if comm.rank == 0:
            lev = levels[-1]
            print(f"[mms_ring] level {k}: h = {lev['h']:.4g}, cells {lev['cells']}, dofs "
                  f"{lev['dofs']}, Newton {n}, |Pi| {e[0]:.3e}, |p| {e[1]:.3e}, "
                  f"|u|_H1 {e[2]:.3e}, unstable directions {unstable}", flush=True)
        # After every level: nothing computed is lost if a finer one fails.
        summary = _summary(material, formulation, amplitude, comm, levels, meshes, None,
                           ellipticity)
        write_summary(output_dir, summary, comm)
    _write_finest(output_dir, comm, summary, last)
    if comm.rank == 0:
        print(f"[mms_ring] rates: Pi {summary['rate_pi_l2']:.2f}, p {summary['rate_p_l2']:.2f}, "
              f"u {summary['rate_u_h1']:.2f}; mean Newton {summary['newton_its_mean']:.1f}")
        fine = {k: summary[f"successive_rates_{k}"][-1] for k in ("pi_l2", "p_l2", "u_h1")}
        print(f"[mms_ring] rates between the two finest levels: Pi {fine['pi_l2']:.2f}, "
              f"p {fine['p_l2']:.2f}, u {fine['u_h1']:.2f}")
    return summary


def _sphere_directions(count):
    """``count`` unit vectors spread over the sphere (a Fibonacci lattice)."""
    i = np.arange(count) + 0.5
    polar = np.arccos(1.0 - 2.0 * i / count)
    azimuth = np.pi * (1.0 + 5.0 ** 0.5) * i
    return np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar),
                     np.cos(polar)], axis=1)


def ring_sample(radial=26, around=72, layers=3, height=0.25, inner=0.25, outer=0.5):
    """Points of a polar grid over the ring (x = r cos t, y, z = r sin t) and their
    weights r (proportional to the volume each stands for)."""
    r, t, y = np.meshgrid(np.linspace(inner, outer, radial),
                          np.linspace(0.0, 2.0 * np.pi, around, endpoint=False),
                          np.linspace(0.0, height, layers), indexing="ij")
    x = np.stack([r * np.cos(t), y, r * np.sin(t)], axis=-1).reshape(-1, 3)
    return x, r.reshape(-1)


def ellipticity_margins(ms, amplitude, points, directions=600, normalise=True):
    """Strong ellipticity of the exact state of amplitude ``amplitude`` at ``points``, with
    the law, fibres and constants of the solver ``ms`` (fibres circumferential, sheets
    radial: mms.ring_frame).

    For an incompressible material the exact equilibrium is strongly elliptic at x when
    m . A(N, N) m > 0 for every unit N and every m orthogonal to n = F^-T N (the
    Legendre-Hadamard condition on isochoric perturbations), with A = dP/dF at fixed p and
    P = (G(F) - p J I) F^-T as the discretisation uses (p = p_exact).  Returned per point:
    the smallest such value over ``directions`` directions N, divided by max |A| there
    (``normalise``; otherwise in kPa: for neo-Hookean it is the shear modulus at any F, the
    pressure terms vanishing for m orthogonal to F^-T N).  A negative margin means the
    continuous problem is not strongly elliptic at that point (loss of ellipticity:
    mesh-dependent, unstable solutions).  A is a central difference of P in each F_kL
    (step 1e-6)."""
    kernel, consts = ms.stress_residual, ms.constants
    work = np.zeros(he.WORK_SIZE)
    normals = _sphere_directions(directions)
    step = 1e-6
    margins = np.empty(len(points))
    frames = mms.ring_frame(points)

    def first_piola(F, a, x, p):
        G = np.zeros((3, 3))
        kernel(F, a, x, consts, G, work)
        return (G - p * np.linalg.det(F) * np.eye(3)) @ np.linalg.inv(F).T

    gu = np.zeros((3, 3))
    for n_, x in enumerate(points):
        a = np.concatenate([[0.0], frames[n_]])  # xi = 0: passive
        p = mms.exact_gradient(x, gu, amplitude)
        F = np.eye(3) + gu
        tangent = np.zeros((3, 3, 3, 3))
        for k in range(3):
            for L in range(3):
                dF = np.zeros((3, 3))
                dF[k, L] = step
                tangent[:, :, k, L] = (first_piola(F + dF, a, x, p)
                                       - first_piola(F - dF, a, x, p)) / (2.0 * step)
        acoustic = np.einsum("iJkL,nJ,nL->nik", tangent, normals, normals)
        current = normals @ np.linalg.inv(F)  # rows: F^-T N
        current /= np.linalg.norm(current, axis=1)[:, None]
        # m in the plane orthogonal to n: a basis from the axis least aligned with n.
        t1 = np.cross(current, np.eye(3)[np.argmin(np.abs(current), axis=1)])
        t1 /= np.linalg.norm(t1, axis=1)[:, None]
        basis = np.stack([t1, np.cross(current, t1)], axis=1)
        reduced = np.einsum("nai,nik,nbk->nab", basis, acoustic, basis)
        reduced = 0.5 * (reduced + reduced.transpose(0, 2, 1))
        margins[n_] = np.linalg.eigvalsh(reduced)[:, 0].min()
        if normalise:
            margins[n_] /= np.abs(tangent).max()
    return margins


def exact_ellipticity(ms, amplitude):
    """Summary of ellipticity_margins on ring_sample's points: the smallest margin and
    the volume fraction of the ring where strong ellipticity is lost."""
    points, weights = ring_sample()
    margins = ellipticity_margins(ms, amplitude, points)
    return {"min_margin": float(margins.min()),
            "volume_fraction_lost": float(weights[margins < 0].sum() / weights.sum()),
            "points": len(points)}


def _write_finest(output_dir, comm, summary, ms):
    """The fields of the finest converged level (solver ``ms``, None if none) and, with two
    levels or more, the error plot."""
    if ms is not None:
        _write_fields(output_dir, ms)
    if comm.rank == 0 and len(summary["h"]) >= 2:
        _plot(output_dir, summary)


def _write_fields(output_dir, ms):
    from plexem.io.mechanics_output import write_mechanics

    write_mechanics(f"{output_dir}/mms_ring.xdmf", ms)


def _plot(output_dir, s):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    for key, lab in (("error_pi_l2", r"$\|\Pi-\Pi_h\|_{L^2}$"),
                     ("error_p_l2", r"$\|p-p_h\|_{L^2}$"),
                     ("error_u_h1", r"$\|u-u_h\|_{H^1}$")):
        ax.loglog(s["dofs"], s[key], "o-", label=lab)
    d = np.array(s["dofs"], dtype=float)
    ax.loglog(d, s["error_u_h1"][0] * (d / d[0]) ** (-1 / 3), "k--", label="rate 1 in h")
    ax.set_xlabel("degrees of freedom")
    ax.set_ylabel("error")
    ax.set_title(f"ring MMS, {s['material']}, {s['formulation']}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(f"{output_dir}/mms_ring_errors.png", dpi=120)


def p0_best_approximation(points, hexes):
    """||p - Pi_0 p||_L2 of the exact pressure x^4 - y^4 - z^4 (amplitude 1) on the mesh
    (points, hexes), with 3^3 Gauss points: the smallest L2 error any cellwise constant
    pressure can have there."""
    quad = Quadrature(3)
    _, detj = cell_geometry(points, np.asarray(hexes).astype(np.int32), quad.dphi)
    x = np.einsum("qa,cai->cqi", quad.phi, points[hexes])
    p = x[..., 0] ** 4 - x[..., 1] ** 4 - x[..., 2] ** 4
    w = detj * quad.weights
    mean = (p * w).sum(axis=1) / w.sum(axis=1)
    return float(np.sqrt(((p - mean[:, None]) ** 2 * w).sum()))
