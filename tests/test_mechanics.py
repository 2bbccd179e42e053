"""Incompressible active-strain mechanics (three-field, Pi condensed): pointwise laws,
rest state, objectivity, patch test, Taylor tests, active contraction, 1 vs 2 ranks."""

import numpy as np
import pytest
from helpers import petsc_options
from petsc4py import PETSc

from plexem.fem.codegen import specialise
from plexem.fem.taylor import taylor_test
from plexem.mesh.build import create_box
from plexem.physics import hyperelasticity as he
from plexem.physics import materials
from plexem.solvers.mechanics import BoundaryCondition, MechanicsError, MechanicsSolver
from plexem.solvers.nonlinear import SolverDivergedError

MATERIALS = sorted(materials.MATERIALS)
FRAME = np.r_[1.0, 0, 0, 0, 1, 0, 0, 0, 1]
TIGHT = {"mech_snes_linf_atol": "1e-10"}


def _kernels(name):
    return specialise(he.KERNEL_TEMPLATE, {"material_energy": materials.get(name).energy},
                      ["stress_residual", "stress_jacobian"])


def _constants(name, active_strain=1.0, active_stress=0.0):
    prm = materials.parameter_array(materials.get(name))
    return np.concatenate([[active_strain, 0.9, 5.0, active_stress, 0.0], prm])


def _random_frame(rng):
    f = rng.standard_normal(3)
    f /= np.linalg.norm(f)
    s = rng.standard_normal(3)
    s -= (s @ f) * f
    s /= np.linalg.norm(s)
    return f, s, np.cross(f, s)


@pytest.mark.parametrize("name", MATERIALS)
@pytest.mark.parametrize("active", ["strain", "stress"])
def test_pointwise_tangent_matches_finite_differences(name, active):
    """dG/dF of the kernel against central differences of G, at a random F and frame with
    the active strain (or stress) on; G is symmetric and objective."""
    rng = np.random.default_rng(7)
    res, jac = _kernels(name)
    k = _constants(name, 1.0 if active == "strain" else 0.0, 3.0 if active == "stress" else 0)
    f, s, n = _random_frame(rng)
    a = np.concatenate([[-0.06], f, s, n])
    F = np.eye(3) + 0.15 * rng.standard_normal((3, 3))
    work = np.zeros(he.WORK_SIZE)
    G, dG = np.zeros((3, 3)), np.zeros((3, 3, 3, 3))
    jac(F, a, np.zeros(3), k, G, dG, work)
    fd = np.zeros_like(dG)
    eps = 1e-6
    for kc in range(3):
        for L in range(3):
            Gp, Gm = np.zeros((3, 3)), np.zeros((3, 3))
            Fp, Fm = F.copy(), F.copy()
            Fp[kc, L] += eps
            Fm[kc, L] -= eps
            res(Fp, a, np.zeros(3), k, Gp, work)
            res(Fm, a, np.zeros(3), k, Gm, work)
            fd[:, :, kc, L] = (Gp - Gm) / (2 * eps)
    assert np.abs(fd - dG).max() < 1e-7 * np.abs(dG).max()
    assert np.abs(G - G.T).max() < 1e-12 * np.abs(G).max()
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    GQ = np.zeros((3, 3))
    res(Q @ F, a, np.zeros(3), k, GQ, work)
    assert np.abs(GQ - Q @ G @ Q.T).max() < 1e-12 * np.abs(G).max()


def test_active_strain_invariants_match_model_formulas():
    """c = frame components of C_E reproduce MODEL.md's I1E, I4fE, I4sE, I8fsE."""
    rng = np.random.default_rng(3)
    f, s, n = _random_frame(rng)
    frame = np.array([f, s, n])
    F = np.eye(3) + 0.2 * rng.standard_normal((3, 3))
    C = F.T @ F
    g0, K0, xi = 0.9, 5.0, -0.07
    gf, gn = g0 * xi, K0 * g0 * xi
    gs = 1 / ((1 + gf) * (1 + gn)) - 1
    g = np.array([1 + gf, 1 + gs, 1 + gn])
    A = np.zeros((6, 3, 3))
    he.structural_tensors(frame, g, A)
    c = np.zeros(6)
    he.elastic_components(F, A, c)
    a_ = [gi * (gi + 2) / (gi + 1) ** 2 for gi in (gf, gs, gn)]
    I1, I4f, I4s, I8 = np.trace(C), f @ C @ f, s @ C @ s, f @ C @ s
    assert c[0] + c[1] + c[2] == pytest.approx(
        (1 - a_[2]) * I1 + (a_[2] - a_[0]) * I4f + (a_[2] - a_[1]) * I4s, rel=1e-13)
    assert c[0] == pytest.approx(I4f / (1 + gf) ** 2, rel=1e-13)
    assert c[1] == pytest.approx(I4s / (1 + gs) ** 2, rel=1e-13)
    assert c[3] == pytest.approx(I8 / ((1 + gf) * (1 + gs)), rel=1e-13)
    assert (1 + gf) * (1 + gs) * (1 + gn) == pytest.approx(1.0, rel=1e-14)


