"""The thermo-electric monodomain solver: exact I-Jacobian, the fast diffusion path against
the generic form, Jacobian reuse, restart from a checkpoint, conservation, temporal order of
the ARKIMEX schemes, conduction velocity, rank independence, bad input."""

import os

import numpy as np
import pytest
from helpers import ROOT, options_from_file, petsc_options, run_plexem, summary
from mpi4py import MPI

from plexem.fem.taylor import taylor_test
from plexem.mesh.build import create_box
from plexem.petsc import snes_get_lag_jacobian, snes_set_lag_jacobian
from plexem.physics.diffusion import DIFFUSION
from plexem.solvers.ep import EPSolver
from plexem.solvers.stimulus import Pulse

TIGHT = {"ep_ksp_rtol": "1e-13", "ep_ksp_atol": "1e-30", "ep_snes_linf_atol": "1e-14",
         "ep_snes_max_it": "30"}
# The EP experiments' solver settings (Jacobian lagged over 10 Newton iterations, ...).
EP_OPTS = options_from_file(os.path.join(ROOT, "run", "ep.opts"))
NONLINEAR = {"d0": 1.5, "d1": 0.4, "d2": 0.3}


def _slab(n=(6, 4, 3), upper=(0.6, 0.4, 0.3)):
    return create_box(n, (0, 0, 0), upper)


def _smooth_state(mesh):
    x = mesh.coordinates
    v = 0.6 * np.exp(-((x[:, 0] - 0.2) ** 2 + (x[:, 1] - 0.2) ** 2) / 0.02)
    return v, 0.1 * v, -0.05 * v


def _deformation(mesh, nq=8):
    """A smooth non-identity F per quadrature point (det F > 0)."""
    rng = np.random.default_rng(1 + mesh.comm.rank)
    F = np.eye(3) + 0.15 * rng.standard_normal((mesh.num_cells, nq, 3, 3))
    return F.reshape(mesh.num_cells, nq, 9)


@pytest.mark.parallel
@pytest.mark.parametrize("mass", ["consistent", "lumped"])
def test_ijacobian_taylor(mass):
    mesh = _slab()
    diffusion = DIFFUSION.values({"d0": 1.5, "d1": 0.4, "d2": 0.3})
    fibres = np.tile([0.6, 0.8, 0.0], (mesh.num_cells, 1))
    with petsc_options(ep_mass=mass):
        ep = EPSolver(mesh, np.full(mesh.num_vertices, 37.0), diffusion=diffusion,
                      fibres=fibres, deformation=_deformation(mesh))
    ep.set_state(*_smooth_state(mesh))
    u = ep.state
    z = u.copy()
    z.scale(0.7)
    shift = 33.0
    udot = u.duplicate()

    def residual(x, r):
        x.copy(udot)
        udot.axpy(-1.0, z)
        udot.scale(shift)
        ep._ifunction(ep.ts, 0.0, x, udot, r)

    def jacobian(x, _):
        ep._ijacobian(ep.ts, 0.0, x, None, shift, ep.jacobian, ep.jacobian)
        return ep.jacobian

    du = u.duplicate()
    du.setRandom()
    _, err, slopes, _ = taylor_test(residual, jacobian, u, du)
    assert np.all(np.abs(slopes - 2.0) < 0.1), (slopes, err)


def _fibres(mesh, nodal):
    """Unit fibres per cell, or per vertex (not unit at the Gauss points once interpolated)."""
    if not nodal:
        return np.tile([0.6, 0.8, 0.0], (mesh.num_cells, 1))
    x = mesh.coordinates
    f = np.stack([1.0 + x[:, 1], 0.5 + x[:, 0], 0.3 * np.ones(len(x))], axis=1)
    return f / np.linalg.norm(f, axis=1)[:, None]


CASES = [(True, False, 0.0), (False, False, 0.0), (True, True, 0.0), (True, False, 1.0),
         (False, True, 1.0)]


