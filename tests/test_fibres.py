"""Rule-based fibres: the pointwise rule (plexem.physics.fibres), the transmural potential in
both discretisations (plexem.solvers.fibres), rank independence, the lv_fibres experiment
and bad input."""

import math

import numpy as np
import pytest
from helpers import petsc_options, run_plexem, summary
from mpi4py import MPI

from plexem.mesh.build import create_box, label_points
from plexem.mesh.core import MeshError
from plexem.mesh.ellipsoid import create_ellipsoid, preset
from plexem.options import OptionError
from plexem.petsc.plex import stratum
from plexem.physics.fibres import fibre_angle, helix_angle, rule_based_frame, rule_based_frames
from plexem.solvers.fibres import (
    compute_fibres,
    fibres_from_options,
    transmural_helix,
)

COMM = MPI.COMM_WORLD
THETA_ENDO, THETA_EPI = 60.0, -50.0


# -- the pointwise rule -------------------------------------------------------------------
def test_frames_are_orthonormal_and_s0_follows_the_flux():
    rng = np.random.default_rng(5)
    n = 2000
    phi = rng.uniform(0, 1, n)
    zeta = rng.normal(size=(n, 3)) * rng.uniform(0.01, 10, (n, 1))
    k0 = np.array([0.0, 1.0, 0.0])
    frames = np.empty((n, 9))
    assert rule_based_frames(phi, zeta, k0, THETA_ENDO, THETA_EPI, frames) == 0
    f = frames.reshape(n, 3, 3)
    assert np.abs(np.einsum("pij,pkj->pik", f, f) - np.eye(3)).max() < 1e-12
    assert np.abs(np.linalg.det(f) - 1).max() < 1e-12  # (f0, s0, n0 = f0 x s0) right-handed
    s_dir = zeta / np.linalg.norm(zeta, axis=1)[:, None]
    assert np.abs(f[:, 1] - s_dir).max() < 1e-12


def test_fibre_angle_is_theta_of_phi_in_degrees():
    # docs/model.md "Rule-based fibres":
    # theta = (pi/180) [(theta_epi - theta_endo) phi + theta_endo].
    assert fibre_angle(0.0, THETA_ENDO, THETA_EPI) == pytest.approx(math.radians(60))
    assert fibre_angle(1.0, THETA_ENDO, THETA_EPI) == pytest.approx(math.radians(-50))
    assert fibre_angle(0.5, THETA_ENDO, THETA_EPI) == pytest.approx(math.radians(5))


@pytest.mark.parametrize("phi", [0.0, 0.3, 1.0])
def test_rotation_of_the_flat_fibre_gives_the_helix_angle(phi):
    # On a wall parallel to the centreline (s0 radial, k0 = z), the flat fibre is
    # circumferential and f0 makes the angle theta(phi) with it.
    k0 = np.array([0.0, 0.0, 1.0])
    for angle in np.linspace(0, 2 * math.pi, 7):
        s0 = np.array([math.cos(angle), math.sin(angle), 0.0])
        frame = np.empty(9)
        assert rule_based_frame(phi, 3.0 * s0, k0, THETA_ENDO, THETA_EPI, frame)
        want = math.degrees(fibre_angle(phi, THETA_ENDO, THETA_EPI))
        assert helix_angle(frame[:3].copy(), s0, k0) == pytest.approx(want, abs=1e-12)
        # theta = 0 leaves the flat fibre s0 x k0: circumferential.
        flat = np.empty(9)
        rule_based_frame(phi, s0, k0, 0.0, 0.0, flat)
        assert np.allclose(flat[:3], np.cross(s0, k0), atol=1e-14)


def test_sheets_along_the_centreline_still_give_a_frame():
    # At the apex s0 is parallel to k0 and the projected centreline vanishes.
    frame = np.empty(9)
    k0 = np.array([0.0, 1.0, 0.0])
    assert rule_based_frame(0.4, np.array([0.0, -2.0, 0.0]), k0, THETA_ENDO, THETA_EPI, frame)
    f = frame.reshape(3, 3)
    assert np.abs(f @ f.T - np.eye(3)).max() < 1e-12
    assert np.allclose(f[1], [0, -1, 0])


# -- on the ventricle ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def ventricle():
    return create_ellipsoid(preset("paper"))


@pytest.fixture(scope="module")
def fibres(ventricle):
    return {m: compute_fibres(ventricle, m) for m in ("mixed", "q1")}


def label_vertices(mesh, name):
    return mesh.label_vertices(name)


