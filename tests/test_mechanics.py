"""Incompressible active-strain mechanics (three-field, Pi condensed): pointwise laws,
rest state, objectivity, patch test, Taylor tests, active contraction, 1 vs 2 ranks; u.n = g
on curved faces (the nodal change of basis of plexem.fem.frames); the ring MMS."""

import json

import numba
import numpy as np
import pytest
from helpers import by_coordinates, petsc_options
from mpi4py import MPI
from petsc4py import PETSc

from plexem.experiments.mms_ring import p0_best_approximation
from plexem.fem.assembly import Form
from plexem.fem.codegen import specialise
from plexem.fem.taylor import taylor_test
from plexem.mesh.build import create_box
from plexem.physics import hyperelasticity as he
from plexem.physics import materials
from plexem.physics.templates import stress_kernels
from plexem.solvers.mechanics import BoundaryCondition, MechanicsError, MechanicsSolver
from plexem.solvers.nonlinear import NonlinearSolver, SolverDivergedError

MATERIALS = sorted(materials.MATERIALS)
FRAME = np.r_[1.0, 0, 0, 0, 1, 0, 0, 0, 1]
TIGHT = {"mech_snes_linf_atol": "1e-10"}


def _kernels(name):
    return specialise(stress_kernels, {"material_energy": materials.get(name).energy},
                      ["stress_residual", "stress_jacobian"])


def _constants(name, active_strain=1.0, active_stress=0.0):
    prm = materials.parameter_array(materials.get(name))
    k = np.zeros(he.K_MATERIAL + len(prm))
    k[[he.K_ACTIVE_STRAIN, he.K_GAMMA0, he.K_K0, he.K_ACTIVE_STRESS]] = \
        active_strain, 0.9, 5.0, active_stress
    k[he.K_MATERIAL:] = prm
    return k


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


@numba.njit
def _views_of(work):
    a = he.scratch_view(work, 9, (6, 3, 3))
    b = he.scratch_view(work, 192, (6, 6))
    a[2, 1, 0] = -1.0  # writes reach work
    return a, b


def test_scratch_views_share_the_work_array_and_short_work_is_refused():
    """he.scratch_view (the kernels' unchecked views into their work array) gives the same
    arrays as slicing and reshaping, shares the memory (also with views returned to
    Python), and the kernels refuse a work array shorter than WORK_SIZE."""
    work = np.arange(float(he.WORK_SIZE))
    expect = work.copy()
    a, b = _views_of(work)
    expect[9 + 2 * 9 + 1 * 3] = -1.0
    assert a.shape == (6, 3, 3) and a.strides == (72, 24, 8)
    assert np.array_equal(a, expect[9:63].reshape(6, 3, 3))
    assert np.array_equal(b, expect[192:228].reshape(6, 6))
    assert np.array_equal(work, expect)
    b[0, 0] = 5.0
    assert work[192] == 5.0
    res, _ = _kernels("holzapfel_ogden")
    k = _constants("holzapfel_ogden")
    a = np.concatenate([[0.0], FRAME])
    with pytest.raises(ValueError, match="WORK_SIZE"):
        res(np.eye(3), a, np.zeros(3), k, np.zeros((3, 3)), np.zeros(he.WORK_SIZE - 30))


def test_active_strain_invariants_match_model_formulas():
    """c = frame components of C_E reproduce docs/model.md's I1E, I4fE, I4sE, I8fsE."""
    rng = np.random.default_rng(3)
    f, s, n = _random_frame(rng)
    frame = np.array([f, s, n])
    F = np.eye(3) + 0.2 * rng.standard_normal((3, 3))
    C = F.T @ F
    g0, K0, xi = 0.9, 5.0, -0.07
    gf, gn = g0 * xi, K0 * g0 * xi
    gs = 1 / ((1 + gf) * (1 + gn)) - 1
    g = np.array([1 + gf, 1 + gs, 1 + gn])
    E, W = np.zeros((3, 3)), np.zeros((3, 3))
    he.scaled_frame(frame, g, E)
    he.push_forward(F, E, W)
    c = np.zeros(6)
    he.elastic_components(W, c)
    # c_k = A_k : C with A_k = sym(e_i (x) e_j) / (g_i g_j), as the module doc defines them.
    for kk, (i, j) in enumerate(he.PAIRS):
        A = 0.5 * (np.outer(frame[i], frame[j]) + np.outer(frame[j], frame[i])) / (g[i] * g[j])
        assert c[kk] == pytest.approx(np.sum(A * C), rel=1e-13)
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


def _taylor_slopes(ms, u, du):
    """Taylor remainder slopes of the solver's residual and assembled Jacobian at u along du."""
    def residual(x, r):
        ms._residual(ms.snes, x, r)

    def jacobian(x, _):
        return ms.form.assemble_jacobian(x, ms.matrix)

    return taylor_test(residual, jacobian, u, du)[2]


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
    # Entries of 0.1: h du then strains the cells by at most about 1e-2 (3 cells across),
    # where the Holzapfel-Ogden exponentials (b_f = 16) are in the Taylor regime; with
    # entries of 1 the 2-rank draw gave slopes 1.83, 1.87, 1.92, 1.96 (rising to 2: exact
    # Jacobian, pre-asymptotic first steps).
    du.setArray(0.1 * rng.standard_normal(du.getLocalSize()))
    slopes = _taylor_slopes(ms, u, du)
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