def _box(n=3, comm=None):
    return create_box((n, n, n), (0, 0, 0), (1, 1, 1), comm=comm)


def _fibres(mesh):
    return np.tile(FRAME, (mesh.num_cells, 1))


def _symmetry_bcs():
    return [BoundaryCondition("normal", lab) for lab in ("xmin", "ymin", "zmin")]


FORMULATIONS = ["two_field", "three_field"]


@pytest.mark.parallel
@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize("name", MATERIALS)
def test_rest_state_has_zero_residual(name, formulation):
    mesh = _box()
    ms = MechanicsSolver(mesh, _fibres(mesh), _symmetry_bcs(), material=name,
                         formulation=formulation)
    r = ms.residual_vec.duplicate()
    ms._residual(ms.snes, ms.solution, r)
    assert r.norm(PETSc.NormType.NORM_INFINITY) < 1e-13
    stress = ms.cell_fields()["stress"]
    assert np.abs(stress).max() < 1e-13


@pytest.mark.parallel
@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_rigid_rotation_is_stress_free(formulation):
    """u = (R - I) X with p = 0: zero Kirchhoff stress and zero residual (objectivity of
    the discrete equations)."""
    mesh = _box()
    ms = MechanicsSolver(mesh, _fibres(mesh), [], material="holzapfel_ogden",
                         formulation=formulation)
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, c, s],
                                                                 [0, -s, c]])
    ms.space.interpolate({"displacement": lambda x: x @ (R - np.eye(3)).T}, ms.solution)
    r = ms.residual_vec.duplicate()
    ms._residual(ms.snes, ms.solution, r)
    assert r.norm(PETSc.NormType.NORM_INFINITY) < 1e-12
    fields = ms.cell_fields()
    assert np.abs(fields["stress"]).max() < 1e-12
    assert np.abs(fields["J"] - 1).max() < 1e-12


@pytest.mark.parallel
@pytest.mark.parametrize("name", ["holzapfel_ogden", "guccione"])
def test_homogeneous_deformation_is_reproduced(name):
    """Patch test: symmetry planes and the traction P N of a homogeneous isochoric
    stretch on the other faces give back that deformation exactly (nodes, p = 0, Pi)."""
    lam = 1.1
    F0 = np.diag([lam, 1 / np.sqrt(lam), 1 / np.sqrt(lam)])
    res, _ = _kernels(name)
    G = np.zeros((3, 3))
    k = _constants(name, 0.0)
    # p_ref as the solver defines it (G(I) = p_ref I), then G(F0) of the solver's kernel.
    G_rest = np.zeros((3, 3))
    a = np.concatenate([[0.0], FRAME])
    res(np.eye(3), a, np.zeros(3), k, G_rest, np.zeros(he.WORK_SIZE))
    k[he.K_P_REF] = G_rest[0, 0]
    res(F0, a, np.zeros(3), k, G, np.zeros(he.WORK_SIZE))
    P = G @ np.linalg.inv(F0).T
    bcs = _symmetry_bcs() + [BoundaryCondition("traction", lab, P[:, i])
                             for i, lab in enumerate(("xmax", "ymax", "zmax"))]
    mesh = _box()
    with petsc_options(**TIGHT, mech_load_steps=2):
        ms = MechanicsSolver(mesh, _fibres(mesh), bcs, material=name)
        ms.solve()
    u = ms.displacement()
    assert np.abs(u - mesh.coordinates @ (F0 - np.eye(3)).T).max() < 1e-9
    assert np.abs(ms.pressure()).max() < 1e-8
    assert np.abs(ms.cell_fields()["stress"] - G.ravel()).max() < 1e-8 * np.abs(G).max()