@pytest.mark.parallel
@pytest.mark.parametrize("method", ["mixed", "q1"])
def test_ventricle_frames_are_orthonormal(fibres, method):
    for frames in (fibres[method].node, fibres[method].cell):
        f = frames.reshape(-1, 3, 3)
        err = np.abs(np.einsum("pij,pkj->pik", f, f) - np.eye(3)).max() if len(f) else 0
        assert COMM.allreduce(err, op=MPI.MAX) < 1e-12


@pytest.mark.parallel
@pytest.mark.parametrize("method", ["mixed", "q1"])
def test_potential_is_between_0_and_1_and_takes_the_boundary_values(ventricle, fibres,
                                                                      method):
    pot = fibres[method].potential
    for phi in (pot.phi_node, pot.phi_cell):
        assert COMM.allreduce(float(phi.min()), op=MPI.MIN) >= -1e-12
        assert COMM.allreduce(float(phi.max()), op=MPI.MAX) <= 1 + 1e-12
    assert np.all(pot.phi_node[label_vertices(ventricle, "endo")] == 0.0)
    assert np.all(pot.phi_node[label_vertices(ventricle, "epi")] == 1.0)


@pytest.mark.parallel
@pytest.mark.parametrize("method", ["mixed", "q1"])
def test_sheets_are_parallel_to_grad_phi(fibres, method):
    fb = fibres[method]
    for where, zeta in (("node", fb.potential.zeta_node), ("cell", fb.potential.zeta_cell)):
        unit = zeta / np.linalg.norm(zeta, axis=1)[:, None]
        assert np.abs(fb.s0(where) - unit).max(initial=0) < 1e-12


@pytest.mark.parallel
@pytest.mark.parametrize("method", ["mixed", "q1"])
def test_helix_angle_turns_from_endo_to_epi(ventricle, fibres, method):
    depth, helix, phi = transmural_helix(ventricle, fibres[method], npts=21)
    assert depth[0] == 0 and depth[-1] == pytest.approx(1.0)
    assert np.all(np.diff(helix) < 0), helix  # monotone from theta_endo down to theta_epi
    assert abs(helix[0] - THETA_ENDO) < 3 and abs(helix[-1] - THETA_EPI) < 3, helix
    assert np.all(np.diff(phi) > 0)


@pytest.mark.parallel
def test_mixed_and_q1_fibres_converge_to_each_other():
    # Two O(h) approximations of the same potential: the angle between their fibres must
    # shrink at least like h (halved with h) under refinement of the same shell.  The mean
    # over cells, not the maximum: near the apex s0 is almost parallel to the centreline and
    # the flat fibre turns fast with s0, so single cells there differ by tens of degrees.
    means = []
    for size in (2.0, 1.0):
        mesh = create_ellipsoid(preset("benchmark", size=size))
        a, b = (compute_fibres(mesh, m).cell for m in ("mixed", "q1"))
        cos = np.abs(np.einsum("ci,ci->c", a[:, :3], b[:, :3]))
        angles = np.concatenate(COMM.allgather(np.degrees(np.arccos(np.clip(cos, 0, 1)))))
        means.append(angles.mean())
    assert means[0] / means[1] > 2.0, means


# -- exactness of the mixed method on a box -----------------------------------------------
def box_ventricle(faces=(4, 3, 3)):
    """A box whose xmin face is 'endo', xmax 'epi' and the rest 'base': phi = x exactly."""
    mesh = create_box(faces, distribute_mesh=True)
    dm = mesh.dm
    for name, parts in (("endo", ["xmin"]), ("epi", ["xmax"]),
                        ("base", ["ymin", "ymax", "zmin", "zmax"])):
        dm.createLabel(name)
        label_points(dm, name, np.concatenate([stratum(dm, p) for p in parts]))
    return mesh


@pytest.mark.parallel
def test_mixed_method_is_exact_for_a_linear_potential():
    mesh = box_ventricle()
    # An affine map keeps the cells parallelepipeds (non-trivial Piola map; RT0 x P0 is
    # exact for a linear potential there): x' = 2x, y' = y + 0.3 z, z' = z.  The base faces
    # stay parallel to x, so phi = x'/2 and zeta = (1/2, 0, 0) solve the problem.
    mesh.coordinates[:, 0] *= 2.0
    mesh.coordinates[:, 1] += 0.3 * mesh.coordinates[:, 2]
    pot = compute_fibres(mesh, "mixed", k0=[0, 0, 1]).potential
    centroids = mesh.coordinates[mesh.cell_vertices].mean(axis=1)
    assert np.abs(pot.phi_cell - centroids[:, 0] / 2).max() < 1e-12
    assert np.abs(pot.zeta_cell - [0.5, 0, 0]).max() < 1e-12
    assert np.abs(pot.zeta_node - [0.5, 0, 0]).max() < 1e-12
    # The lumped projection of the P0 phi is exact inside (where the cells around a vertex
    # are symmetric); the boundary vertices carry the Dirichlet values.
    ends = np.isclose(mesh.coordinates[:, 0], 0) | np.isclose(mesh.coordinates[:, 0], 2)
    assert np.abs(pot.phi_node[ends] - mesh.coordinates[ends, 0] / 2).max() == 0