def test_a_cut_step_grows_back_by_two_at_a_time():
    """A load that needs its step cut (a follower pressure of 50 on the 2^3 cube, 8 Newton
    iterations per attempt at most): after each converged step the next one is at most
    twice as long, and the solve reaches the full load."""
    mesh = _box(2)
    bcs = _symmetry_bcs() + [BoundaryCondition("pressure", "xmax", 50.0)]
    with petsc_options(mech_load_steps=1, mech_snes_max_it=8, mech_max_step_cuts=6):
        ms = MechanicsSolver(mesh, _fibres(mesh), bcs, material="neo_hookean")
        tried = []
        update = ms._update_loads

        def record(t=None):
            tried.append(ms.load_factor)
            update(t)

        ms._update_loads = record
        ms.solve()
    assert tried[-1] == 1.0 and len(ms.failed_newton_iterations) >= 3
    done = 0.0  # the last converged factor
    for now, after in zip(tried[:-1], tried[1:]):
        if after > now:  # ``now`` converged
            assert after - now <= 2.0 * (now - done) * (1 + 1e-12), tried
            done = now


def test_a_load_the_state_cannot_pass_stops_at_the_shortest_step(monkeypatch):
    """Newton fails at every factor >= 0.5 and converges below: the converged steps approach
    0.5 (each success resets the count of cuts), and the solve stops with a clear error once
    a step would be shorter than the first halved -mech_max_step_cuts times, the state at
    the last converged factor."""
    mesh = _box(2)
    with petsc_options(mech_load_steps=1, mech_max_step_cuts=4):
        ms = MechanicsSolver(mesh, _fibres(mesh), _symmetry_bcs())
        ms.set_activation(np.full(mesh.num_vertices, -0.05))
        solve = NonlinearSolver.solve

        def wall(self, u, where=""):
            if self.load_factor >= 0.5:
                raise SolverDivergedError("wall")
            return solve(self, u, where)

        monkeypatch.setattr(NonlinearSolver, "solve", wall)
        with pytest.raises(SolverDivergedError, match="shortest allowed") as err:
            ms.solve()
    assert 0.5 - 1.0 / 16 <= ms.load_factor < 0.5, str(err.value)
    assert f"last converged factor {ms.load_factor:.6g}" in str(err.value)


def test_ring_manufactured_solution_converges_at_first_order(tmp_path):
    """The paper's first test as run/mms_ring.opts runs it (neo-Hookean at the paper's
    amplitude; u.n = u_exact.n on the curved faces by the rotated basis, the exact traction
    elsewhere in the load vector, u = u_exact on a key; the perturbed ring, an independent
    irregular mesh per level), 3 levels (80, 640, 4864 cells): rate 1 for Pi in L2 and u in
    H1, the order of Q1 and of the stress on any shape-regular mesh.  The P0 pressure is
    not held to a rate: on these irregular meshes the Q1/P0 pressure converges slower than
    first order over these levels (docs/results/mms_ring); its error cannot be below the P0
    best approximation of the exact pressure on the same mesh, computed here from the
    mesh's arrays (which also ties each level's mesh identity to plexem.mesh.ring)."""
    from helpers import run_plexem, summary

    from plexem.mesh.identity import coordinate_checksum
    from plexem.mesh.ring import ring_arrays, ring_generator

    out = tmp_path / "mms"
    proc = run_plexem(["-options_file", "run/mms_ring.opts", "-output_dir", str(out),
                       "-mms_refinements", "3"])
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    s = summary(out)
    assert s["material"] == "neo_hookean" and s["amplitude"] == 1.0
    assert s["cells"] == [80, 640, 4864] and s["complete"] is True
    for key in ("pi_l2", "u_h1"):
        assert abs(s[f"rate_{key}"] - 1) < 0.1, (key, s)
    # The successive rates are the slopes between levels; the fit lies within their range.
    for key in ("pi_l2", "p_l2", "u_h1"):
        pairs = s[f"successive_rates_{key}"]
        assert len(pairs) == 2
        slopes = np.diff(np.log(s[f"error_{key}"])) / np.diff(np.log(s["h"]))
        assert np.allclose(pairs, slopes, rtol=1e-12)
        assert min(pairs) - 1e-12 <= s[f"rate_{key}"] <= max(pairs) + 1e-12
    assert len(s["meshes"]) == 3 and s["mesh"] == s["meshes"][-1]
    for k, (identity, error_p) in enumerate(zip(s["meshes"], s["error_p_l2"])):
        points, hexes, _ = ring_arrays(0.125 / 2 ** k, layout="perturbed")
        assert identity["generator"] == ring_generator("perturbed")
        assert identity["checksum"] == coordinate_checksum(points)
        assert identity["cells"] == s["cells"][k] == len(hexes)
        assert error_p >= p0_best_approximation(points, hexes)
    assert "u.n = u_exact.n" in s["boundary_conditions"]
    assert s["unstable_directions"] == [0, 0, 0]
    assert s["exact_ellipticity"]["volume_fraction_lost"] == 0.0
    assert (out / "mms_ring_errors.png").exists()


def _solve_active_cube(opts):
    """The active cube on 4^3 cells (xi = -0.06 (1 + y), symmetry planes) solved under the
    options ``opts``; returns the solver."""
    mesh = _box(4)
    with petsc_options(**opts):
        ms = MechanicsSolver(mesh, _fibres(mesh), _symmetry_bcs())
        ms.set_activation(np.full(mesh.num_vertices, -0.06) * (1 + mesh.coordinates[:, 1]))
        ms.solve()
    return ms