def _case_solver(mesh, per_point, nodal, normalised, **kw):
    F = _deformation(mesh)
    if not per_point:
        F = np.ascontiguousarray(F[:, 0])
    diffusion = DIFFUSION.values(dict(NONLINEAR, normalised=normalised))
    ep = EPSolver(mesh, np.full(mesh.num_vertices, 37.0), diffusion=diffusion,
                  fibres=_fibres(mesh, nodal), deformation=F, **kw)
    return ep, F


def _other_deformation(F):
    """Another non-identity F of the same shape (the Gauss points' F reversed, transposed)."""
    if F.ndim == 3:
        return np.ascontiguousarray(F[:, ::-1].reshape(F.shape[0], -1, 3, 3)
                                    .transpose(0, 1, 3, 2).reshape(F.shape))
    return np.ascontiguousarray(F.reshape(-1, 3, 3).transpose(0, 2, 1).reshape(F.shape))


@pytest.mark.parallel
@pytest.mark.parametrize("per_point,nodal,normalised", CASES)
@pytest.mark.parametrize("replaced", [False, True])
def test_fast_diffusion_residual_equals_the_generic_form(per_point, nodal, normalised,
                                                         replaced):
    """K0 v + the compiled v-dependent part equals the generic assembly of the monodomain
    residual kernel (same Gauss points) to round-off: F per cell or per Gauss point, fibres
    per cell or per vertex, f = F f0 or normalised; also after set_deformation."""
    from plexem.fem.assembly import Form
    from plexem.physics import monodomain

    mesh = _slab()
    ep, F = _case_solver(mesh, per_point, nodal, normalised)
    if replaced:
        ep.set_deformation(_other_deformation(F))
    ep.set_state(*_smooth_state(mesh))
    v = ep.mass.createVecRight()
    v.getArray()[:] = ep.owned_state()[:, 0]
    fast = v.duplicate()
    ep._diffusion(v, fast)
    generic = Form(ep.vspace, monodomain.residual, None, constants=ep.constants, aux=ep.aux)
    ref = generic.assemble_residual(v, v.duplicate())
    scale = ref.norm(3)  # infinity norm
    ref.axpy(-1.0, fast)
    assert scale > 0 and ref.norm(3) < 1e-12 * scale


@pytest.mark.parallel
@pytest.mark.parametrize("per_point,nodal,normalised", CASES)
@pytest.mark.parametrize("replaced", [False, True])
def test_compiled_jacobian_equals_the_generic_assembly(per_point, nodal, normalised, replaced):
    """shift M + K0 + the compiled v-dependent part, written straight into the CSR values
    (ghost rows through MatSetValuesLocal), equals the generic assembly of the monodomain
    Jacobian kernel; so does the (v, n, xi) matrix built from it; also after
    set_deformation."""
    mesh = _slab()
    mats = {}
    for kind in ("compiled", "generic"):
        with petsc_options(ep_jacobian_assembly=kind):
            ep, F = _case_solver(mesh, per_point, nodal, normalised)
        if replaced:
            ep.set_deformation(_other_deformation(F))
        ep.set_state(*_smooth_state(mesh))
        for _ in range(2):  # the second assembly reuses the pattern and positions
            ep._ijacobian(ep.ts, 0.0, ep.state, None, 33.0, ep.jacobian, ep.jacobian)
        mats[kind] = ep.jacobian
    x = mats["generic"].createVecRight()
    x.setRandom()
    yc, yg = x.duplicate(), x.duplicate()
    mats["compiled"].mult(x, yc)
    mats["generic"].mult(x, yg)
    scale = yg.norm(3)
    yg.axpy(-1.0, yc)
    assert scale > 0 and yg.norm(3) < 1e-12 * scale


def test_set_deformation_keeps_the_shape():
    mesh = _slab((2, 2, 2))
    ep = EPSolver(mesh, np.full(mesh.num_vertices, 37.0), deformation=_deformation(mesh))
    with pytest.raises(ValueError, match="as at construction"):
        ep.set_deformation(np.tile(np.eye(3).ravel(), (mesh.num_cells, 1)))


