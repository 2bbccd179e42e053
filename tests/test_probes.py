"""Probes: field values at arbitrary points, located in parallel.  Serial and on 2 ranks.

Exactness is checked where Q1 is exact: trilinear fields on boxes whose cells stay
rectangular (the grid lines are moved, the cells are not distorted), linear fields and the
coordinates themselves on distorted and curved meshes (on a distorted hexahedron x*y*z is
not in the isoparametric Q1 space, so it could not be reproduced there).

Locating 100 random points in a 64^3 box (262144 cells) took about 0.02 s per rank,
serially and on 2 ranks (after numba's compilation is cached).
"""

import re

import numpy as np
import pytest

from plexem.fem.probes import ProbeError, Probes
from plexem.mesh.build import create_box
from plexem.mesh.ring import create_ring, ring_divisions

pytestmark = pytest.mark.parallel

LOWER, UPPER = np.array([0.0, -1.0, 0.5]), np.array([2.0, 0.5, 1.25])


def trilinear(p):
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    return 1 + x + 2 * y - z + x * y * z


def linear(p):
    return 2 - p[:, 0] + 3 * p[:, 1] + 0.5 * p[:, 2]


def stretch(t):
    """A smooth increasing map of [0, 1] onto itself: moves grid lines, not the ends."""
    return t + 0.08 * np.sin(2 * np.pi * t)


def stretched_box(faces, lower=LOWER, upper=UPPER):
    """A box whose grid lines are moved by ``stretch`` in each direction separately, so the
    cells are rectangular boxes of unequal sizes.  Returns the mesh and the grid lines.

    Every rank applies the same function to its own vertices, so shared vertices agree.
    """
    mesh = create_box(faces, lower, upper)
    x = mesh.coordinates
    x[:] = lower + (upper - lower) * stretch((x - lower) / (upper - lower))
    lines = [lower[d] + (upper[d] - lower[d]) * stretch(np.linspace(0, 1, faces[d] + 1))
             for d in range(3)]
    return mesh, lines


def distorted_box(faces, comm=None):
    """The unit box with interior vertices moved by a smooth non-separable map (cells are
    genuinely trilinear); the boundary stays in place."""
    mesh = create_box(faces, (0, 0, 0), (1, 1, 1), comm=comm)
    x = mesh.coordinates
    x += 0.05 * np.sin(np.pi * x[:, [1, 2, 0]]) * np.sin(np.pi * x)
    return mesh


def random_points(n, lower, upper, seed):
    # The same seed gives every rank the same points.
    rng = np.random.default_rng(seed)
    return lower + (upper - lower) * rng.random((n, 3))


def check_ownership(probes, comm):
    """Every point has one owner, the same on all ranks, and only that rank holds its cell.

    The checks are combined over the ranks before asserting, so that a failure on one rank
    fails all of them instead of leaving the others waiting in the next collective call.
    """
    mine = probes.owner == comm.rank
    same_owner = all(np.array_equal(o, probes.owner) for o in comm.allgather(probes.owner))
    owned_total = comm.allreduce(int(mine.sum()))
    local = {
        "owner the same on all ranks": same_owner,
        "owner is a rank": probes.owner.min() >= 0 and probes.owner.max() < comm.size,
        "cells exactly on the owner": np.array_equal(probes.cells >= 0, mine),
        "xi NaN off the owner": bool(np.isnan(probes.xi[~mine]).all()),
        "xi within tolerance": bool(np.all(np.abs(probes.xi[mine]) <= 1 + probes.tol)),
        "each point owned once": owned_total == len(probes),
        "every point found": bool(np.all(probes.multiplicity >= 1)),
    }
    failed = {k for checks in comm.allgather(local) for k, ok in checks.items() if not ok}
    assert not failed, f"ownership checks failed on some rank: {sorted(failed)}"


def raised_on_every_rank(comm, exc_type, func, *args, **kwargs):
    """The message of the ``exc_type`` that ``func`` raises, checked to be raised on every
    rank (collectively: a rank that did not raise fails rather than hangs the others)."""
    try:
        func(*args, **kwargs)
        message = None
    except exc_type as exc:
        message = str(exc)
    messages = comm.allgather(message)
    assert all(m is not None for m in messages), f"raised only on some ranks: {messages}"
    return message


@pytest.fixture(scope="module")
def stretched():
    return stretched_box((5, 4, 3))


def test_trilinear_field_exact_at_random_points(stretched, comm):
    mesh, _ = stretched
    pts = random_points(300, LOWER, UPPER, seed=1)
    probes = Probes(mesh, pts)
    check_ownership(probes, comm)
    got = probes.evaluate(trilinear(mesh.coordinates))
    assert got.shape == (300, 1)
    assert np.abs(got[:, 0] - trilinear(pts)).max() < 1e-12