def test_ring_mms_load_steps_follow_the_manufactured_amplitude():
    """The ring MMS at the paper's amplitude with Holzapfel-Ogden (80 cells): the load steps
    solve the manufactured problems of amplitudes lam (MechanicsSolver.set_load_path) and
    converge, ending with the amplitude-1 loads; scaling the amplitude-1 loads by lam
    instead fails (measured: an element inverts at factor 1/128, the exact stress being
    exponential in the amplitude)."""
    from plexem.experiments.mms_ring import solve_level
    from plexem.physics import mechanics_mms as mms

    mesh = _ring()
    opts = dict(mech_snes_linesearch_type="basic", mech_load_steps=2, mech_snes_linf_rtol=1e-12)
    with petsc_options(**opts):
        ms, kernels, consts, its = solve_level(mesh, "holzapfel_ogden", 1.0)
        assert ms.load_factor == 1.0 and consts[-1] == 1.0
        load1 = ms.space.create_global_vec()
        Form(ms.space, kernels["load_residual"], None, constants=consts, aux=ms.aux,
             quadrature_order=3).assemble_residual(ms.solution, load1)
        assert (ms.body_load - load1).norm() <= 1e-12 * load1.norm()
        r = ms.residual_vec.duplicate()
        ms.snes.computeFunction(ms.solution, r)
        rinf = r.norm(PETSc.NormType.NORM_INFINITY)
        assert rinf < 1e-7 + 1e-12 * load1.norm(PETSc.NormType.NORM_INFINITY)
        # The key's Dirichlet values are the amplitude-1 exact displacement.
        x = mesh.coordinates
        key = np.flatnonzero((np.abs(np.degrees(np.arctan2(x[:, 2], x[:, 0]))) < 10)
                             & (np.hypot(x[:, 0], x[:, 2]) > 0.5 - 1e-6))
        assert len(key) > 0
        exact = mms.exact_displacement_numpy(x[key], 1.0)
        assert np.abs(ms.displacement()[key] - exact).max() < 1e-10
        with pytest.raises(MechanicsError, match="load path: a callable"):
            ms.set_load_path(1.0)
        # The same loads scaled linearly by the load factor (no path): Newton fails.
        linear = MechanicsSolver(mesh, ms.fibres, ms.bcs, material="holzapfel_ogden")
        linear.set_body_load(ms.body_load)
        with pytest.raises(SolverDivergedError, match="inverted"):
            linear.solve()


def _coarse_ellipticity_sample(monkeypatch):
    """The run's ellipticity diagnosis (exact_ellipticity) on the 432 points of
    ring_sample(9, 24, 2) instead of its default 5,616 (about 10 s each run): neo-Hookean's
    margin is the shear modulus at every point, so none is lost on any sample, and on this
    sample Holzapfel-Ogden at the paper's amplitude loses 3% to 20% of the ring
    (test_exact_ring_state_loses_strong_ellipticity_with_holzapfel_ogden), so the tests that
    use it check the same summary entries and messages."""
    from plexem.experiments import mms_ring

    sample = mms_ring.ring_sample
    monkeypatch.setattr(mms_ring, "ring_sample",
                        lambda: sample(radial=9, around=24, layers=2))


def test_ring_mms_keeps_the_converged_levels_when_a_finer_one_fails(tmp_path, monkeypatch):
    """A level whose Newton fails (the paper's Holzapfel-Ogden case failed at 38,912 cells)
    leaves summary.json with the converged levels, their errors and the failure, and the
    run fails naming the level and the file."""
    from plexem.experiments import mms_ring

    real = mms_ring.solve_level

    def fail_after_two(mesh, material, amplitude=1.0):
        if mesh.num_global_cells > 640:
            raise SolverDivergedError("mech_: a diverged Newton (test)")
        return real(mesh, material, amplitude)

    monkeypatch.setattr(mms_ring, "solve_level", fail_after_two)
    _coarse_ellipticity_sample(monkeypatch)
    opts = dict(mesh_type="ring", mesh_size=0.125, mms_refinements=4,
                mech_material="neo_hookean", mech_snes_linesearch_type="basic")
    with petsc_options(**opts):
        with pytest.raises(SolverDivergedError, match=r"level 2 \(4864 cells\).*2 converged"):
            mms_ring.run(str(tmp_path), MPI.COMM_WORLD)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["complete"] is False and s["cells"] == [80, 640]
    assert s["failed_level"]["level"] == 2 and "test" in s["failed_level"]["error"]
    assert len(s["error_u_h1"]) == 2 and s["error_u_h1"][1] < s["error_u_h1"][0]
    assert len(s["successive_rates_u_h1"]) == 1
    assert [m["cells"] for m in s["meshes"]] == [80, 640] and s["mesh"] == s["meshes"][-1]
    assert s["failed_level"]["mesh"]["cells"] == 4864
    assert s["failed_level"]["mesh"]["generator"] == "plexem.mesh.ring polar 1"
    assert s["exact_ellipticity"]["volume_fraction_lost"] == 0.0
    assert (tmp_path / "mms_ring.xdmf").exists() and (tmp_path / "mms_ring_errors.png").exists()


def test_ring_mms_reports_a_failed_first_level_with_its_diagnosis(tmp_path, monkeypatch,
                                                                  capsys):
    """-mms_stop_at_failure report (run/mms_ring_paper.opts): a level that does not
    converge ends the run normally, with the failure, the ellipticity diagnosis (computed
    on a bare solver when no level converged) and one message naming both; with
    Holzapfel-Ogden at the paper's amplitude the exact state is not strongly elliptic.  A
    bad value is refused naming the option."""
    from plexem.experiments import mms_ring
    from plexem.options import OptionError

    def fail(mesh, material, amplitude=1.0):
        raise SolverDivergedError("mech_: a diverged Newton (test)")

    monkeypatch.setattr(mms_ring, "solve_level", fail)
    _coarse_ellipticity_sample(monkeypatch)
    opts = dict(mesh_type="ring", mesh_size=0.125, mesh_ring_layout="perturbed",
                mms_refinements=2, mech_material="holzapfel_ogden", mms_amplitude=1.0)
    with petsc_options(**opts, mms_stop_at_failure="ignore"):
        with pytest.raises(OptionError, match="-mms_stop_at_failure: 'ignore' is not one "
                                              "of error, report"):
            mms_ring.run(str(tmp_path), MPI.COMM_WORLD)
    with petsc_options(**opts, mms_stop_at_failure="report"):
        s = mms_ring.run(str(tmp_path), MPI.COMM_WORLD)
    assert json.loads((tmp_path / "summary.json").read_text()) == s
    assert s["complete"] is False and s["cells"] == [] and s["meshes"] == []
    assert s["mesh"] is None
    assert s["failed_level"]["level"] == 0 and s["failed_level"]["mesh"]["cells"] == 80
    assert s["failed_level"]["mesh"]["generator"] == "plexem.mesh.ring perturbed 1"
    lost = s["exact_ellipticity"]["volume_fraction_lost"]
    assert lost > 0 and s["exact_ellipticity"]["min_margin"] < 0
    text = capsys.readouterr().out
    assert "mms_ring: level 0 (80 cells) did not converge" in text
    assert f"not strongly elliptic with holzapfel_ogden on {100 * lost:.1f}% of the ring" in text
    assert "a diverged Newton (test)" in text