def _stimulated(mesh, **kw):
    """An EP solver with the EP experiments' settings, a stimulus and a smooth start."""
    stim = Pulse("s", 2.0, 0.0, 0.3, "box", box=[0, 0.15, 0, 0.4, 0, 0.3])
    with petsc_options(**dict(EP_OPTS, **kw)):
        ep = EPSolver(mesh, np.full(mesh.num_vertices, 37.0), [stim],
                      diffusion=DIFFUSION.values(NONLINEAR),
                      deformation=_smooth_deformation(mesh, 0))
    ep.set_state(*_smooth_state(mesh))
    return ep


def _smooth_deformation(mesh, step):
    """A non-identity F per Gauss point, a function of the cells' centroids and of
    ``step`` (the same on any partition)."""
    c = mesh.coordinates[mesh.cell_vertices].mean(axis=1)
    a = 0.05 * (1 + step / 10)
    G = np.zeros((mesh.num_cells, 8, 3, 3))
    for q in range(8):
        G[:, q, 0, 0] = a * np.sin(3 * c[:, 0] + q)
        G[:, q, 0, 1] = a * c[:, 1]
        G[:, q, 1, 1] = -a * np.cos(2 * c[:, 1] - q)
        G[:, q, 2, 0] = a * c[:, 2] * q / 8
        G[:, q, 2, 2] = a * c[:, 0]
    return (np.eye(3) + G).reshape(mesh.num_cells, 8, 9)