@pytest.mark.parallel
@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize("name", MATERIALS)
def test_jacobian_taylor_slope_two(name, formulation):
    """The exact Jacobian with active strain, a follower pressure and Robin springs, at a
    random state: Taylor remainder slope 2."""
    mesh = _box(3)
    bcs = [BoundaryCondition("dirichlet", "xmin"),
           BoundaryCondition("pressure", "zmax", 0.3),
           BoundaryCondition("robin", "ymax", eta_linear=(0.5, 2.0, 0, 0.0, 1.0)),
           BoundaryCondition("robin", "xmax", 0.7)]
    ms = MechanicsSolver(mesh, _fibres(mesh), bcs, material=name, formulation=formulation)
    rng = np.random.default_rng(11 + mesh.comm.rank)
    ms.set_activation(-0.04 * (1 + mesh.coordinates[:, 0]))
    ms._update_loads()
    u = ms.space.interpolate({
        "displacement": lambda x: 0.05 * np.sin(3 * x + np.array([0.3, 1.1, 2.0])),
        "pressure": lambda x: 0.2 * np.cos(2 * x[:, 0])})
    du = u.duplicate()
    du.setArray(rng.standard_normal(du.getLocalSize()))

    def residual(x, r):
        ms._residual(ms.snes, x, r)

    def jacobian(x, _):
        return ms.form.assemble_jacobian(x, ms.matrix)

    _, err, slopes, _ = taylor_test(residual, jacobian, u, du)
    assert slopes.min() > 1.9, slopes


@pytest.mark.parallel
def test_active_contraction_shortens_fibres_and_conserves_volume():
    """A cube with uniform xi < 0 and symmetry planes: the fibre direction shortens to
    1 + gamma_f, the cell means of J are 1 to Newton tolerance."""
    mesh = _box(3)
    with petsc_options(**TIGHT):
        ms = MechanicsSolver(mesh, _fibres(mesh), _symmetry_bcs())
        xi = -0.08
        ms.set_activation(np.full(mesh.num_vertices, xi))
        ms.solve()
    fields = ms.cell_fields()
    assert np.abs(fields["J"] - 1).max() < 1e-9
    assert fields["fibre_stretch"] == pytest.approx(1 + 0.9 * xi, abs=1e-9)


@pytest.mark.parallel
def test_active_contraction_agrees_on_one_and_two_ranks(comm):
    """Nonuniform xi, Robin springs: nodal displacements on this communicator equal those
    of the same problem solved on one rank (matched by coordinates) to 1e-8."""
    def solve(c):
        mesh = create_box((4, 3, 3), (0, 0, 0), (1, 0.75, 0.75), comm=c)
        bcs = _symmetry_bcs()[:1] + [BoundaryCondition("robin", "xmax", 0.5),
                                     BoundaryCondition("normal", "ymin"),
                                     BoundaryCondition("normal", "zmin")]
        with petsc_options(**TIGHT, mech_load_steps=2):
            ms = MechanicsSolver(mesh, _fibres(mesh), bcs)
            ms.set_activation(-0.1 * np.exp(-mesh.coordinates[:, 0]))
            ms.solve()
        return mesh.coordinates, ms.displacement()

    x, u = solve(PETSc.COMM_WORLD)
    xs, us = solve(PETSc.COMM_SELF)
    key = {tuple(np.round(p, 9)): i for i, p in enumerate(xs)}
    idx = np.array([key[tuple(np.round(p, 9))] for p in x])
    assert np.abs(u - us[idx]).max() < 1e-8
    assert np.abs(us).max() > 1e-3  # it did deform


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_hourglass_modes_of_the_three_field_method_at_rest(formulation):
    """With Pi in P0 the linearised stress is only seen through cell means, so at a
    stress-free state the Jacobian is singular (Q1 hourglass modes); the two-field method
    with full quadrature is not."""
    mesh = _box()
    bcs = _symmetry_bcs() + [BoundaryCondition("traction", lab, (0.0, 0.0, 0.0))
                             for lab in ("xmax", "ymax", "zmax")]
    ms = MechanicsSolver(mesh, _fibres(mesh), bcs, formulation=formulation)
    A = ms.form.assemble_jacobian(ms.solution, ms.matrix).convert("dense").getDenseArray()
    sv = np.linalg.svd(A, compute_uv=False)
    null = int((sv < 1e-12 * sv[0]).sum())
    if formulation == "three_field":
        assert null > 0
    else:
        assert null == 0 and sv[-1] > 1e-4 * sv[0]


def test_bad_input_is_reported_clearly():
    mesh = _box(2)
    with pytest.raises(MechanicsError, match="unknown material 'rubber'.*holzapfel_ogden"):
        MechanicsSolver(mesh, _fibres(mesh), material="rubber")
    with pytest.raises(MechanicsError, match="-ho_af"):
        MechanicsSolver(mesh, _fibres(mesh), material_values={"af": -1.0})
    with pytest.raises(MechanicsError, match="unknown type 'glue'"):
        BoundaryCondition("glue", "xmin")
    with pytest.raises(Exception, match="label 'nowhere'"):
        MechanicsSolver(mesh, _fibres(mesh), [BoundaryCondition("pressure", "nowhere", 1.0)])
    with pytest.raises(MechanicsError, match="fibres must be"):
        MechanicsSolver(mesh, np.zeros((3, 9)))