def test_exact_ring_state_loses_strong_ellipticity_with_holzapfel_ogden():
    """plexem.experiments.mms_ring.ellipticity_margins: for neo-Hookean the constrained
    acoustic tensor's smallest eigenvalue is the shear modulus at any F (here mu = 1 kPa
    at the paper's amplitude), which checks the difference tangent and the projection on
    m orthogonal to F^-T N.  Holzapfel-Ogden's exact state is strongly elliptic at
    amplitude 0.1 but not at the paper's amplitude 1 (measured on ring_sample's 5,616
    points: lost on 8.7% of the ring, 3.1% at amplitude 0.5, none at 0.25 where the
    smallest margin is 5e-4), so there the continuous problem itself is ill-posed."""
    from plexem.experiments.mms_ring import ellipticity_margins, ring_sample
    from plexem.physics import mechanics_mms as mms

    mesh = _ring()
    frames = mms.ring_frame(mesh.coordinates[mesh.cell_vertices].mean(axis=1))
    points, weights = ring_sample(radial=9, around=24, layers=2)
    neo = MechanicsSolver(mesh, frames, [], material="neo_hookean")
    raw = ellipticity_margins(neo, 1.0, points, directions=100, normalise=False)
    assert np.abs(raw - 1.0).max() < 1e-6, np.abs(raw - 1.0).max()
    ho = MechanicsSolver(mesh, frames, [], material="holzapfel_ogden")
    assert ellipticity_margins(ho, 0.1, points, directions=200).min() > 0
    lost = ellipticity_margins(ho, 1.0, points, directions=200) < 0
    assert 0.03 < weights[lost].sum() / weights.sum() < 0.2, weights[lost].sum() / weights.sum()


def _constrained_hessian_negatives(ms):
    """Negative eigenvalues of the energy's Hessian on the incompressibility constraint,
    Z^T A Z with Z a basis of the kernel of C^T, from the dense Jacobian [A C; C^T 0]
    (serial; numpy)."""
    jac = ms.space.create_matrix()
    ms.form.assemble_jacobian(ms.solution, jac)
    dense = jac.convert("dense").getDenseArray().copy()
    comp = ms._owned_field_marks()
    u, p = comp < 3, comp == 3
    a, c = dense[np.ix_(u, u)], dense[np.ix_(u, p)]
    _, sv, vt = np.linalg.svd(c.T)
    assert sv.min() > 1e-10 * sv.max()  # C of full rank: Sylvester's count applies
    z = vt[p.sum():].T
    hessian = z.T @ a @ z
    return int((np.linalg.eigvalsh(0.5 * (hessian + hessian.T)) < 0).sum())


def test_unstable_directions_count_the_constrained_hessian_negatives():
    """MechanicsSolver.unstable_directions (MUMPS' inertia of the saddle-point Jacobian
    minus the pressure count) equals the number of negative eigenvalues of the energy's
    Hessian on the constraint, computed densely.  On the 80-cell ring MMS, neo-Hookean at
    the paper's amplitude is stable; Holzapfel-Ogden at amplitude 0.5 is a saddle with one
    unstable direction (measured; at 0.1 and 0.25 none), i.e. the paper's manufactured
    state is not a minimum of the energy there; a follower pressure is refused."""
    from plexem.experiments.mms_ring import solve_level

    mesh = _ring()
    opts = dict(mech_load_steps=2, mech_snes_linf_rtol=1e-12)
    found = {}
    for material, amplitude in (("neo_hookean", 1.0), ("holzapfel_ogden", 0.25),
                                ("holzapfel_ogden", 0.5)):
        with petsc_options(**opts):
            ms, _, _, _ = solve_level(mesh, material, amplitude)
        found[material, amplitude] = ms.unstable_directions()
        assert found[material, amplitude] == _constrained_hessian_negatives(ms)
    assert found == {("neo_hookean", 1.0): 0, ("holzapfel_ogden", 0.25): 0,
                     ("holzapfel_ogden", 0.5): 1}, found
    box = _box(2)
    follower = MechanicsSolver(box, _fibres(box),
                               _symmetry_bcs() + [BoundaryCondition("pressure", "xmax", 0.1)])
    with pytest.raises(MechanicsError, match="unstable_directions needs a symmetric"):
        follower.unstable_directions()


@pytest.mark.parallel
def test_unstable_directions_agree_on_one_and_two_ranks():
    """The inertia count of the distributed MUMPS LDL^T is the serial one (the 80-cell ring,
    Holzapfel-Ogden at amplitude 0.5: one unstable direction)."""
    from plexem.experiments.mms_ring import solve_level

    with petsc_options(mech_load_steps=2, mech_snes_linf_rtol=1e-12):
        ms, _, _, _ = solve_level(_ring(), "holzapfel_ogden", 0.5)
    assert ms.unstable_directions() == 1


