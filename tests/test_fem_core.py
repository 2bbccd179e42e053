"""The finite-element core: reference element, dof layout, assembly identities, exactness,
boundary integrals and the Taylor test.  Serial and on 2 ranks."""

import numba
import numpy as np
import pytest

from plexem.fem.assembly import Form, integrate
from plexem.fem.reference import XI_NODES, Quadrature, gauss_hex, q1_basis
from plexem.fem.space import DirichletBC, Field, FunctionSpace
from plexem.fem.standard import laplace_jacobian, laplace_residual, unit
from plexem.fem.taylor import taylor_test
from plexem.mesh.build import create_box
from plexem.mesh.core import BOX_FACE_NAMES
from plexem.physics import poisson
from plexem.physics.kernel_blocks import zero_jacobian_blocks

pytestmark = pytest.mark.parallel

LOWER, UPPER = (0.0, -1.0, 0.5), (2.0, 0.5, 1.25)


@numba.njit(cache=True)
def mass_jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3):
    """g0 = I: the consistent mass matrix of every component."""
    zero_jacobian_blocks(g0, g1, g2, g3)
    for c in range(g0.shape[0]):
        g0[c, c] = 1.0


@numba.njit(cache=True)
def unit_face(u, gu, a, ga, x, n, k):
    """1 on faces: integrates to the area of a boundary label."""
    return 1.0


@pytest.fixture(scope="module")
def box():
    return create_box((5, 4, 3), LOWER, UPPER)


def test_q1_basis_partition_of_unity_and_nodal():
    pts, w = gauss_hex(3)
    phi, dphi = q1_basis(pts)
    assert np.allclose(phi.sum(axis=1), 1.0)
    assert np.allclose(dphi.sum(axis=1), 0.0)
    assert np.isclose(w.sum(), 8.0)
    phin, _ = q1_basis(XI_NODES)
    assert np.allclose(phin, np.eye(8))


def test_gauss_rules_integrate_polynomials():
    # The n-point rule is exact to degree 2n-1 in each variable.
    for n in (2, 3):
        pts, w = gauss_hex(n)
        deg = 2 * n - 1
        exact = (2.0 / (deg + 1)) if deg % 2 == 0 else 0.0
        assert np.isclose(w @ (pts[:, 0] ** (deg - 1)), 2.0 / deg * 4.0)
        assert np.isclose(w @ (pts[:, 1] ** deg), exact * 4.0)


def test_cell_dofs_layout_mixed_q1_p0(box):
    space = FunctionSpace(box, [Field("u", "Q1", 3), Field("p", "P0", 1),
                                Field("stress", "P0", 6)])
    assert space.dofs_per_cell == 8 * 3 + 1 + 6
    nloc = space.create_local_vec().getSize()
    assert space.cell_dofs.min() >= 0 and space.cell_dofs.max() < nloc
    # Every local dof appears in some cell, each cell's dofs are distinct.
    assert np.unique(space.cell_dofs).size == nloc
    assert all(np.unique(row).size == row.size for row in space.cell_dofs)
    gsize = space.create_global_vec().getSize()
    assert gsize == 3 * box.num_global_vertices + 7 * box.num_global_cells


def _assembled(space, jacobian):
    form = Form(space, None, jacobian)
    mat = space.create_matrix()
    u = space.create_global_vec()
    u.zeroEntries()
    return form.assemble_jacobian(u, mat)


def test_mass_matrix_sums_to_box_volume(box):
    space = FunctionSpace(box, [Field("u", "Q1", 1)])
    mass = _assembled(space, mass_jacobian)
    ones = space.create_global_vec()
    ones.set(1.0)
    y = ones.duplicate()
    mass.mult(ones, y)
    volume = np.prod(np.subtract(UPPER, LOWER))
    assert abs(y.sum() - volume) < 1e-13 * volume
    assert mass.isSymmetric(1e-14)


def test_stiffness_annihilates_constants_and_is_symmetric(box):
    space = FunctionSpace(box, [Field("u", "Q1", 3)])
    stiff = _assembled(space, laplace_jacobian)
    c = space.create_global_vec()
    c.set(2.5)
    y = c.duplicate()
    stiff.mult(c, y)
    assert y.norm(3) < 1e-12 * stiff.norm(3)
    assert stiff.isSymmetric(1e-13)


