"""The coupled thermo-electro-mechanical solver on run/em_verify.opts (shortened): the same
figures on 1 and 2 ranks, shortening along the fibres at J = 1, no feedback = the EP alone
bit for bit, the feedback's effect on conduction, restart after a SIGKILL bit for bit, the
mechanics' time loop, bad input."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import ROOT, options_from_file, petsc_options, run_plexem, summary
from mpi4py import MPI
from petsc4py import PETSc

EM = ["-options_file", "run/em_verify.opts", "-progress_every", "0", "-png", "0"]
# 1 < t < 3 ms stimulus; by 4.5 ms the excited tissue has shortened visibly.
SHORT = [*EM, "-t_end", "4.5", "-snapshot_times", "4.5", "-history_times", "3"]


def _run(args, out, ranks=1):
    r = run_plexem([*args, "-output_dir", str(out)], ranks=ranks)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return summary(out)


def _figures(s):
    """The figures the coupled runs' summaries share, as one flat array."""
    rows = [s["norm_v"], s["norm_u"], s["max_displacement"]]
    for p in s["probes"]:
        rows += [p["v"], p["xi"], *p["u"], p["p"]]
    return np.array(rows)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """em_verify to 4.5 ms on 1 rank, with a checkpoint every 40 steps."""
    out = tmp_path_factory.mktemp("em_short")
    return out, _run([*SHORT, "-checkpoint_every", "40"], out)


# The shipped tolerances (|F|_inf < 1e-7, Krylov rtol 1e-4 with one ILU block per rank)
# bound the agreement of two partitions at about 1e-6; solved tightly, the two discrete
# problems are the same and agree to 1e-8.
TIGHT = ["-ep_ksp_rtol", "1e-13", "-ep_ksp_atol", "1e-30", "-ep_snes_linf_atol", "1e-12",
         "-mech_ksp_rtol", "1e-13", "-mech_snes_linf_atol", "1e-12"]


def test_one_and_two_ranks_agree(tmp_path):
    s1 = _run([*SHORT, *TIGHT], tmp_path / "np1")
    s2 = _run([*SHORT, *TIGHT], tmp_path / "np2", ranks=2)
    a, b = _figures(s1), _figures(s2)
    assert s1["steps"] == s2["steps"] == 150
    assert s1["mechanics_solves"] == s2["mechanics_solves"] == 30
    assert np.abs(a - b).max() <= 1e-8 * np.abs(a).max()
    h1, h2 = s1["history"]["3"], s2["history"]["3"]
    assert abs(h1["norm_u"] - h2["norm_u"]) <= 1e-8 * h1["norm_u"]


def test_the_excited_tissue_shortens_along_the_fibres_at_constant_volume(short_run):
    """Stimulated near x = 0 and held by u.n = 0 on x = 0: the excited part shortens along
    f0 = x, and the tissue ahead of it, not yet excited (xi = 0 at the probes), is carried
    towards x = 0 unstrained: the probes at x = 0.5 and x = 1 move by the same u_x < 0.
    The mean J of every cell is 1 (the P0 constraint; Newton's last step takes it far
    below the residual test: 5e-9 measured)."""
    out, s = short_run
    assert s["complete"] is True and s["failure"] is None
    assert s["max_displacement"] > 1e-3
    first, second, _ = s["probes"]
    for p in s["probes"]:
        assert p["xi"] == 0.0 and p["v"] < 0.1, p
        assert p["u"][0] < -1e-4, p
    assert abs(second["u"][0] - first["u"][0]) < 0.05 * abs(first["u"][0])
    assert 1 - 1e-6 < s["J_min"] <= s["J_max"] < 1 + 1e-6
    # The mechanics solves are small steps from the last equilibrium.
    assert s["mechanics_solves"] == 30 and s["newton_max"] <= 4
    assert os.path.exists(out / "em.xdmf") and os.path.exists(out / "probes.csv")


def _em_options():
    """run/em_verify.opts and the files it includes, as a dict (for in-process solvers)."""
    opts = {}

    def add(path):
        for k, v in options_from_file(os.path.join(ROOT, path)).items():
            if k == "options_file":
                add(v)
            else:
                opts[k] = v
    add("run/em_verify.opts")
    for k in ("experiment", "probes", "history_times", "snapshot_times", "progress_every",
              "t_end", "dt", "mech_bc_normal", "fibre_direction", "sheet_direction",
              "coupling_feedback"):
        opts.pop(k, None)
    return opts