@pytest.mark.parallel
def test_fieldsplit_gamg_solver_agrees_with_the_direct_one():
    """run/mech.opts (FGMRES, Schur fieldsplit, GAMG with the rigid-body near-null space on
    the displacement) gives the MUMPS solution of the active cube to 1e-7."""
    from helpers import options_from_file

    def solve(opts):
        ms = _solve_active_cube(opts)
        assert ms.snes.getKSP().getPC().getType() == opts.get("mech_pc_type", "lu")
        return by_coordinates(ms)[0], ms.ksp_iterations

    fs = dict(options_from_file("run/mech_newton.opts"))
    fs.update(options_from_file("run/mech.opts"))
    fs.pop("options_file")
    fs["mech_ksp_rtol"] = "1e-10"
    fs["mech_snes_linf_atol"] = "1e-10"
    u_fs, ksp = solve(fs)
    u_lu, _ = solve({"mech_snes_linf_atol": "1e-10", "mech_load_steps": fs["mech_load_steps"]})
    assert np.abs(u_fs - u_lu).max() < 1e-7
    assert sum(ksp) > 0


@pytest.mark.parallel
def test_reused_factorisation_rebuilt_when_stale_keeps_newton_and_solution():
    """run/mech_lagged_lu.opts (MUMPS LU reused over Newton iterations, GMRES) with a lag so
    long and a Krylov limit so short that the stale factorisation fails: each failure makes
    Newton go on with a fresh one (no step is cut), the Newton iterations per load step and
    the solution are those of a fresh LU at every iteration (to 1e-9; GMRES to 1e-8 here, so
    that each Newton step is the exact one).  The file as it is (an inexact Newton, GMRES to
    1e-4) reuses the factorisation and reaches the same solution."""
    from helpers import options_from_file

    solve = _solve_active_cube
    tight = {"mech_snes_linf_atol": "1e-10", "mech_load_steps": "2"}
    as_file = dict(options_from_file("run/mech_lagged_lu.opts"))
    as_file.pop("options_file")
    lagged = dict(as_file, **tight)
    lagged.update(mech_snes_lag_preconditioner="100", mech_ksp_max_it="2", mech_ksp_rtol="1e-8")
    fresh = solve(tight)
    reused = solve(lagged)
    assert fresh.preconditioner_rebuilds == 0
    assert reused.preconditioner_rebuilds >= 2
    assert reused.failed_newton_iterations == [] and len(reused.newton_iterations) == 2
    assert reused.newton_iterations == fresh.newton_iterations
    u_fresh, u_reused = by_coordinates(fresh)[0], by_coordinates(reused)[0]
    assert np.abs(u_reused - u_fresh).max() < 1e-9
    # With a lag of 2 and the file's Krylov settings: the factorisation is reused (more Krylov
    # iterations than Newton iterations), no step is cut, the solution is unchanged.
    reused = solve(dict(as_file, **tight, mech_snes_lag_preconditioner="2"))
    assert sum(reused.ksp_iterations) > sum(reused.newton_iterations)
    assert reused.failed_newton_iterations == [] and len(reused.newton_iterations) == 2
    assert np.abs(by_coordinates(reused)[0] - u_fresh).max() < 1e-9


@pytest.mark.parallel
def test_augmented_lagrangian_keeps_the_solution_and_the_taylor_slope():
    """-mech_augmented_lagrangian gamma shifts p by -gamma times each cell's mean volume
    change, which is zero at every solution: the Newton solution (u, p) is the one without
    it to 1e-8, its Jacobian passes the Taylor test, and with gamma = 2 mu the
    displacement block of the neo-Hookean cube (negative bulk stiffness -mu from the rest
    pressure) becomes positive definite: CG breaks down on it without, converges with."""
    def solve(**opts):
        mesh = _box(3)
        with petsc_options(**TIGHT, **opts):
            ms = MechanicsSolver(mesh, _fibres(mesh), _symmetry_bcs(), material="neo_hookean")
            ms.set_activation(-0.08 * (1 + mesh.coordinates[:, 1]))
            ms.solve()
        return ms

    plain, al = solve(), solve(mech_augmented_lagrangian="2.0")
    assert al.constants[he.K_AUGMENTED] == 2.0
    (u0, p0), (u1, p1) = by_coordinates(plain), by_coordinates(al)
    assert np.abs(u0 - u1).max() < 1e-8
    assert np.abs(p0 - p1).max() < 1e-8
    assert np.abs(u0).max() > 1e-2  # it did deform
    # Taylor test at a state off the solution (the shift is not zero there).
    u = al.space.interpolate({
        "displacement": lambda x: 0.05 * np.sin(3 * x + np.array([0.3, 1.1, 2.0])),
        "pressure": lambda x: 0.2 * np.cos(2 * x[:, 0])})
    du = u.duplicate()
    rng = np.random.default_rng(5 + al.mesh.comm.rank)
    du.setArray(0.1 * rng.standard_normal(du.getLocalSize()))
    slopes = _taylor_slopes(al, u, du)
    assert slopes.min() > 1.9, slopes

    def cg_on_displacement_block(ms):
        ms.form.assemble_jacobian(ms.solution, ms.matrix)
        block = ms.matrix.createSubMatrix(ms.is_displacement, ms.is_displacement)
        block.setNearNullSpace(ms.near_nullspace)
        ksp = PETSc.KSP().create(comm=block.getComm())
        ksp.setOperators(block)
        ksp.setType("cg")
        ksp.getPC().setType("none")
        ksp.setTolerances(rtol=1e-8, max_it=2000)
        b = block.createVecLeft()
        b.set(1.0)
        x = b.duplicate()
        ksp.solve(b, x)
        smallest = None
        assert block.isSymmetric(1e-10)
        if block.getComm().getSize() == 1:
            smallest = np.linalg.eigvalsh(block.convert("dense").getDenseArray()).min()
        return ksp.getConvergedReason(), smallest

    reason, smallest = cg_on_displacement_block(plain)
    assert reason < 0 and (smallest is None or smallest < 0)
    reason, smallest = cg_on_displacement_block(al)
    assert reason > 0 and (smallest is None or smallest > 0)