@pytest.mark.parallel
def test_jacobian_reuse_is_petscs_lag():
    """-ep_snes_lag_jacobian 10 with ..._persists, applied by the solver (PETSc's own lag
    set to 1), gives what PETSc's lag gives, bit for bit: the same Newton and Krylov counts
    and the same state.  The Jacobian is rebuilt at every 10th Newton iteration, and PETSc
    sets the preconditioner up exactly then: an untouched matrix keeps it (PCSetUp events
    per rebuild as in a run that rebuilds at every iteration)."""
    from petsc4py import PETSc

    PETSc.Log.begin()
    mesh = _slab()
    event = PETSc.Log.Event("PCSetUp")
    runs = {}
    for mode, lag in (("solver", "10"), ("petsc", "1"), ("every", "1")):
        ep = _stimulated(mesh, ep_snes_lag_jacobian=lag)
        snes = ep.ts.getSNES()
        assert snes_get_lag_jacobian(snes) == 1
        if mode == "petsc":
            snes_set_lag_jacobian(snes, 10, persists=True)
        before = event.getPerfInfo()["count"]
        ep.run(0.9, 0.03)
        runs[mode] = (ep.owned_state().copy(), list(ep.newton_its), list(ep.ksp_its),
                      ep.jacobian_builds, event.getPerfInfo()["count"] - before)
        if mode != "petsc":
            assert snes_get_lag_jacobian(snes) == 1
    (sa, na, ka, ba, pa), (sb, nb, kb, bb, pb) = runs["solver"], runs["petsc"]
    assert na == nb and ka == kb and ba == bb and pa == pb
    assert MPI.COMM_WORLD.allreduce(bool(np.array_equal(sa, sb)), op=MPI.LAND)
    total = sum(na)
    assert total > 20 and ba == (total + 9) // 10
    _, ne, _, be, pe = runs["every"]
    assert be == sum(ne) > ba and pe % be == 0 and pa == ba * (pe // be)


@pytest.mark.parallel
def test_new_deformation_and_refresh_rebuild_at_the_next_newton_iteration():
    """From the post-step hook, as the coupled solver calls them: set_deformation after
    step 4 and refresh_jacobian after step 8 each make the next step rebuild the Jacobian,
    which the lag (10 across steps) would not have done."""
    mesh = _slab()
    builds = {}
    for forced in (False, True):
        ep = _stimulated(mesh)
        after = []

        def observe(solver, t, _forced=forced, _after=after):
            _after.append(solver.jacobian_builds)
            if _forced and len(_after) == 4:
                solver.set_deformation(_smooth_deformation(mesh, 4))
            if _forced and len(_after) == 8:
                solver.refresh_jacobian()

        ep.run(12 * 0.03, 0.03, observe)
        assert all(n >= 1 for n in ep.newton_its)
        builds[forced] = np.diff([0] + after)
    extra = builds[True] - builds[False]
    assert builds[False][4] == 0 and builds[False][8] == 0
    assert extra[4] == 1 and extra[8] == 1 and extra[:4].sum() == 0


@pytest.mark.parallel
@pytest.mark.parametrize("k", [10, 12])
def test_restart_from_a_checkpoint_continues_bit_for_bit(k, shared_tmp):
    """24 steps in one go against k steps, checkpoint_state (through a checkpoint file), a
    fresh solver given the deformation of that moment, restore_state and the remaining
    steps: the same state, bit for bit.  The EP experiments' settings (the Jacobian lagged
    over 10 Newton iterations across steps), F per Gauss point replaced every 5 steps with
    a Jacobian refresh, as the coupled solver does (k = 10: a rebuild pending at the
    checkpoint)."""
    from plexem.io.checkpoint import read_checkpoint, write_checkpoint

    mesh = _slab()
    steps, dt = 24, 0.03

    def hook(start, stop=None):
        count = [start]

        def observe(solver, t):
            count[0] += 1
            if count[0] % 5 == 0:
                solver.set_deformation(_smooth_deformation(mesh, count[0]))
                solver.refresh_jacobian()
            return count[0] == stop
        return observe

    whole = _stimulated(mesh)
    whole.run(steps * dt, dt, hook(0))
    first = _stimulated(mesh)
    t_k = first.run(steps * dt, dt, hook(0, stop=k))
    state = first.checkpoint_state()
    write_checkpoint(shared_tmp, mesh, k, t_k, vertex=state["vertex"], data=state["data"])
    ck = read_checkpoint(shared_tmp, mesh)
    second = _stimulated(mesh)
    second.set_deformation(_smooth_deformation(mesh, 5 * (k // 5)))
    second.restore_state({"vertex": ck.vertex, "data": ck.data})
    second.run(steps * dt, dt, hook(k), t0=ck.time)
    assert whole.newton_its == first.newton_its + second.newton_its
    assert whole.ksp_its == first.ksp_its + second.ksp_its
    comm = MPI.COMM_WORLD
    assert comm.allreduce(float(np.abs(whole.owned_state()[:, 0]).max(initial=0)),
                          op=MPI.MAX) > 0.5
    assert comm.allreduce(bool(np.array_equal(whole.owned_state(), second.owned_state())),
                          op=MPI.LAND)


@pytest.mark.parallel
def test_zero_flux_diffusion_conserves_the_integral_of_v():
    mesh = _slab()
    with petsc_options(**TIGHT):
        ep = EPSolver(mesh, np.full(mesh.num_vertices, 37.0), reactions=False,
                      diffusion=DIFFUSION.values({"d0": 2.0, "d1": 0.5, "d2": 0.2}))
    ep.set_state(*_smooth_state(mesh))
    v = ep.mass.createVecRight()
    mv = v.duplicate()

    def total():
        v.getArray()[:] = ep.owned_state()[:, 0]
        ep.mass.mult(v, mv)
        return mesh.comm.allreduce(float(mv.getArray(readonly=True).sum()))

    before = total()
    ep.run(3.0, 0.1)
    after = total()
    vmax = mesh.comm.allreduce(float(ep.owned_state()[:, 0].max()), op=_max())
    assert vmax < 0.55  # it did diffuse
    assert abs(after - before) < 1e-10 * abs(before)


def _max():
    return MPI.MAX


def _final_state(kind, dt, mass="consistent", t_end=1.2):
    mesh = _slab((4, 4, 2), (0.4, 0.4, 0.2))
    opts = dict(TIGHT, ep_ts_arkimex_type=kind, ep_mass=mass)
    if mass == "lumped":
        # The lumped form is not mass-weighted: its residual is O(shift |v|), so an absolute
        # 1e-14 is below round-off there.
        opts["ep_snes_linf_atol"] = "1e-11"
    with petsc_options(**opts):
        ep = EPSolver(mesh, np.full(mesh.num_vertices, 39.0),
                      diffusion=DIFFUSION.values({"d0": 8.0, "d1": 2.0, "d2": 1.0}))
        ep.set_state(*_smooth_state(mesh))
        ep.run(t_end, dt)
    return ep.owned_state().copy()


@pytest.mark.parametrize("kind,mass,order", [
    ("ars111", "consistent", 1), ("1bee", "consistent", 1), ("ars122", "consistent", 2),
    ("l2", "consistent", 2), ("2c", "lumped", 2), ("ars111", "lumped", 1)])
def test_temporal_order(kind, mass, order):
    """Self-convergence on a smooth, sub-threshold problem (no Heaviside switching):
    errors against a 16 times finer step fall like dt^order."""
    ref = _final_state(kind, 0.3 / 16, mass)
    errs = [np.abs(_final_state(kind, dt, mass) - ref).max() for dt in (0.3, 0.15, 0.075)]
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(rates - order) < 0.25), (errs, rates)


@pytest.mark.parallel
def test_zero_weight_calls_skipped_leave_the_steps_bitwise_unchanged():
    """ars111: the explicit-stage I-function and the last-stage RHS have weight zero; the
    solver skips them while stepping, which must not change a single bit of the state."""
    mesh = _slab()
    stim = Pulse("s", 2.0, 0.0, 0.2, "box", box=[0, 0.15, 0, 0.4, 0, 0.3])
    states = []
    for skip in (True, False):
        with petsc_options(ep_snes_lag_jacobian="10", ep_snes_lag_jacobian_persists="1"):
            ep = EPSolver(mesh, np.full(mesh.num_vertices, 37.0), [stim],
                          diffusion=DIFFUSION.values({"d0": 1.5, "d1": 0.4, "d2": 0.3}))
        ep._imex_euler = skip  # (the predictor was chosen at construction)
        ep.set_state(*_smooth_state(mesh))
        ep.run(0.6, 0.03)
        states.append(ep.owned_state().copy())
    # The state is non-trivial (on some rank: a rank's part may lie outside the wave) and
    # bitwise the same on every rank.
    comm = mesh.comm
    assert comm.allreduce(float(np.abs(states[0]).max(initial=0.0)), op=MPI.MAX) > 0.1
    assert comm.allreduce(bool(np.array_equal(states[0], states[1])), op=MPI.LAND)


def test_identity_mass_schemes_refused_with_consistent_mass():
    from plexem.options import OptionError

    mesh = _slab((2, 2, 2))
    with petsc_options(ep_ts_arkimex_type="2c"), pytest.raises(OptionError, match="lumped"):
        EPSolver(mesh, np.full(mesh.num_vertices, 37.0))


def _cv(tmp_path, temperature, h=0.025, dt=0.03, table=True, extra=()):
    out = tmp_path / f"cv_{temperature}_{h}_{dt}_{table}"
    args = ["-options_file", "run/cv_strip.opts", "-temperature", str(temperature),
            "-mesh_size", str(h), "-dt", str(dt), "-cv_length", "4",
            "-cv_points", "1.663,2.337", "-output_dir", str(out), *extra]
    if table:
        args += ["-diffusion_d0", "2.2", "-diffusion_d1", "0", "-diffusion_d2", "0"]
    r = run_plexem(args)
    assert r.returncode == 0, r.stderr
    return summary(out)["conduction_velocity"]


def test_conduction_velocity_matches_the_paper_at_37(tmp_path):
    # Paper, table 4.1: 0.439 m/s at 37 degC, h = 0.025 cm, dt = 0.03 ms (D0 = 2.2, D1 = D2 = 0).
    cv = _cv(tmp_path, 37)
    assert abs(cv - 0.439) < 0.05 * 0.439, cv


def test_conduction_velocity_grows_with_temperature(tmp_path):
    cvs = [_cv(tmp_path, t) for t in (33, 37, 41)]
    assert cvs[0] < cvs[1] < cvs[2], cvs


def test_conduction_velocity_converges_under_refinement(tmp_path):
    cvs = [_cv(tmp_path, 37, h, dt) for h, dt in ((0.05, 0.06), (0.025, 0.03), (0.0125, 0.015))]
    assert abs(cvs[2] - cvs[1]) < abs(cvs[1] - cvs[0]), cvs


def _activation_field(out):
    from plexem.io.xdmf import read_xdmf

    s = read_xdmf(str(out / "ep.xdmf"))
    order = np.lexsort(s.geometry.T)
    return s.geometry[order], s.field("activation_time", -1)[order, 0]


def test_activation_times_agree_on_one_and_two_ranks(tmp_path):
    args = ["-options_file", "run/monodomain.opts", "-mesh_box_faces", "16,4,2",
            "-mesh_box_upper", "1.6,0.4,0.2", "-t_end", "6", "-output_every", "1000",
            "-s1_box", "0,0.2,0,0.4,0,0.2", "-probes", "0.8,0.2,0.1",
            "-diffusion_d0", "2.2", *sum(([f"-{k}", v] for k, v in TIGHT.items()), [])]
    r1 = run_plexem([*args, "-output_dir", str(tmp_path / "np1")])
    assert r1.returncode == 0, r1.stderr
    r2 = run_plexem([*args, "-output_dir", str(tmp_path / "np2")], ranks=2)
    assert r2.returncode == 0, r2.stderr
    g1, a1 = _activation_field(tmp_path / "np1")
    g2, a2 = _activation_field(tmp_path / "np2")
    assert np.allclose(g1, g2, atol=1e-12)
    both = np.isfinite(a1)
    assert both.sum() > 10 and np.array_equal(both, np.isfinite(a2))
    assert np.abs(a1[both] - a2[both]).max() < 1e-8


def _fails(args, *needles):
    r = run_plexem(["-options_file", "run/cv_strip.opts", "-cv_length", "1",
                    "-cv_points", "0.4,0.6", *args])
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    for n in needles:
        assert n in r.stderr, r.stderr


def test_negative_dt_is_an_error():
    _fails(["-dt", "-0.03"], "-dt", "positive")


def test_unknown_temperature_field():
    r = run_plexem(["-options_file", "run/monodomain.opts", "-temperature_field", "hot",
                    "-t_end", "0.1"])
    assert r.returncode == 2 and "'hot'" in r.stderr and "sheet_gradient" in r.stderr, r.stderr


def test_probe_outside_the_mesh():
    r = run_plexem(["-options_file", "run/monodomain.opts", "-probes", "10,1,0.1",
                    "-t_end", "0.1"])
    assert r.returncode == 2 and "probe 0" in r.stderr and "outside" in r.stderr, r.stderr


def test_stimulus_region_without_nodes():
    _fails(["-s1_box", "0.3,0.31,5,6,5,6"], "s1", "no node")


@pytest.mark.parallel
def test_stimulus_box_selects_nodes():
    mesh = _slab()
    p = Pulse("s", 2.0, 0.0, 1.0, "box", box=[0, 0.1, 0, 1, 0, 1])
    mask = p.mask(mesh)
    assert np.all(mesh.coordinates[mask, 0] <= 0.1 + 1e-12)
    assert mesh.comm.allreduce(int(mask.sum())) == 2 * 5 * 4


@pytest.mark.parallel
def test_temperature_fields_from_options_and_file(shared_tmp):
    from plexem.experiments.ep_setup import temperature_from_options
    from plexem.io.xdmf import XDMFWriter
    from plexem.options import OptionError

    mesh = create_box((4, 4, 2), (0, 0, 0), (6.72, 6.72, 0.672))
    x = mesh.coordinates
    with petsc_options(temperature_field="sheet_gradient"):
        t2 = temperature_from_options(mesh)
    assert np.allclose(t2, 34 + 6 * x[:, 1] / 6.72)
    path = str(shared_tmp / "temperature.xdmf")
    with XDMFWriter(path, mesh) as out:
        out.write(0.0, {"T": ("vertex", 30 + x[:, 0])})
    with petsc_options(temperature_field="file", temperature_file=path):
        tf = temperature_from_options(mesh)
    assert np.allclose(tf, 30 + x[:, 0])
    other = create_box((3, 3, 2), (0, 0, 0), (6.72, 6.72, 0.672))
    with petsc_options(temperature_field="file", temperature_file=path), \
            pytest.raises(OptionError, match="same mesh"):
        temperature_from_options(other)
    with petsc_options(temperature_field="file", temperature_file=path,
                       temperature_file_field="nope"), pytest.raises(OptionError, match="nope"):
        temperature_from_options(mesh)