def _box():
    from plexem.mesh.build import create_box

    return create_box([20, 10, 5], [0, 0, 0], [1, 0.5, 0.25])


def _coupled(mesh, feedback):
    from plexem.experiments.ep_setup import ep_from_options
    from plexem.solvers.coupled import CoupledSolver
    from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver

    frames = np.tile([1.0, 0, 0, 0, 1, 0, 0, 0, 1], (mesh.num_cells, 1))
    bcs = [BoundaryCondition("normal", lab) for lab in ("xmin", "ymin", "zmin")]
    with petsc_options(**_em_options(), coupling_feedback=str(int(feedback))):
        ms = MechanicsSolver(mesh, frames, bcs)
        nq = ms.space.quadrature.points.shape[0]
        ep = ep_from_options(mesh, deformation=np.tile(np.eye(3).ravel(),
                                                       (mesh.num_cells, nq, 1)))
        return CoupledSolver(ep, ms)


@pytest.mark.parallel
def test_without_feedback_the_ep_is_the_ep_alone_bit_for_bit():
    """-coupling_feedback 0: the mechanics runs (and deforms the tissue) but the EP fields
    are exactly those of the same EP solver run alone."""
    from plexem.experiments.ep_setup import ep_from_options

    mesh = _box()
    coupled = _coupled(mesh, feedback=False)
    coupled.run(4.5, 0.03)
    with petsc_options(**_em_options()):
        ep = ep_from_options(mesh, deformation=np.tile(
            np.eye(3).ravel(), (mesh.num_cells, coupled.ep.aux.point.shape[1], 1)))
    ep.run(4.5, 0.03)
    comm = MPI.COMM_WORLD
    umax = comm.allreduce(float(np.abs(coupled.mechanics.displacement()).max(initial=0)),
                          op=MPI.MAX)
    assert umax > 1e-3 and len(coupled.mechanics_log) == 30
    assert comm.allreduce(bool(np.array_equal(ep.owned_state(), coupled.ep.owned_state())),
                          op=MPI.LAND)
    assert ep.newton_its == coupled.ep.newton_its


@pytest.mark.parallel
def test_feedback_changes_the_diffusion_as_the_law_predicts():
    """With feedback the EP sees D(v, F) with the computed F.  The shortened, thickened
    excited tissue has, in the reference configuration, the fibre conductivity
    f0 . J C^-1 f0 D_f: J C^-1 = F^-1 F^-T at J = 1, whose ff entry exceeds 1 where the
    fibres shorten.  So the same EP state diffuses faster along x with the computed F: the
    EP residual's diffusion part of a field rising along x differs from the F = I one with
    the sign of f0 . (J C^-1 - I) f0 integrated over the tissue.  Checked on the operator
    the EP assembles: for v(x) = x, v^T K v grows with the computed F."""
    mesh = _box()
    coupled = _coupled(mesh, feedback=True)
    coupled.run(4.5, 0.03)
    F = coupled.mechanics.deformation_gradients().reshape(mesh.num_cells, -1, 3, 3)
    Cinv = np.linalg.inv(np.einsum("cqki,cqkj->cqij", F, F))
    ff = Cinv[..., 0, 0] * np.linalg.det(F)
    comm = MPI.COMM_WORLD
    # The fibres shortened somewhere (ff > 1) and were stretched nowhere much.
    assert comm.allreduce(float(ff.max()), op=MPI.MAX) > 1.0 + 1e-3
    ep = coupled.ep
    v = ep.vspace.interpolate({ep.model.states[0]: lambda x: x[:, 0]})
    Kv = v.duplicate()
    energy = {}
    for name, deformation in (("computed", F.reshape(mesh.num_cells, -1, 9)),
                              ("identity", np.tile(np.eye(3).ravel(), F.shape[:2] + (1,)))):
        ep.set_deformation(deformation)
        ep.stiffness.mult(v, Kv)  # K(D(0, F)), the diffusion at rest potential
        energy[name] = v.dot(Kv)
    assert energy["computed"] > energy["identity"] * (1 + 1e-6)