def test_augmented_lagrangian_input_is_checked():
    mesh = _box(2)
    with petsc_options(mech_augmented_lagrangian="1.0"), \
            pytest.raises(MechanicsError, match="-mech_augmented_lagrangian needs "
                                                "-mech_formulation two_field"):
        MechanicsSolver(mesh, _fibres(mesh), formulation="three_field")
    with petsc_options(mech_augmented_lagrangian="-1.0"), \
            pytest.raises(Exception, match="-mech_augmented_lagrangian: must be"):
        MechanicsSolver(mesh, _fibres(mesh))


def test_cholesky_is_refused_for_a_non_symmetric_jacobian():
    """LDL^T (run/mech_cholesky.opts) needs a symmetric Jacobian: the two-field method with
    rollers has one (checked on the assembled matrix), a follower pressure or a Robin spring
    (checked too) does not, and the solver refuses them naming the reason."""
    mesh = _box(2)
    for extra, symmetric in (([], True), ([BoundaryCondition("robin", "xmax", 0.5)], False),
                             ([BoundaryCondition("pressure", "xmax", 0.5)], False)):
        ms = MechanicsSolver(mesh, _fibres(mesh), _symmetry_bcs() + extra)
        assert ms.symmetric_jacobian == symmetric
        ms.set_activation(np.full(mesh.num_vertices, -0.05))
        ms._update_loads()
        u = ms.space.interpolate({"displacement": lambda x: 0.05 * np.sin(3 * x),
                                  "pressure": lambda x: 0.2 * np.cos(2 * x[:, 0])})
        ms.form.assemble_jacobian(u, ms.matrix)
        assert ms.matrix.isSymmetric(1e-10) == symmetric
        if not symmetric:
            with petsc_options(mech_pc_type="cholesky"), \
                    pytest.raises(MechanicsError, match="needs a symmetric Jacobian"):
                MechanicsSolver(mesh, _fibres(mesh), _symmetry_bcs() + extra)


@pytest.mark.parallel
def test_fieldsplit_with_augmented_lagrangian_and_pressure_mass_agrees_with_direct():
    """The augmented-Lagrangian fieldsplit (-mech_augmented_lagrangian gamma, Schur
    complement preconditioned by -W/(gamma + mu), W the P0 pressure mass) on the neo-Hookean
    cube converges to the MUMPS solution."""
    from helpers import options_from_file

    def solve(opts):
        mesh = _box(4)
        with petsc_options(**opts):
            ms = MechanicsSolver(mesh, _fibres(mesh), _symmetry_bcs(), material="neo_hookean")
            ms.set_activation(np.full(mesh.num_vertices, -0.06) * (1 + mesh.coordinates[:, 1]))
            ms.solve()
        return by_coordinates(ms)[0], ms

    fs = dict(options_from_file("run/mech_newton.opts"))
    fs.update(options_from_file("run/mech.opts"))
    fs.pop("options_file")
    fs.update(mech_ksp_rtol="1e-10", mech_snes_linf_atol="1e-10",
              mech_augmented_lagrangian="2.0", mech_schur_pressure_mass="3.0",
              mech_ksp_gmres_restart="200")
    u_fs, ms = solve(fs)
    assert ms.schur_preconditioner.getDiagonal().max()[1] < 0
    u_lu, _ = solve({"mech_snes_linf_atol": "1e-10", "mech_load_steps": fs["mech_load_steps"]})
    assert np.abs(u_fs - u_lu).max() < 1e-7
    assert sum(ms.ksp_iterations) > 0


def test_cantilever_tip_converges_under_refinement(tmp_path):
    """The cantilever of Land et al. (2015), problem 1, as run/beam.opts ships it (Guccione,
    follower pressure 0.004 kPa on z = 0; 20x2x2, 40x4x4 and 80x8x8 cells): the beam bends
    up (+z), stays symmetric in y, the tip position's change falls with refinement, and the
    finest tip height is within the spread of the benchmark's published solutions (about
    4.1 to 4.2 mm)."""
    from helpers import run_plexem, summary

    out = tmp_path / "beam"
    proc = run_plexem(["-options_file", "run/beam.opts", "-output_dir", str(out)])
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    s = summary(out)
    tips = np.array(s["tip_positions"])
    assert len(tips) == 3 and s["dofs"][0] < s["dofs"][1] < s["dofs"][2]
    assert (tips[:, 2] > 3.5).all() and np.abs(tips[:, 1] - 0.5).max() < 1e-10
    steps = np.linalg.norm(np.diff(tips, axis=0), axis=1)
    assert steps[1] < 0.5 * steps[0], tips
    assert 4.1 < tips[-1, 2] < 4.2, tips
    assert (out / "beam.xdmf").exists()


# -- u.n = g on curved boundary parts (plexem.fem.frames) -------------------------------------
def _ring(comm=None):
    from plexem.mesh.ring import create_ring

    return create_ring(size=0.125, comm=comm)


def _pin(mesh, point=(0.5, 0.0, 0.0)):
    """Label 'pin' on the ring vertex at ``point``: with u.n on the curved faces only, the
    rigid translation along y and rotation about y would be free."""
    from plexem.mesh.build import label_points

    near = np.flatnonzero(np.linalg.norm(mesh.coordinates - np.asarray(point), axis=1) < 1e-9)
    label_points(mesh.dm, "pin", near + mesh.vstart)


def _ring_fibres(mesh):
    from plexem.physics.mechanics_mms import ring_frame

    return ring_frame(mesh.coordinates[mesh.cell_vertices].mean(axis=1))


