"""BDDC for the mechanics (run/mech_scalable.opts, run/mech_scalable_anchored.opts,
plexem.solvers.mechanics_bddc): the MATIS assembly equals the AIJ one, Newton takes the
direct solver's iterates (cube, ring with curved normal conditions, a coarse ventricle under
endocardial pressure, a slab held by springs only), and the Krylov iterations per linear
solve barely grow under refinement."""

import numpy as np
import pytest
from helpers import by_coordinates, options_from_file, petsc_options

from plexem.mesh.build import create_box
from plexem.options import OptionError
from plexem.petsc import init
from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver
from plexem.solvers.nonlinear import SolverDivergedError

FRAME = np.r_[1.0, 0, 0, 0, 1, 0, 0, 0, 1]
TIGHT = {"mech_snes_linf_atol": "1e-9", "mech_ksp_rtol": "1e-10"}


def _scalable(path="run/mech_scalable.opts"):
    """The options of ``path`` (run/mech_scalable.opts or a file that includes it)."""
    opts = dict(options_from_file("run/mech_newton.opts"))
    opts.update(options_from_file("run/mech_scalable.opts"))
    opts.update(options_from_file(path))
    opts.pop("options_file")
    return opts


def _direct():
    opts = dict(options_from_file("run/mech_direct.opts"))
    opts.update(options_from_file("run/mech_newton.opts"))
    opts.pop("options_file")
    return opts


def _cube(n=4):
    mesh = create_box((n, n, n), (0, 0, 0), (1, 1, 1))
    bcs = [BoundaryCondition("normal", lab) for lab in ("xmin", "ymin", "zmin")]
    xi = -0.06 * (1 + mesh.coordinates[:, 1])
    return mesh, np.tile(FRAME, (mesh.num_cells, 1)), bcs, xi


def _ring():
    """The ring inflated by u.n = 0.01 on its inner face (curved: the nodal change of basis
    of plexem.fem.frames), u.n = 0 on the bottom, one vertex pinned in z."""
    from plexem.mesh.build import label_points
    from plexem.mesh.ring import create_ring
    from plexem.physics.mechanics_mms import ring_frame

    mesh = create_ring(size=0.125)
    near = np.flatnonzero(np.linalg.norm(mesh.coordinates - np.r_[0.5, 0, 0], axis=1) < 1e-9)
    label_points(mesh.dm, "pin", near + mesh.vstart)
    bcs = [BoundaryCondition("normal", "inner", value=lambda x, n: np.full(len(x), 0.01)),
           BoundaryCondition("normal", "bottom"),
           BoundaryCondition("dirichlet", "pin", components=(2,))]
    fibres = ring_frame(mesh.coordinates[mesh.cell_vertices].mean(axis=1))
    return mesh, fibres, bcs, None


def _ventricle():
    """The benchmark ventricle (mm) on a coarse mesh: base clamped, a follower pressure of
    1 kPa on the endocardium (a non-symmetric Jacobian), the fibres along the circumference."""
    from plexem.mesh.ellipsoid import create_ellipsoid, preset

    mesh = create_ellipsoid(preset("benchmark", size=3.0))
    x = mesh.coordinates[mesh.cell_vertices].mean(axis=1)
    f = np.stack([-x[:, 1], x[:, 0], np.zeros(len(x))], axis=1)
    f /= np.linalg.norm(f, axis=1)[:, None]
    s = np.cross(np.r_[0.0, 0.0, 1.0], f)
    fibres = np.hstack([f, s, np.cross(f, s)])
    bcs = [BoundaryCondition("dirichlet", "base"), BoundaryCondition("pressure", "endo", 1.0)]
    return mesh, fibres, bcs, None