def test_feedback_brings_the_activation_forward(tmp_path):
    """The sign of the feedback on the activation time, derived from D(v, F).  Pulled back to
    the reference configuration the fibre term of D(v, F) is D0/2 J f0 (x) f0, unchanged by
    F, and the isotropic term carries J C^-1, whose xx entry is 1/lambda_x^2 at J = 1 for a
    stretch lambda_x along x = f0.  Behind the front the excited tissue shortens along f0
    (lambda_x < 1): there the conductivity along x grows, the excited tissue feeds the front
    faster in reference coordinates, and the activation at x = 0.5 comes earlier than
    without feedback.  The shortening takes several ms to build (xi follows n) and the
    tissue at the front has barely shortened, so the shift is small: a fraction of a per
    cent of the activation time, far above the solver tolerances' effect on it (1e-7
    relative)."""
    args = [*EM, "-t_end", "14", "-snapshot_times", "14", "-history_times", "10"]
    with_feedback = _run(args, tmp_path / "feedback")
    without = _run([*args, "-coupling_feedback", "0"], tmp_path / "none")
    t_on = with_feedback["probes"][0]["activation_time"]
    t_off = without["probes"][0]["activation_time"]
    assert with_feedback["probes"][0]["point"] == [0.5, 0.25, 0.1]
    assert 5 < t_off < 14
    assert 1e-4 * t_off < t_off - t_on < 1e-2 * t_off, (t_on, t_off)