def _normal_error(ms, label, g):
    """max |u.n - g| over the vertices of ``label`` (n the vertex normal), all ranks."""
    from plexem.fem.frames import vertex_normals

    mesh = ms.mesh
    v, n = vertex_normals(mesh, label)
    u = ms.displacement()
    x = mesh.coordinates[v]
    err = np.abs(np.einsum("ij,ij->i", u[v], n) - g(x, n)) if len(v) else np.zeros(1)
    return mesh.comm.allreduce(float(err.max()), op=MPI.MAX)


@numba.njit(cache=True)
def _constant_stress_load(u, gu, a, ga, x, k, f0, f1):
    # L[v] = int P : grad v for a constant P (k, row-major): the traction P N on every face.
    for c in range(f0.shape[0]):
        f0[c] = 0.0
        for d in range(3):
            f1[c, d] = k[3 * c + d] if c < 3 else 0.0


@pytest.mark.parallel
def test_normal_condition_on_curved_faces_reproduces_a_homogeneous_deformation():
    """Patch test on the ring: u.n = (F0 - I)X.n on the curved faces and on the bottom
    (they meet at edges), the rest of the traction P(F0) N in the load vector int P : grad v,
    one vertex pinned: the solution is the homogeneous isochoric deformation F0 (nodes,
    p = 0), and u.n = g holds to round-off at every constrained vertex."""
    F0 = np.array([[1.1, 0.05, 0.0], [0.0, 1 / np.sqrt(1.1), 0.0],
                   [0.02, 0.0, 1 / np.sqrt(1.1)]])  # det 1

    def exact(x):
        return x @ (F0 - np.eye(3)).T

    def g(x, n):
        return np.einsum("ij,ij->i", exact(x), n)

    mesh = _ring()
    _pin(mesh)
    bcs = [BoundaryCondition("normal", lab, value=g) for lab in ("inner", "outer", "bottom")]
    bcs.append(BoundaryCondition("dirichlet", "pin", value=exact))
    with petsc_options(**TIGHT):
        ms = MechanicsSolver(mesh, _ring_fibres(mesh), bcs, material="neo_hookean")
        a = np.zeros(he.NAUX)
        a[he.A_FRAME:he.A_FRAME + 9] = FRAME
        G = np.zeros((3, 3))
        ms.stress_residual(F0, a, np.zeros(3), ms.constants, G, np.zeros(he.WORK_SIZE))
        P = G @ np.linalg.inv(F0).T
        load = ms.space.create_global_vec()
        Form(ms.space, _constant_stress_load, None, constants=P.ravel()).assemble_residual(
            ms.solution, load)
        ms.set_body_load(load)
        ms.solve()
    assert mesh.comm.allreduce(len(ms.space.frame_dofs)) > 0  # curved: a change of basis
    u = ms.displacement()
    assert np.abs(u - exact(mesh.coordinates)).max() < 1e-10
    assert np.abs(ms.pressure()).max() < 1e-9
    for lab in ("inner", "outer", "bottom"):
        assert _normal_error(ms, lab, g) < 1e-14


@pytest.mark.parallel
def test_inflated_ring_with_normal_conditions_agrees_on_one_and_two_ranks():
    """u.n = 0.01 on the inner face, u.n = 0 on the bottom, traction-free elsewhere
    (Holzapfel-Ogden, the ring's fibres): the constraints hold to round-off at the converged
    state and the nodal displacements on this communicator equal the one-rank ones."""
    def g_inner(x, n):
        return np.full(len(x), 0.01)

    def solve(c):
        mesh = _ring(c)
        _pin(mesh)
        bcs = [BoundaryCondition("normal", "inner", value=g_inner),
               BoundaryCondition("normal", "bottom"),
               BoundaryCondition("dirichlet", "pin", components=(2,))]
        with petsc_options(**TIGHT, mech_load_steps=2):
            ms = MechanicsSolver(mesh, _ring_fibres(mesh), bcs)
            ms.solve()
        assert _normal_error(ms, "inner", g_inner) < 1e-14
        assert _normal_error(ms, "bottom", lambda x, n: np.zeros(len(x))) < 1e-14
        return mesh.coordinates, ms.displacement()

    x, u = solve(PETSc.COMM_WORLD)
    xs, us = solve(PETSc.COMM_SELF)
    key = {tuple(np.round(p, 9)): i for i, p in enumerate(xs)}
    idx = np.array([key[tuple(np.round(p, 9))] for p in x])
    assert np.abs(u - us[idx]).max() < 1e-9
    assert np.abs(us).max() > 5e-3  # it did deform


@pytest.mark.parallel
@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_jacobian_taylor_slope_two_with_normal_conditions(formulation):
    """The Jacobian P^T A P in the rotated basis (u.n on the curved faces, a follower
    pressure on top, Robin springs on the bottom), at a random state: slope 2."""
    mesh = _ring()
    bcs = [BoundaryCondition("normal", "inner", value=lambda x, n: 0.01 * x[:, 1]),
           BoundaryCondition("normal", "outer"),
           BoundaryCondition("pressure", "top", 0.3),
           BoundaryCondition("robin", "bottom", 0.7)]
    ms = MechanicsSolver(mesh, _ring_fibres(mesh), bcs, formulation=formulation)
    ms._update_loads()
    rng = np.random.default_rng(5 + mesh.comm.rank)
    u = ms.space.interpolate({
        "displacement": lambda x: 0.02 * np.sin(5 * x + np.array([0.3, 1.1, 2.0])),
        "pressure": lambda x: 0.2 * np.cos(4 * x[:, 0])})
    du = u.duplicate()
    du.setArray(rng.standard_normal(du.getLocalSize()))
    slopes = _taylor_slopes(ms, u, du)
    assert slopes.min() > 1.9, slopes