def test_points_on_vertices_edges_faces_counted_once(comm):
    mesh, lines = stretched_box((4, 3, 3))
    # Per direction: the grid lines and the midpoints between them.  Their combinations are
    # the mesh vertices, points on edges and faces and the cell centres, boundary included.
    levels = [np.sort(np.concatenate([g, (g[1:] + g[:-1]) / 2])) for g in lines]
    grid = np.meshgrid(*levels, indexing="ij")
    pts = np.column_stack([g.ravel() for g in grid])
    probes = Probes(mesh, pts)
    check_ownership(probes, comm)
    got = probes.evaluate(np.column_stack([trilinear(mesh.coordinates), mesh.coordinates]))
    # A value counted on two ranks would come out doubled.
    assert np.abs(got[:, 0] - trilinear(pts)).max() < 1e-12
    assert np.abs(got[:, 1:] - pts).max() < 1e-12
    if comm.size > 1:
        # The partition interface passes through some of these points: they were found on
        # both ranks and still counted once.
        assert probes.multiplicity.max() == 2


def test_coordinates_and_linear_field_exact_on_distorted_box(comm):
    mesh = distorted_box((5, 4, 4))
    pts = random_points(200, np.zeros(3), np.ones(3), seed=2)
    pts[:3] = [[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5]]
    probes = Probes(mesh, pts)
    check_ownership(probes, comm)
    got = probes.evaluate(np.column_stack([linear(mesh.coordinates), mesh.coordinates]))
    assert np.abs(got[:, 0] - linear(pts)).max() < 1e-12
    # Interpolating the coordinates inverts the trilinear map: it must give the points back.
    assert np.abs(got[:, 1:] - pts).max() < 1e-12


@pytest.fixture(scope="module")
def ring():
    return create_ring()


def test_ring_linear_field_exact_inside_annulus(ring, comm):
    r_in, r_out, height = 0.25, 0.5, 0.25
    n_theta = ring_divisions(0.0625)[1]
    # Between two boundary vertices the mesh's outer face is a chord, inside the circle.
    r_max = r_out * np.cos(np.pi / n_theta) - 1e-6
    rng = np.random.default_rng(3)
    n = 300
    r = r_in + (r_max - r_in) * rng.random(n)
    theta = 2 * np.pi * rng.random(n)
    pts = np.column_stack([r * np.cos(theta), height * rng.random(n), r * np.sin(theta)])
    # Mesh vertices on the boundary circles, bottom and top.
    pts[:3] = [[r_in, 0, 0], [r_out, height, 0], [-r_in, height / 2, 0]]
    probes = Probes(ring, pts)
    check_ownership(probes, comm)
    got = probes.evaluate(np.column_stack([linear(ring.coordinates), ring.coordinates]))
    assert np.abs(got[:, 0] - linear(pts)).max() < 1e-12
    assert np.abs(got[:, 1:] - pts).max() < 1e-12


def test_ring_point_in_the_hole_is_outside(ring, comm):
    # Inside the bounding box, but in no cell.
    msg = raised_on_every_rank(comm, ProbeError, Probes, ring, [[0.3, 0.1, 0], [0, 0.1, 0]])
    assert "probe 1 at (0, 0.1, 0) is outside the mesh 'ring'" in msg


def test_p0_value_of_the_containing_cell(stretched, comm):
    mesh, lines = stretched
    pts = random_points(400, LOWER, UPPER, seed=4)
    probes = Probes(mesh, pts)
    centroids = mesh.coordinates[mesh.cell_vertices].mean(axis=1)
    got = probes.evaluate_cells(centroids)
    # A scalar P0 field (1D input): the global cell number identifies the cells.
    number = probes.evaluate_cells(mesh.cell_global.astype(float))
    # The cell containing a point, from the grid lines: its centroid is the mid-cell point.
    index = np.column_stack([np.clip(np.searchsorted(lines[d], pts[:, d]) - 1, 0,
                                     len(lines[d]) - 2) for d in range(3)])
    expected = np.column_stack([(lines[d][index[:, d]] + lines[d][index[:, d] + 1]) / 2
                                for d in range(3)])
    assert np.abs(got - expected).max() < 1e-12
    assert number.shape == (400, 1)
    flat = np.ravel_multi_index(index.T, [len(g) - 1 for g in lines])
    same_cell = flat[:, None] == flat[None, :]
    assert np.array_equal(same_cell, number[:, 0][:, None] == number[:, 0][None, :])