def test_inverting_load_cuts_steps_then_fails_clearly():
    """A follower pressure far beyond what the cube can carry inverts elements: the solver
    cuts the step, then raises naming the last converged load factor."""
    mesh = _box(2)
    bcs = _symmetry_bcs() + [BoundaryCondition("pressure", "xmax", 1e4)]
    with petsc_options(mech_max_step_cuts=2, mech_snes_max_it=8):
        ms = MechanicsSolver(mesh, _fibres(mesh), bcs, material="neo_hookean")
        with pytest.raises(SolverDivergedError, match="last converged factor"):
            ms.solve()


def test_ring_manufactured_solution_converges_at_first_order(tmp_path):
    """The paper's first test (run/mms_ring.opts) with a neo-Hookean law, 3 levels
    (80, 640, 4864 cells): u converges at rate 1 in H1 (Q1); Pi and p in L2 at least at
    rate 1, the paper's estimate (measured: Pi 1.17, p 1.96, i.e. faster on these
    meshes).  With the paper's Holzapfel-Ogden
    parameters the exact stress reaches 1e8 kPa (L2 norm 1.5e6) and these levels are
    pre-asymptotic: see the issue notes."""
    from helpers import run_plexem, summary

    out = tmp_path / "mms"
    proc = run_plexem(["-options_file", "run/mms_ring.opts", "-output_dir", str(out),
                       "-mms_refinements", "3", "-mech_material", "neo_hookean"])
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    s = summary(out)
    assert len(s["h"]) == 3
    assert abs(s["rate_u_h1"] - 1) < 0.1, s
    assert s["rate_pi_l2"] > 0.9, s
    assert s["rate_p_l2"] > 0.9, s
    assert (out / "mms_ring_errors.png").exists()


@pytest.mark.parallel
def test_fieldsplit_gamg_solver_agrees_with_the_direct_one():
    """run/mech.opts (FGMRES, Schur fieldsplit, GAMG with the rigid-body near-null space on
    the displacement) gives the MUMPS solution of the active cube to 1e-7."""
    from helpers import options_from_file

    def solve(opts):
        mesh = _box(4)
        with petsc_options(**opts):
            ms = MechanicsSolver(mesh, _fibres(mesh), _symmetry_bcs())
            ms.set_activation(np.full(mesh.num_vertices, -0.06) * (1 + mesh.coordinates[:, 1]))
            ms.solve()
            assert ms.snes.getKSP().getPC().getType() == opts.get("mech_pc_type", "lu")
        # Two distributions of the same mesh may place and order the vertices differently:
        # gather every rank's vertices and sort the displacements by coordinates.
        comm = mesh.comm
        x = np.concatenate(comm.allgather(np.round(mesh.coordinates, 9)))
        u = np.concatenate(comm.allgather(ms.displacement()))
        x, first = np.unique(x, axis=0, return_index=True)
        return u[first], ms.ksp_iterations

    fs = dict(options_from_file("run/mech_newton.opts"))
    fs.update(options_from_file("run/mech.opts"))
    fs.pop("options_file")
    fs["mech_ksp_rtol"] = "1e-10"
    fs["mech_snes_linf_atol"] = "1e-10"
    u_fs, ksp = solve(fs)
    u_lu, _ = solve({"mech_snes_linf_atol": "1e-10", "mech_load_steps": fs["mech_load_steps"]})
    assert np.abs(u_fs - u_lu).max() < 1e-7
    assert sum(ksp) > 0


def test_cantilever_tip_converges_under_refinement(tmp_path):
    """The community cantilever (run/beam.opts, Guccione, follower pressure 0.004 kPa on
    z = 0) at 20x2x2, 40x4x4 and 80x8x8 cells: the beam bends up (+z), stays symmetric in
    y, and the tip position's change falls with refinement (measured 0.102 then 0.034 mm;
    the 10x1x1 mesh is pre-asymptotic: Q1/P0 in bending)."""
    from helpers import run_plexem, summary

    out = tmp_path / "beam"
    proc = run_plexem(["-options_file", "run/beam.opts", "-output_dir", str(out),
                       "-mesh_box_faces", "20,2,2", "-beam_refinements", "3"])
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    tips = np.array(summary(out)["tip_positions"])
    assert (tips[:, 2] > 3.5).all() and np.abs(tips[:, 1] - 0.5).max() < 1e-10
    steps = np.linalg.norm(np.diff(tips, axis=0), axis=1)
    assert steps[1] < 0.5 * steps[0], tips
    assert (out / "beam.xdmf").exists()