def test_restart_after_a_kill_continues_bit_for_bit(short_run, tmp_path):
    """A run killed (SIGKILL) after its first checkpoints, restarted from its directory
    into another, ends with the uninterrupted run's figures, bit for bit."""
    _, whole = short_run
    killed = tmp_path / "killed"
    killed.mkdir()
    cmd = [sys.executable, "-m", "plexem", *SHORT, "-checkpoint_every", "40",
           "-output_dir", str(killed)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ck = killed / "checkpoint.h5"
    deadline = time.time() + 300
    while not ck.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert ck.exists()
    from plexem.io.checkpoint import read_checkpoint
    from plexem.mesh.build import create_box

    step = read_checkpoint(str(killed), create_box([20, 10, 5], [0, 0, 0],
                                                   [1, 0.5, 0.25], comm=PETSc.COMM_SELF)).step
    assert step in (40, 80, 120)
    s = _run([*SHORT, "-checkpoint_every", "40", "-restart", str(killed)], tmp_path / "rest")
    assert s["restarted_from"]["step"] == step
    assert s["steps"] == whole["steps"]
    assert np.array_equal(_figures(s), _figures(whole))
    assert s["history"] == whole["history"]


def test_a_restart_needs_the_same_mesh_and_options(short_run, tmp_path):
    out, _ = short_run
    for extra, expect in ((["-mesh_box_faces", "10,10,5"], "mesh"),
                          (["-coupling_feedback", "0"], "coupling_feedback")):
        r = run_plexem([*SHORT, "-checkpoint_every", "40", "-restart", str(out), *extra,
                        "-output_dir", str(tmp_path / expect)])
        assert r.returncode == 2 and expect in r.stderr, r.stderr[-2000:]


@pytest.mark.parametrize("extra, expect", [
    (["-coupling_mechanics_evry", "5"], "coupling_mechanics_evry"),
    (["-coupling_mechanics_every", "0"], "coupling_mechanics_every"),
    (["-dt", "-0.03"], "-dt"),
    (["-restart", "/nonexistent/run"], "/nonexistent/run"),
])
def test_bad_input_names_the_option(extra, expect, tmp_path):
    r = run_plexem([*SHORT, *extra, "-output_dir", str(tmp_path)])
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    assert expect in r.stderr


def test_a_mechanics_that_never_iterates_still_rejects_misspelt_options(tmp_path):
    """To 1.5 ms xi is zero: the mechanics never needs a Newton iteration, so MUMPS never
    reads its ICNTL options (run/mech_coupled.opts sets one); those may stay unread, but a
    misspelt mechanics option is still an error."""
    early = [*EM, "-t_end", "1.5", "-snapshot_times", "1.5", "-history_times", "1"]
    s = _run(early, tmp_path / "ok")
    assert s["mechanics_solves"] == 10 and s["newton_per_mechanics_solve"] == 0
    r = run_plexem([*early, "-mech_predictor_ordr", "1", "-output_dir", str(tmp_path / "bad")])
    assert r.returncode == 2 and "mech_predictor_ordr" in r.stderr, r.stderr[-2000:]


def test_an_output_directory_that_cannot_be_written(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    r = run_plexem([*SHORT, "-output_dir", str(blocker / "out")])
    assert r.returncode == 2 and str(blocker) in r.stderr, r.stderr[-2000:]


def test_a_mechanics_failure_stops_with_its_history_and_keeps_the_checkpoint(tmp_path):
    """One Newton iteration allowed and no step cuts: the first mechanics solve with a real
    activation fails; the run stops with status 3 naming the EP step, the time and the
    residuals, after writing its summary (incomplete, with the failure) and probes, and the
    checkpoint written before stays readable."""
    r = run_plexem([*SHORT, "-checkpoint_every", "20", "-mech_snes_max_it", "1",
                    "-mech_snes_linf_atol", "1e-12", "-mech_max_step_cuts", "0",
                    "-output_dir", str(tmp_path)])
    assert r.returncode == 3, r.stdout[-2000:] + r.stderr[-2000:]
    assert "mechanics failed after EP step" in r.stderr and "ms" in r.stderr
    s = summary(tmp_path)
    assert s["complete"] is False and s["failure"]["message"] in r.stderr
    assert f"after EP step {s['failure']['step']}," in s["failure"]["message"]
    assert s["t_end"] < s["failure"]["time"] and (tmp_path / "probes.csv").exists()
    from plexem.io.checkpoint import read_checkpoint
    from plexem.mesh.build import create_box

    ck = read_checkpoint(str(tmp_path), create_box([20, 10, 5], [0, 0, 0], [1, 0.5, 0.25],
                                                   comm=PETSc.COMM_SELF))
    assert ck.step % 20 == 0 and ck.step > 0


def _advance_case():
    """The em_verify box for the mechanics' time loop alone: mesh, fibre frames, u.n = 0 on
    three faces, the x coordinates and em_verify's mechanics options."""
    from plexem.solvers.mechanics import BoundaryCondition

    mesh = _box()
    frames = np.tile([1.0, 0, 0, 0, 1, 0, 0, 0, 1], (mesh.num_cells, 1))
    bcs = [BoundaryCondition("normal", lab) for lab in ("xmin", "ymin", "zmin")]
    x = mesh.coordinates[:, 0]
    opts = {k: v for k, v in _em_options().items() if k.startswith(("mech_", "ho_"))}
    return mesh, frames, bcs, x, opts


@pytest.mark.parallel
def test_advance_is_a_small_step_from_the_last_equilibrium():
    """The mechanics' time loop: each solve starts from the time extrapolation of the last
    equilibria, so a steadily growing activation needs fewer Newton iterations once there
    are two; the result is the equilibrium of a direct solve of the same activation."""
    from plexem.solvers.mechanics import MechanicsSolver

    mesh, frames, bcs, x, opts = _advance_case()
    # Tight solves, so that two equilibria of the same activation can be compared.
    opts.update(mech_snes_linf_atol="1e-12", mech_ksp_rtol="1e-12")
    with petsc_options(**opts):
        ms = MechanicsSolver(mesh, frames, bcs)
        its = []
        for k in range(1, 9):
            ms.set_activation(-0.004 * k * (1 - x))
            its.append(ms.advance(0.15 * k))
        direct = MechanicsSolver(mesh, frames, bcs)
        direct.set_activation(-0.032 * (1 - x))
        direct.solve()
    assert np.mean(its[2:]) < 0.7 * its[1], its
    diff = ms.solution.copy()
    diff.axpy(-1.0, direct.solution)
    assert diff.norm() <= 1e-9 * direct.solution.norm()


def test_a_quadratic_predictor_saves_newton_iterations_on_a_smooth_path():
    """An activation that grows smoothly and faster and faster in time (as xi does after
    the upstroke): the equilibria lie on a smooth curve u(t), which the quadratic through
    the last three follows to O(dt^3) against the line's O(dt^2), so from the fourth solve
    on Newton starts closer and needs fewer iterations in total."""
    from plexem.solvers.mechanics import MechanicsSolver

    mesh, frames, bcs, x, opts = _advance_case()
    opts.update(mech_snes_linf_atol="1e-11", mech_ksp_rtol="1e-12")
    newton = {}
    for order in (1, 2):
        opts["mech_predictor_order"] = str(order)
        with petsc_options(**opts):
            ms = MechanicsSolver(mesh, frames, bcs)
            its = []
            for k in range(1, 11):
                ms.set_activation(-0.0004 * k * k * (1 - x) * (1 + x))
                its.append(ms.advance(0.15 * k))
        newton[order] = its
    assert newton[1][:3] == newton[2][:3]  # the same until three equilibria are known
    assert sum(newton[2][3:]) < sum(newton[1][3:]), newton