def test_distributed_matches_serial_mesh(comm):
    from petsc4py import PETSc

    distributed = distorted_box((6, 5, 4))
    serial = distorted_box((6, 5, 4), comm=PETSc.COMM_SELF)
    pts = random_points(100, np.zeros(3), np.ones(3), seed=5)
    a = Probes(distributed, pts).evaluate(trilinear(distributed.coordinates))
    b = Probes(serial, pts).evaluate(trilinear(serial.coordinates))
    assert np.abs(a - b).max() < 1e-14


def test_many_points(comm):
    mesh, _ = stretched_box((12, 10, 8))
    pts = random_points(10000, LOWER, UPPER, seed=6)
    probes = Probes(mesh, pts)
    check_ownership(probes, comm)
    assert np.abs(probes.evaluate(trilinear(mesh.coordinates))[:, 0]
                  - trilinear(pts)).max() < 1e-12


def test_outside_point_raises_on_every_rank(stretched, comm):
    mesh, _ = stretched
    pts = [[1.0, 0.0, 1.0], [0.5, -0.5, 0.75], [5.0, 0.0, 0.0], [1.5, 0.25, 1.0]]
    msg = raised_on_every_rank(comm, ProbeError, Probes, mesh, pts)
    assert re.search(r"probe 2 at \(5, 0, 0\) is outside the mesh 'box' "
                     r"\(bounding box \(0, -1, 0.5\) to \(2, 0.5, 1.25\)", msg), msg
    msg = raised_on_every_rank(comm, ProbeError, Probes, mesh,
                               [[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 0.0, 2.0]])
    assert re.search(r"probe 0 .*2 of 3 probes are outside \(indices 0, 2\)", msg), msg


def test_point_within_tolerance_of_boundary_is_found(comm):
    mesh = create_box((4, 4, 4))
    tol = 1e-10
    # With h = 1/4 a distance d outside the face is 8 d in reference coordinates.
    pts = np.array([[1 + 0.05 * tol, 0.3, 0.6], [1 + 0.05 * tol, 1 + 0.05 * tol, -0.05 * tol]])
    probes = Probes(mesh, pts, tol=tol)
    check_ownership(probes, comm)
    got = probes.evaluate(trilinear(mesh.coordinates))[:, 0]
    far = [[0.5, 0.5, 0.5], [1 + 0.5 * tol, 0.3, 0.6]]
    msg = raised_on_every_rank(comm, ProbeError, Probes, mesh, far, tol=tol)
    # A looser tolerance takes it in.
    Probes(mesh, far, tol=1e-8)
    assert np.abs(got - trilinear(pts)).max() < 1e-12
    assert "probe 1 at" in msg


def test_bad_input(stretched, comm):
    mesh, _ = stretched
    # Shape errors are raised before any communication, on every rank alike.
    with pytest.raises(ValueError, match="npts x 3"):
        Probes(mesh, np.zeros((4, 2)))
    msg = raised_on_every_rank(comm, ValueError, Probes, mesh, [[1.0, np.nan, 1.0]])
    assert "finite" in msg
    probes = Probes(mesh, [[1.0, 0.0, 1.0]])
    with pytest.raises(ValueError, match="one row per local vertex"):
        probes.evaluate(np.zeros(mesh.coordinates.shape[0] + 1))
    if comm.size > 1:
        msg = raised_on_every_rank(comm, ValueError, Probes, mesh,
                                   [[1.0, 0.0, 1.0], [1.0, 0.0, 1.0 + 0.01 * comm.rank]])
        assert "probe 1 differs between ranks" in msg
        msg = raised_on_every_rank(comm, ValueError, Probes, mesh, np.zeros((1 + comm.rank, 3)))
        assert "same points on every rank" in msg


@pytest.mark.parallel
def test_a_point_between_cells_reads_the_same_cell_on_any_partition():
    """A probe on a vertex shared by 8 cells (and, on 2 ranks, by both partitions) takes
    the cell with the smallest centre, so cell fields at probes do not depend on the
    partition."""
    mesh = create_box([4, 4, 4], [0, 0, 0], [1, 1, 1])
    centroids = mesh.coordinates[mesh.cell_vertices].mean(axis=1)
    probes = Probes(mesh, [[0.5, 0.5, 0.5], [0.25, 0.5, 1.0], [0.6, 0.6, 0.6]])
    got = probes.evaluate_cells(centroids)
    assert np.allclose(got, [[0.375] * 3, [0.125, 0.375, 0.875], [0.625] * 3],
                       atol=1e-14, rtol=0)