@numba.njit(cache=True)
def _linear_error(u, gu, a, ga, x, k):
    ex = 1.0 + 2.0 * x[0] - 3.0 * x[1] + 0.5 * x[2]
    return (u[0] - ex) ** 2 + (gu[0, 0] - 2.0) ** 2 + (gu[0, 1] + 3.0) ** 2 + (gu[0, 2] - 0.5) ** 2


def test_linear_field_reproduced_exactly():
    # A trilinear-distorted mesh: the element must still reproduce linear fields.
    mesh = create_box((4, 4, 4), (0, 0, 0), (1, 1, 1))
    x = mesh.coordinates
    x += 0.05 * np.sin(np.pi * x[:, [1, 2, 0]]) * np.sin(np.pi * x)  # keeps the boundary
    from plexem.fem.assembly import geometry_of  # noqa: F401  (geometry built after moving)

    bcs = [DirichletBC("u", name, value=lambda p: 1 + 2 * p[:, 0] - 3 * p[:, 1] + 0.5 * p[:, 2])
           for name in BOX_FACE_NAMES]
    space = FunctionSpace(mesh, [Field("u", "Q1", 1)], bcs=bcs)
    form = Form(space, laplace_residual, laplace_jacobian)
    u = space.create_global_vec()
    u.zeroEntries()
    r = u.duplicate()
    mat = space.create_matrix()
    form.assemble_jacobian(u, mat)
    form.assemble_residual(u, r)
    from petsc4py import PETSc

    ksp = PETSc.KSP().create(comm=mesh.dm.comm)
    ksp.setOperators(mat)
    ksp.setType("cg")
    ksp.getPC().setType("jacobi")
    ksp.setTolerances(rtol=1e-15, atol=1e-15, max_it=2000)
    du = u.duplicate()
    ksp.solve(r, du)
    u.axpy(-1.0, du)
    err = integrate(space, _linear_error, u, quadrature_order=3)
    assert np.sqrt(err) < 1e-11


def test_fields_at_gauss_points_are_exact_for_linear_fields():
    # What one solver hands another: a linear vector field's values and gradient at the
    # Gauss points, on distorted cells (plexem.fem.fields).
    from plexem.fem.fields import gradients_at_points, values_at_points
    from plexem.fem.reference import q1_basis

    mesh = create_box((3, 2, 2), (0, 0, 0), (1, 0.5, 0.4))
    x = mesh.coordinates
    x[:, 0] += 0.1 * x[:, 1] ** 2 + 0.05 * x[:, 2]
    space = FunctionSpace(mesh, [Field("u", "Q1", 3), Field("p", "P0", 1)])
    A = np.array([[0.1, 0.2, -0.3], [0.0, 0.5, 0.1], [0.2, -0.1, 0.0]])
    local = space.create_local_vec()
    arr = local.getArray()
    arr[space.field_offsets(0)[:, None] + np.arange(3)] = x @ A.T + 1.0
    grads = gradients_at_points(space, arr, "u")
    assert grads.shape == (mesh.num_cells, 8, 3, 3)
    assert np.abs(grads - A).max(initial=0) < 1e-13
    vals = values_at_points(space, arr, "u")
    points = np.einsum("qa,cad->cqd", q1_basis(space.quadrature.points)[0],
                       x[mesh.cell_vertices])
    assert np.abs(vals - (points @ A.T + 1.0)).max(initial=0) < 1e-13
    with pytest.raises(ValueError, match="not Q1"):
        gradients_at_points(space, arr, "p")


def test_boundary_face_areas(box):
    space = FunctionSpace(box, [Field("u", "Q1", 1)])
    ext = np.subtract(UPPER, LOWER)
    for k, name in enumerate(BOX_FACE_NAMES):
        axis = k // 2
        area = np.prod(np.delete(ext, axis))
        got = integrate(space, unit_face, label=name)
        assert abs(got - area) < 1e-13 * area, name
    assert abs(integrate(space, unit) - np.prod(ext)) < 1e-13


@numba.njit(cache=True)
def _normal_flux(u, gu, a, ga, x, n, k):
    # Integrates (x, y, z) . n: by the divergence theorem the sum over all faces is 3 |V|.
    return x[0] * n[0] + x[1] * n[1] + x[2] * n[2]


def test_outward_normals_divergence_theorem(box):
    space = FunctionSpace(box, [Field("u", "Q1", 1)])
    total = sum(integrate(space, _normal_flux, label=name) for name in BOX_FACE_NAMES)
    assert abs(total - 3 * np.prod(np.subtract(UPPER, LOWER))) < 1e-12