def _sprung_slab():
    """A thin slab held by Robin springs on its whole boundary only (no subdomain floats),
    contracting non-uniformly."""
    mesh = create_box((8, 8, 2), (0, 0, 0), (1.0, 1.0, 0.25))
    x = mesh.coordinates
    xi = -0.05 * (1 + np.sin(np.pi * x[:, 0]) * np.cos(0.5 * np.pi * x[:, 1]))
    bcs = [BoundaryCondition("robin", lab, 0.05)
           for lab in ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")]
    return mesh, np.tile(FRAME, (mesh.num_cells, 1)), bcs, xi


CASES = {"cube": _cube, "ring": _ring, "ventricle": _ventricle, "sprung_slab": _sprung_slab}
# run/mech_scalable.opts on every case; its anchored variant where no subdomain floats.
SOLVES = [(case, "run/mech_scalable.opts") for case in sorted(CASES)] + \
    [("sprung_slab", "run/mech_scalable_anchored.opts")]


def _solve(case, opts):
    mesh, fibres, bcs, xi = CASES[case]()
    with petsc_options(**opts):
        ms = MechanicsSolver(mesh, fibres, bcs)
        if xi is not None:
            ms.set_activation(xi)
        ms.solve()
    return ms


@pytest.mark.parallel
def test_matis_assembly_equals_the_aij_one():
    """The MATIS Jacobian (each rank's cells in its own local matrix), summed over ranks,
    is the AIJ Jacobian at a random state, to round-off."""
    mesh, fibres, bcs, xi = _cube(3)
    ms = MechanicsSolver(mesh, fibres, bcs)
    ms.set_activation(xi)
    x = ms.solution.duplicate()
    x.setRandom()
    x.scale(0.02)
    aij = ms.space.create_matrix()
    matis = ms.space.create_matrix("is")
    ms.form.assemble_jacobian(x, aij)
    ms.form.assemble_jacobian(x, matis)
    assert matis.getType() == "is"
    diff = matis.convert("aij")
    diff.axpy(-1.0, aij)
    assert diff.norm() < 1e-13 * aij.norm()


@pytest.mark.parallel
@pytest.mark.parametrize("case,path", SOLVES)
def test_bddc_takes_the_direct_solvers_newton_iterates(case, path):
    """The BDDC options file with the Krylov solve tightened to 1e-10: the same Newton
    residual history as MUMPS LU at every Newton iteration (to 1e-6 relative, far above
    the linear tolerance's effect on the quadratically converging iterates until the last
    ones near round-off), the same number of Newton iterations, the same solution."""
    direct = _solve(case, dict(_direct(), **TIGHT))
    bddc = _solve(case, dict(_scalable(path), **TIGHT))
    assert bddc.snes.getKSP().getPC().getType() == "bddc"
    assert bddc.matrix.getType() == "is"
    assert bddc.newton_iterations == direct.newton_iterations
    hd, hb = np.array(direct.history), np.array(bddc.history)
    big = hd > 1e-4 * hd[0]  # iterates before round-off dominates the residual
    assert np.abs(hb[big] - hd[big]).max() < 1e-6 * hd[big].max()
    (ud, pd), (ub, pb) = by_coordinates(direct), by_coordinates(bddc)
    assert np.abs(ub - ud).max() < 1e-8 * max(np.abs(ud).max(), 1e-300)
    assert np.abs(pb - pd).max() < 1e-7 * max(np.abs(pd).max(), 1e-300)
    assert sum(bddc.ksp_iterations) >= sum(bddc.newton_iterations)


def test_an_unknown_near_null_space_is_refused():
    """-mech_bddc_near_null_space takes rigid or translations, and says so."""
    with pytest.raises(OptionError, match="mech_bddc_near_null_space"):
        _solve("cube", dict(_scalable(), mech_bddc_near_null_space="rotations"))


def _slab_linear_iterations(faces):
    """Krylov iterations of BDDC (run/mech_scalable.opts, relative 1e-8) for the first
    Newton system of a thin slab contracting from rest (xi smooth and non-uniform), Robin
    springs of 0.05 kPa/cm on its bottom."""
    mesh = create_box(faces, (0, 0, 0), (1.0, 1.0, 0.25))
    x = mesh.coordinates
    xi = -0.05 * (1 + np.sin(np.pi * x[:, 0]) * np.cos(0.5 * np.pi * x[:, 1]))
    bcs = [BoundaryCondition("normal", lab) for lab in ("xmin", "ymin")]
    bcs.append(BoundaryCondition("robin", "zmin", 0.05))
    opts = dict(_scalable(), mech_snes_max_it=1, mech_max_step_cuts=0, mech_load_steps=1)
    with petsc_options(**opts):
        ms = MechanicsSolver(mesh, np.tile(FRAME, (mesh.num_cells, 1)), bcs)
        ms.set_activation(xi)
        try:
            ms.solve()
        except SolverDivergedError:  # one Newton iteration: only its linear solve counts
            pass
    reason = ms.snes.getKSP().getConvergedReason()
    assert reason > 0, f"the linear solve did not converge ({reason})"
    return ms.snes.getKSP().getIterationNumber()


@pytest.mark.parallel
def test_bddc_iterations_barely_grow_under_refinement():
    """The first Newton system of the slab, then of the slab refined once: on one rank (one
    subdomain, a direct solver) at most 2 Krylov iterations; on several, the iterations grow
    by less than the target's 1.3 per halving of h (the theory's (1 + log(H/h))^2)."""
    coarse = _slab_linear_iterations((8, 8, 2))
    fine = _slab_linear_iterations((16, 16, 4))
    if init().COMM_WORLD.getSize() == 1:
        assert coarse <= 2 and fine <= 2, (coarse, fine)
    assert fine <= 1.3 * coarse, (coarse, fine)