# -- rank independence --------------------------------------------------------------------
def _by_position(points, values):
    """values sorted by the (rounded) coordinates of their points, gathered on every rank."""
    pts = np.vstack(COMM.allgather(points))
    vals = np.vstack(COMM.allgather(values))
    order = np.lexsort(np.round(pts, 9).T[::-1])
    return pts[order], vals[order]


@pytest.mark.parallel
def test_fibres_are_the_same_on_any_number_of_ranks():
    shell = preset("benchmark", size=2.0)
    dist = create_ellipsoid(shell)
    serial = _serial_ellipsoid(shell)  # the same mesh on this rank alone
    fd = compute_fibres(dist, "mixed")
    fs = compute_fibres(serial, "mixed")
    owned = dist.vertex_owned
    p1, v1 = _by_position(dist.coordinates[owned], fd.node[owned])
    p0, v0 = np.asarray(serial.coordinates), fs.node
    order = np.lexsort(np.round(p0, 9).T[::-1])
    assert np.array_equal(np.round(p1, 9), np.round(p0[order], 9))
    assert np.abs(v1 - v0[order]).max() < 1e-12
    c1, w1 = _by_position(dist.coordinates[dist.cell_vertices].mean(axis=1), fd.cell)
    c0 = serial.coordinates[serial.cell_vertices].mean(axis=1)
    order = np.lexsort(np.round(c0, 9).T[::-1])
    assert np.abs(w1 - fs.cell[order]).max() < 1e-12


def _serial_ellipsoid(shell):
    from petsc4py import PETSc

    return create_ellipsoid(shell, comm=PETSc.COMM_SELF)


# -- bad input and the experiment ---------------------------------------------------------
@pytest.mark.parallel
def test_fibres_need_the_three_labels():
    with pytest.raises(MeshError, match="endo, epi, base"):
        compute_fibres(create_box([2, 2, 2]), "q1", k0=[0, 0, 1])


@pytest.mark.parallel
def test_bad_fibre_options(ventricle):
    with petsc_options(fib_method="bdm2"):
        with pytest.raises(OptionError, match="fib_method"):
            fibres_from_options(ventricle)
    with petsc_options(fib_centreline="0,0,0"):
        with pytest.raises(OptionError, match="fib_centreline"):
            fibres_from_options(ventricle)
    with petsc_options(fib_theta_epi="steep"):
        with pytest.raises(OptionError, match="fib_theta_epi"):
            fibres_from_options(ventricle)


def test_lv_fibres_experiment(tmp_path):
    out = tmp_path / "lv"
    r = run_plexem(["-options_file", "run/lv_fibres.opts", "-output_dir", str(out),
                    "-ellipsoid_preset", "benchmark", "-mesh_size", "2", "-fib_compare"])
    assert r.returncode == 0, r.stderr
    s = summary(out)
    helix = np.array(s["helix_angle_deg"])
    assert len(helix) == len(s["transmural_depth"]) == 21
    assert np.all(np.diff(helix) < 0)
    assert abs(helix[0] - 60) < 3 and abs(helix[-1] + 50) < 3
    assert s["phi_min"] == 0.0 and s["phi_max"] == 1.0
    assert s["orthonormality_error"] < 1e-12
    assert 0 < s["mesh"]["scaled_jacobian_min"] <= 1
    # The run's mesh is the one these options build in this process too.
    from petsc4py import PETSc

    here = create_ellipsoid(preset("benchmark", size=2.0), comm=PETSc.COMM_SELF).identity()
    assert {k: s["mesh"][k] for k in here} == here
    assert s["comparison"]["method"] == "q1"
    for name in ("lv_fibres.xdmf", "lv_fibres.h5", "lv_fibres.png"):
        assert (out / name).stat().st_size > 0


@pytest.mark.parallel
def test_one_cell_through_the_wall():
    # Q1: every vertex is on endo or epi, nothing to solve; mixed: still a saddle point.
    mesh = create_ellipsoid(preset("benchmark", size=3.0, layers=1))
    for method in ("q1", "mixed"):
        pot = compute_fibres(mesh, method).potential
        assert np.all((pot.phi_node == 0) | (pot.phi_node == 1))
        assert COMM.allreduce(float(np.abs(pot.phi_cell - 0.5).max(initial=0)),
                              op=MPI.MAX) < 0.2