@numba.njit(cache=True)
def _g_nonlinear_wrong(u, gu, a, ga, x, k, g0, g1, g2, g3):
    # Drops the 2 u grad u term: a deliberately inconsistent Jacobian.
    poisson.g_nonlinear(u, gu, a, ga, x, k, g0, g1, g2, g3)
    for d in range(3):
        g2[0, 0, d] = 0.0


def test_label_set_on_one_rank_constrains_every_copy_of_its_vertices():
    """A Dirichlet label on one ymin face, set after distribution on the rank holding the
    face: every rank holding one of its 4 vertices constrains it (the copies of a vertex
    whose cells on another rank lack the face included), and 4 dofs are constrained."""
    from plexem.mesh.build import face_centroids, label_points
    from plexem.petsc import plex
    from plexem.petsc.plex import stratum

    mesh = create_box((6, 2, 2), partitioner="simple")
    comm = mesh.dm.comm.tompi4py()
    fstart, fend = mesh.dm.getHeightStratum(1)
    ymin = stratum(mesh.dm, "ymin")
    ymin = ymin[(ymin >= fstart) & (ymin < fend)]
    centres = np.round(face_centroids(mesh.dm, ymin), 9)
    every = sorted({tuple(c) for cs in comm.allgather(centres.tolist()) for c in cs})
    assert len(every) == 12
    held = {tuple(x) for x in np.round(mesh.coordinates, 9)}
    crossings = 0
    for k, centre in enumerate(every):
        name = f"patch{k}"
        label_points(mesh.dm, name, ymin[(centres == centre).all(axis=1)])
        mine = plex.closure_vertex_set(mesh.dm, stratum(mesh.dm, name)) - mesh.vstart
        verts = mesh.label_vertices(name)
        x = {tuple(p) for p in np.round(mesh.coordinates[verts], 9)}
        union = {p for ps in comm.allgather(sorted(x)) for p in ps}
        assert len(union) == 4
        assert x == union & held
        crossings += comm.allreduce(len(verts) - len(mine))
        space = FunctionSpace(mesh, [Field("u", "Q1", 1)],
                              bcs=[DirichletBC("u", name, value=1.0)])
        assert space.create_global_vec().getSize() == 7 * 3 * 3 - 4
    # On 2 ranks some faces' vertices are held by a rank without the face.
    assert (crossings > 0) == (comm.size > 1)


def test_a_mesh_is_cut_the_same_way_whatever_was_partitioned_before():
    """The default partitioner gives each rank the same cells of a box the second time
    it is built in a process, after another mesh was partitioned in between."""

    def cells_held(faces):
        mesh = create_box(faces, (0, 0, 0), (1, 1, 0.25))
        centres = mesh.coordinates[mesh.cell_vertices].mean(axis=1)
        return sorted(map(tuple, np.round(centres, 9).tolist()))

    first = cells_held((16, 16, 4))
    for faces in [(8, 8, 2), (12, 10, 3), (16, 16, 4)]:
        cells_held(faces)
    assert cells_held((16, 16, 4)) == first


def _taylor(jacobian):
    mesh = create_box((4, 4, 4))
    space = FunctionSpace(mesh, [Field("u", "Q1", 1)],
                          bcs=[DirichletBC("u", "xmin", value=0.3)])
    form = Form(space, poisson.f_nonlinear, jacobian)
    u = space.interpolate({"u": lambda p: 0.5 + np.sin(3 * p[:, 0]) * p[:, 1]})
    du = space.interpolate({"u": lambda p: np.cos(2 * p[:, 2]) + p[:, 0]})
    mat = space.create_matrix()
    return taylor_test(form.assemble_residual,
                       lambda x, _: form.assemble_jacobian(x, mat), u, du)


def test_taylor_nonlinear_poisson_slope_two():
    h, err, slopes, first = _taylor(poisson.g_nonlinear)
    assert np.all(np.abs(slopes - 2.0) < 0.1), slopes
    assert np.all(err < first)


def test_taylor_detects_wrong_jacobian():
    h, err, slopes, first = _taylor(_g_nonlinear_wrong)
    assert np.all(np.abs(slopes - 1.0) < 0.1), slopes


def test_quadrature_rejects_unknown_order():
    with pytest.raises(ValueError, match="2 or 3"):
        Quadrature(4)