@pytest.mark.parallel
def test_rigid_body_modes_follow_the_rotated_basis():
    """With u.n = 0 on the curved faces only, the translation along y and the rotation
    about y stay admissible: in the rotated basis (the near-null space of GAMG) they are in
    the kernel of the Jacobian at rest; the other modes are not."""
    mesh = _ring()
    bcs = [BoundaryCondition("normal", "inner"), BoundaryCondition("normal", "outer")]
    ms = MechanicsSolver(mesh, _ring_fibres(mesh), bcs, material="neo_hookean")
    A = ms.form.assemble_jacobian(ms.solution, ms.matrix)
    comp = ms._owned_field_marks()
    rows = np.flatnonzero(comp < 3)
    out = []
    for m in ms._rigid_body_modes(comp):
        v = ms.solution.duplicate()
        v.zeroEntries()
        v.getArray()[rows] = m
        w = v.duplicate()
        A.mult(v, w)
        out.append(w.norm() / (A.norm(PETSc.NormType.NORM_INFINITY) * v.norm()))
    # Modes: translations x, y, z; rotations in the xy, yz, zx planes (zx: about y).  The
    # ring's gmsh file stores coordinates to about 1e-9, so its vertex normals are radial,
    # and the rotation tangential, to that accuracy only.
    assert out[1] < 1e-13 and out[5] < 1e-8, out
    assert min(out[0], out[2], out[3], out[4]) > 1e-3, out


def test_frames_combine_conditions_and_reject_nearly_parallel_ones():
    """plexem.fem.frames.Frames: a Dirichlet axis and two normals give a full frame whose
    constrained components reproduce every n_i.u = g_i; a repeated normal is dropped; two
    normals 2 degrees apart are an error naming both conditions."""
    from plexem.fem.frames import Frames

    x = np.zeros((1, 3))
    names = {0: "A", 1: "B", 2: "C"}
    n1 = np.array([0.6, 0.0, 0.8])
    n2 = np.array([0.0, 0.6, 0.8])
    cons = [[(np.eye(3)[0], (0, 0)), (n1, (1, "n")), (n2, (2, "n"))]]
    fr = Frames(np.array([0]), cons, x, names)
    assert fr.k.tolist() == [3]
    q = fr.q[0]
    assert np.abs(q @ q.T - np.eye(3)).max() < 1e-14
    g = np.array([[0.1, -0.2, 0.3]])
    u = q.T @ fr.frame_values(g)[0]
    assert np.abs(np.array([u[0], n1 @ u, n2 @ u]) - g[0]).max() < 1e-14
    fr = Frames(np.array([0]), [[(n1, (1, "n")), (n1.copy(), (2, "n"))]], x, names)
    assert fr.k.tolist() == [1] and np.abs(fr.q[0, 0] - n1).max() < 1e-15
    c, s = np.cos(np.radians(2)), np.sin(np.radians(2))
    with pytest.raises(ValueError, match="'C' and B.*nearly the same direction"):
        tilted = np.array([0.6 * c - 0.8 * s, 0.0, 0.6 * s + 0.8 * c])
        Frames(np.array([0]), [[(n1, (1, "n")), (tilted, (2, "n"))]], x, names)


def test_normal_condition_on_a_label_off_the_boundary_is_reported_clearly():
    from plexem.mesh.build import label_points
    from plexem.mesh.core import MeshError

    mesh = _box(2)
    with pytest.raises(MeshError, match="boundary label 'nowhere' is not in the mesh"):
        MechanicsSolver(mesh, _fibres(mesh), [BoundaryCondition("normal", "nowhere")])
    fstart, fend = mesh.dm.getHeightStratum(1)
    interior = [f for f in range(fstart, fend) if mesh.dm.getSupportSize(f) == 2]
    label_points(mesh.dm, "middle", interior)
    with pytest.raises(MeshError, match="'middle' marks faces that are not on the boundary"):
        MechanicsSolver(mesh, _fibres(mesh), [BoundaryCondition("normal", "middle")])


def test_holzapfel_ogden_exact_stress_is_unresolved():
    """Why the paper's ring MMS with Holzapfel-Ogden shows no rate on affordable meshes: the
    exact stress G(F_exact) along the x axis grows from about 2 kPa at r = 0.25 to about 2e8
    kPa at r = 0.5 (radial sheet stretch 1 + 4 x^3 = 1.5, exp(b_s (I4s - 1)^2) = 1e7), by a
    factor e every 1/230 cm at the outer radius: far below the finest level's h (0.016 cm
    at 4864 cells).  For neo-Hookean the same solution's stress varies by 8 only."""
    from plexem.physics import mechanics_mms as mms

    xs = np.linspace(0.25, 0.5, 51)
    for name, ratio, rate in (("holzapfel_ogden", 1e7, 200.0), ("neo_hookean", 10.0, 10.0)):
        res, _ = _kernels(name)
        k = _constants(name, 0.0)
        a = np.concatenate([[0.0], FRAME])
        G = np.zeros((3, 3))
        res(np.eye(3), a, np.zeros(3), k, G, np.zeros(he.WORK_SIZE))
        k[he.K_P_REF] = G[0, 0]
        size = []
        for x in xs:
            p = np.array([x, 0.0, 0.0])
            a[1:] = mms.ring_frame(p[None])[0]
            gu = np.zeros((3, 3))
            mms.exact_gradient(p, gu, 1.0)
            res(np.eye(3) + gu, a, p, k, G, np.zeros(he.WORK_SIZE))
            size.append(np.abs(G).max())
        size = np.array(size)
        slope = np.log(size[-1] / size[-2]) / (xs[-1] - xs[-2])
        if name == "holzapfel_ogden":
            assert size[-1] / size[0] > ratio and slope > rate, (size[[0, -1]], slope)
        else:
            assert size[-1] / size[0] < ratio and slope < rate, (size[[0, -1]], slope)
