"""Mesh import (plexem.mesh.importer) and the ring (plexem.mesh.ring).

Files are written on rank 0 into a directory shared by all ranks; every count is global
(``num_global_cells``, sums over ranks), so the tests hold on any number of ranks.
"""

import math
import os
import shutil
import tempfile

import meshio
import numpy as np
import pytest
from mpi4py import MPI

from plexem.fem.geometry import cell_geometry, face_geometry
from plexem.fem.reference import HEX_FACE_AXIS, Quadrature
from plexem.mesh.build import face_centroids
from plexem.mesh.core import MeshError
from plexem.mesh.identity import coordinate_checksum, mesh_identity
from plexem.mesh.importer import read_mesh
from plexem.mesh.quality import cell_quality
from plexem.mesh.ring import (
    PERTURBATION,
    RING_CONSTRUCTION_VERSION,
    RING_FACE_NAMES,
    RING_LAYOUTS,
    create_ring,
    ring_arrays,
    ring_divisions,
    ring_generator,
)
from plexem.petsc import init
from plexem.petsc.plex import stratum

PETSc = init()

COMM = MPI.COMM_WORLD
HEIGHT, R_IN, R_OUT = 0.25, 0.25, 0.5


# -- helpers ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def shared_dir():
    """A temporary directory that every rank sees under the same name."""
    path = tempfile.mkdtemp(prefix="plexem-test-import-") if COMM.rank == 0 else None
    path = COMM.bcast(path, root=0)
    yield path
    COMM.Barrier()
    if COMM.rank == 0:
        shutil.rmtree(path, ignore_errors=True)


def write_on_rank0(mesh, path, **kwargs):
    if COMM.rank == 0:
        meshio.write(path, mesh, **kwargs)
    COMM.Barrier()


@pytest.fixture(scope="module", params=RING_LAYOUTS)
def ring(request):
    return create_ring(0.0625, layout=request.param)


def global_sum(x):
    return COMM.allreduce(x)


def true_boundary_faces(dm):
    """Faces on the boundary of the global mesh held by this rank.

    A face with one cell here is on a partition boundary when it is shared with another
    rank (a leaf of the point SF, or a root other ranks point to); on the global boundary
    otherwise (with no overlap, such a face exists on one rank only).
    """
    pstart, pend = dm.getChart()
    shared = np.zeros(pend - pstart, dtype=bool)
    if dm.comm.getSize() > 1:
        sf = dm.getPointSF()
        _, ilocal, iremote = sf.getGraph()
        leaves = np.arange(len(iremote)) if ilocal is None else np.asarray(ilocal)
        shared[leaves] = True
        degree = np.asarray(sf.computeDegree())
        shared[:len(degree)] |= degree > 0
    fstart, fend = dm.getHeightStratum(1)
    return np.array([f for f in range(fstart, fend)
                     if dm.getSupportSize(f) == 1 and not shared[f]], dtype=np.int64)


def total_volume(mesh):
    quad = Quadrature(2)
    _, detj = cell_geometry(mesh.coordinates, mesh.cell_vertices, quad.dphi)
    # With no overlap every local cell is owned: the sum over ranks counts each once.
    return global_sum(float((detj @ quad.weights).sum()))


def face_area(mesh, name):
    quad = Quadrature(2)
    cells, lfaces = mesh.boundary_faces(name)
    _, da, _ = face_geometry(mesh.coordinates, mesh.cell_vertices, cells, lfaces,
                             quad.face_dphi, HEX_FACE_AXIS)
    return global_sum(float((da * quad.face_weights[lfaces]).sum()))


def label_vertices(mesh, name):
    """Coordinates of the vertices of the faces of label ``name`` on this rank."""
    dm = mesh.dm
    verts = set()
    for f in stratum(dm, name):
        closure = dm.getTransitiveClosure(f)[0]
        verts.update(closure[(closure >= mesh.vstart) & (closure < mesh.vend)].tolist())
    idx = np.array(sorted(verts), dtype=np.int64) - mesh.vstart
    return mesh.coordinates[idx].reshape(-1, 3)


def box_2x2x2():
    """Points and VTK-ordered hexahedra of the unit cube cut into 2 x 2 x 2 cells."""
    xs = np.linspace(0.0, 1.0, 3)
    vid = np.arange(27).reshape((3, 3, 3), order="F")  # vid[i, j, k]: x fastest
    points = np.array([[xs[i], xs[j], xs[k]] for k in range(3) for j in range(3)
                       for i in range(3)])
    hexes = np.array([[vid[i, j, k], vid[i + 1, j, k], vid[i + 1, j + 1, k],
                       vid[i, j + 1, k], vid[i, j, k + 1], vid[i + 1, j, k + 1],
                       vid[i + 1, j + 1, k + 1], vid[i, j + 1, k + 1]]
                      for k in range(2) for j in range(2) for i in range(2)])
    # The four quads of z = 0, with different vertex orders (the importer must not care).
    bottom = np.array([[vid[i, j, 0], vid[i, j + 1, 0], vid[i + 1, j + 1, 0], vid[i + 1, j, 0]]
                       for j in range(2) for i in range(2)])
    bottom[1] = bottom[1][::-1]
    bottom[2] = np.roll(bottom[2], 1)
    left = np.flatnonzero(points[hexes].mean(axis=1)[:, 0] < 0.5)
    return points, hexes, bottom, left


def box_msh(path, binary=False, extra_quads=None):
    """The 2x2x2 box as gmsh 2.2 with groups 'bottom' (quads), 'left' (cells with x < 0.5)
    and an unnamed volume group with tag 7 (the other cells)."""
    points, hexes, bottom, left = box_2x2x2()
    quads = bottom if extra_quads is None else np.vstack([bottom, extra_quads])
    vol_tag = np.full(len(hexes), 7)
    vol_tag[left] = 2
    mesh = meshio.Mesh(points, [("quad", quads), ("hexahedron", hexes)],
                       cell_data={"gmsh:physical": [np.full(len(quads), 1), vol_tag],
                                  "gmsh:geometrical": [np.full(len(quads), 1),
                                                       np.full(len(hexes), 1)]},
                       field_data={"bottom": np.array([1, 2]), "left": np.array([2, 3])})
    write_on_rank0(mesh, path, file_format="gmsh22", binary=binary)
    return path


def box_with_sets(path):
    """The 2x2x2 box with cell sets 'left' (cells) and 'bottom' (quads)."""
    points, hexes, bottom, left = box_2x2x2()
    empty = np.zeros(0, dtype=np.int64)
    mesh = meshio.Mesh(points, [("quad", bottom), ("hexahedron", hexes)],
                       cell_sets={"left": [empty, left],
                                  "bottom": [np.arange(len(bottom)), empty]})
    write_on_rank0(mesh, path)
    return path


def check_box_labels(mesh, cell_labels, face_labels):
    assert mesh.num_global_cells == 8
    assert mesh.num_global_vertices == 27
    for name, count in cell_labels.items():
        assert global_sum(len(mesh.label_cells(name))) == count, name
    for name, count in face_labels.items():
        cells, _ = mesh.boundary_faces(name)
        assert global_sum(len(cells)) == count, name
    # 'left' is the cells with x < 0.5; 'bottom' the faces at z = 0.
    cents = mesh.coordinates[mesh.cell_vertices[mesh.label_cells("left")]].mean(axis=1)
    assert np.all(cents[:, 0] < 0.5)
    fcent = face_centroids(mesh.dm, stratum(mesh.dm, "bottom"))
    assert np.allclose(fcent[:, 2], 0.0)
    # Every label exists on every rank, even where it has no points.
    for name in list(cell_labels) + list(face_labels):
        assert COMM.allreduce(int(mesh.dm.hasLabel(name)), op=MPI.MIN) == 1, name


# -- the ring -----------------------------------------------------------------------------
@pytest.mark.parallel
def test_ring_labels_cover_the_boundary_once(ring):
    dm = ring.dm
    assert ring.name == "ring"
    boundary = true_boundary_faces(dm)
    counts = {int(f): 0 for f in boundary}
    labelled = 0
    for name in RING_FACE_NAMES:
        faces = stratum(dm, name)
        assert global_sum(len(faces)) > 0, name
        labelled += len(faces)
        for f in faces:
            assert int(f) in counts, f"face {f} of '{name}' is not on the boundary"
            counts[int(f)] += 1
    assert all(n == 1 for n in counts.values()), "boundary faces in no or in two labels"
    assert global_sum(labelled) == global_sum(len(boundary))
    assert global_sum(len(ring.label_cells("ring"))) == ring.num_global_cells


@pytest.mark.parallel
@pytest.mark.parametrize("layout", RING_LAYOUTS)
def test_ring_cell_counts_scale_by_eight(layout):
    counts = []
    for size in (0.125, 0.0625):
        mesh = create_ring(size, layout=layout)
        n_r, n_theta, n_y = ring_divisions(size)
        assert mesh.num_global_cells == n_r * n_theta * n_y
        assert mesh.num_global_vertices == (n_r + 1) * n_theta * (n_y + 1)
        counts.append(mesh.num_global_cells)
    assert counts == [80, 640]
    assert 7 <= counts[1] / counts[0] <= 9


@pytest.mark.parallel
def test_ring_volume_converges():
    exact = math.pi * (R_OUT**2 - R_IN**2) * HEIGHT
    errors = [abs(total_volume(create_ring(size)) - exact) / exact
              for size in (0.125, 0.0625, 0.03125)]
    # Trilinear cells inscribe the circles: the error is second order in the cell size.
    assert errors[0] > errors[1] > errors[2]
    assert errors[1] / errors[2] > 3.0
    assert errors[2] < 2e-3


def _polar_offsets(size):
    """(layers of the perturbed ring's vertices, radial and angular offsets from the polar
    grid in units of its spacings, divisions) from the arrays of both layouts."""
    polar, polar_hexes, _ = ring_arrays(size, layout="polar")
    moved, hexes, _ = ring_arrays(size, layout="perturbed")
    assert np.array_equal(hexes, polar_hexes)  # the same cells, only the vertices move
    n_r, n_theta, n_y = ring_divisions(size)
    dr, dt = (R_OUT - R_IN) / n_r, 2 * math.pi / n_theta
    layers = moved.reshape(n_y + 1, n_theta, n_r + 1, 3)
    grid = polar.reshape(n_y + 1, n_theta, n_r + 1, 3)[0]
    x = layers[0]
    radial = (np.hypot(x[..., 0], x[..., 2]) - np.hypot(grid[..., 0], grid[..., 2])) / dr
    turn = np.arctan2(x[..., 2], x[..., 0]) - np.arctan2(grid[..., 2], grid[..., 0])
    around = (turn + math.pi) % (2 * math.pi) - math.pi
    return layers, radial, around / dt, (n_r, n_theta, n_y)


@pytest.mark.parametrize("size", [0.125, 0.0625, 0.03125])
def test_perturbed_ring_moves_every_vertex_within_its_bounds(size):
    """The perturbed layout: every vertex of the cross-section off its polar-grid place by
    at most PERTURBATION of the spacing (radially and around), the boundary vertices on
    their circles, the same offsets in every layer (prisms along y), and cells that keep
    a convex margin whatever the offsets."""
    layers, radial, around, (n_r, n_theta, n_y) = _polar_offsets(size)
    tol = 1e-9
    assert np.abs(radial).max() <= PERTURBATION + tol
    assert np.abs(around).max() <= PERTURBATION + tol
    assert np.abs(radial[:, [0, -1]]).max() < 1e-12  # on the inner and outer circles
    assert (np.abs(radial[:, 1:-1]) > 0).all() and (np.abs(around) > 0).all()
    # Uniform offsets use their whole range: no layout hidden behind a tiny amplitude.
    assert np.abs(around).max() > 0.5 * PERTURBATION
    assert np.abs(radial).max() > 0.5 * PERTURBATION
    assert np.abs(layers[..., [0, 2]] - layers[:1, ..., [0, 2]]).max() == 0.0
    assert np.allclose(layers[..., 1], np.linspace(0.0, HEIGHT, n_y + 1)[:, None, None])
    points, hexes, _ = ring_arrays(size, layout="perturbed")
    scaled, _ = cell_quality(points, hexes)
    # A corner's three vertices at the worst ends of their offset ranges still make a convex
    # corner: its scaled Jacobian (the sine of the corner angle, the cells being prisms) is
    # above 0.1 at these sizes for PERTURBATION 0.2.
    assert scaled.min() > 0.1, scaled.min()
    # The polar grid's cells are trapezoids: every corner angle is 90 degrees +- dt / 2.
    polar, polar_hexes, _ = ring_arrays(size, layout="polar")
    scaled, _ = cell_quality(polar, polar_hexes)
    assert np.abs(scaled - math.cos(math.pi / n_theta)).max() < 1e-12


def _identity_on(comm, layout, size=0.125):
    return mesh_identity(create_ring(size, comm=comm, layout=layout))


@pytest.mark.parallel
@pytest.mark.parametrize("layout", RING_LAYOUTS)
def test_ring_checksum_is_the_same_on_any_number_of_ranks(layout):
    """The ring is built on rank 0 from arrays and then distributed: the distributed mesh
    (COMM_WORLD, 2 ranks under mpirun -n 2) and the serial one (COMM_SELF) are the same."""
    world = _identity_on(PETSc.COMM_WORLD, layout)
    alone = _identity_on(PETSc.COMM_SELF, layout)
    assert world == alone
    assert world["generator"] == ring_generator(layout) == f"plexem.mesh.ring {layout} 1"
    assert COMM.allgather(world["checksum"]) == [alone["checksum"]] * COMM.size


@pytest.mark.parallel
@pytest.mark.parametrize("layout", RING_LAYOUTS)
def test_ring_checksum_from_two_constructions(shared_dir, layout):
    """The same vertices from the arrays (ring_arrays), from the distributed mesh and from
    the gmsh file it writes, read back through the importer."""
    path = os.path.join(shared_dir, f"ring_{layout}.msh")
    mesh = create_ring(0.0625, layout=layout, msh_path=path)
    points, _, _ = ring_arrays(0.0625, layout=layout)
    again = read_mesh(path)
    assert mesh_identity(mesh)["checksum"] == coordinate_checksum(points)
    assert mesh_identity(again)["checksum"] == coordinate_checksum(points)
    assert again.num_global_cells == mesh.num_global_cells


# The checksums of the rings of size 0.125 (80 cells) of construction version 1
# (RING_CONSTRUCTION_VERSION): any change of the vertices fails here.  Such a change is a
# new construction: bump the version and put the new checksums here.
CHECKSUMS_VERSION_1 = {
    "polar": "56aab8c88622b7480ca17ee90ac50e102da12f03cb3d3c8887d3cee5ab140bc3",
    "perturbed": "285a93779adea6e0adf9785a091f5c0b36b551208c992973e49d881253e9a886",
}


def test_ring_checksum_of_construction_version_1():
    assert RING_CONSTRUCTION_VERSION == 1, "a new construction: update CHECKSUMS_VERSION_1"
    actual = {layout: _identity_on(PETSc.COMM_SELF, layout)["checksum"]
              for layout in RING_LAYOUTS}
    assert actual == CHECKSUMS_VERSION_1, f"expected {CHECKSUMS_VERSION_1}, got {actual}"


def test_unknown_ring_layout_is_refused():
    with pytest.raises(MeshError, match="layout must be one of polar, perturbed; got "
                                        "'transfinite'"):
        create_ring(0.125, layout="transfinite")


@pytest.mark.parallel
def test_ring_face_areas(ring):
    expected = {"inner": 2 * math.pi * R_IN * HEIGHT, "outer": 2 * math.pi * R_OUT * HEIGHT,
                "bottom": math.pi * (R_OUT**2 - R_IN**2),
                "top": math.pi * (R_OUT**2 - R_IN**2)}
    for name, area in expected.items():
        assert face_area(ring, name) == pytest.approx(area, rel=1e-2), name


@pytest.mark.parallel
def test_ring_face_vertices_lie_on_their_surfaces(ring):
    for name, radius in (("inner", R_IN), ("outer", R_OUT)):
        x = label_vertices(ring, name)
        assert global_sum(len(x)) > 0
        r = np.hypot(x[:, 0], x[:, 2])
        assert np.all(np.abs(r - radius) < 1e-12), name
    for name, y in (("bottom", 0.0), ("top", HEIGHT)):
        x = label_vertices(ring, name)
        assert np.all(np.abs(x[:, 1] - y) < 1e-12), name
    lo, hi = ring.bounding_box()
    assert lo[1] == 0.0 and hi[1] == HEIGHT
    # The outer vertex nearest each axis direction is at most PERTURBATION of a cell's
    # angle away from it (none on the polar grid).
    reach = R_OUT * math.cos(PERTURBATION * 2 * math.pi / ring_divisions(0.0625)[1])
    for extent in (-lo[0], -lo[2], hi[0], hi[2]):
        assert reach - 1e-12 <= extent <= R_OUT + 1e-12


@pytest.mark.parallel
def test_ring_msh_file_kept_and_rewritten_by_gmsh(shared_dir):
    path = os.path.join(shared_dir, "ring.msh")
    mesh = create_ring(0.125, msh_path=path)
    assert os.path.exists(path)
    # gmsh rewrites the ring as binary msh 4.1 and as ASCII msh 2.2.
    variants = {"ring_msh4_binary": (4.1, 1), "ring_msh2": (2.2, 0)}
    if COMM.rank == 0:
        import gmsh

        gmsh.initialize(readConfigFiles=False, interruptible=False)
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.open(path)
            for stem, (version, binary) in variants.items():
                gmsh.option.setNumber("Mesh.MshFileVersion", version)
                gmsh.option.setNumber("Mesh.Binary", binary)
                gmsh.write(os.path.join(shared_dir, stem + ".msh"))
        finally:
            gmsh.finalize()
    COMM.Barrier()
    checksum = mesh_identity(mesh)["checksum"]
    for stem in variants:
        again = read_mesh(os.path.join(shared_dir, stem + ".msh"))
        assert again.name == stem
        assert again.num_global_cells == mesh.num_global_cells == 80
        assert again._global_label_size("ring") == 80
        for name in RING_FACE_NAMES:
            assert again._global_label_size(name) == mesh._global_label_size(name) == 40
        assert mesh_identity(again)["checksum"] == checksum


# -- import round trips -------------------------------------------------------------------
@pytest.mark.parallel
@pytest.mark.parametrize("binary", [False, True])
def test_msh_round_trip(shared_dir, binary):
    path = box_msh(os.path.join(shared_dir, f"box_{int(binary)}.msh"), binary=binary)
    mesh = read_mesh(path, name="box")
    assert mesh.name == "box"
    check_box_labels(mesh, {"left": 4, "region_7": 4}, {"bottom": 4})


@pytest.mark.parallel
@pytest.mark.parametrize("ext", ["vtu", "inp"])
def test_cell_sets_round_trip(shared_dir, ext):
    mesh = read_mesh(box_with_sets(os.path.join(shared_dir, f"sets.{ext}")))
    assert mesh.name == "sets"
    check_box_labels(mesh, {"left": 4}, {"bottom": 4})


def test_gmsh2_repeated_elements_are_merged(shared_dir):
    # gmsh 2 lists an element once per physical group it belongs to.
    points, hexes, _, left = box_2x2x2()
    hexes2 = np.vstack([hexes, hexes[left]])
    tags = np.concatenate([np.full(len(hexes), 1), np.full(len(left), 2)])
    mesh = meshio.Mesh(points, [("hexahedron", hexes2)],
                       cell_data={"gmsh:physical": [tags], "gmsh:geometrical": [tags]},
                       field_data={"all": np.array([1, 3]), "left": np.array([2, 3])})
    path = os.path.join(shared_dir, "repeated.msh")
    write_on_rank0(mesh, path, file_format="gmsh22", binary=False)
    mesh = read_mesh(path)
    assert mesh.num_global_cells == 8
    assert global_sum(len(mesh.label_cells("all"))) == 8
    assert global_sum(len(mesh.label_cells("left"))) == 4


# -- errors -------------------------------------------------------------------------------
@pytest.mark.parallel
def test_missing_file(shared_dir):
    path = os.path.join(shared_dir, "no_such_mesh.msh")
    with pytest.raises(MeshError, match="does not exist") as info:
        read_mesh(path)
    assert path in str(info.value)


@pytest.mark.parallel
def test_unreadable_file(shared_dir):
    path = os.path.join(shared_dir, "garbage.msh")
    if COMM.rank == 0:
        with open(path, "w") as f:
            f.write("this is not a mesh\n")
    COMM.Barrier()
    with pytest.raises(MeshError, match="meshio cannot read") as info:
        read_mesh(path)
    assert path in str(info.value)


@pytest.mark.parallel
def test_tetrahedral_mesh_is_refused(shared_dir):
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], dtype=float)
    tets = np.array([[0, 1, 2, 3], [1, 2, 3, 4]])
    path = os.path.join(shared_dir, "tets.vtu")
    write_on_rank0(meshio.Mesh(points, [("tetra", tets)]), path)
    with pytest.raises(MeshError) as info:
        read_mesh(path)
    msg = str(info.value)
    assert path in msg and "no hexahedra" in msg and "2 tetra" in msg
    assert "all-hexahedral" in msg


@pytest.mark.parallel
def test_mixed_hex_wedge_mesh_is_refused(shared_dir):
    points, hexes, _, _ = box_2x2x2()
    wedges = np.array([[0, 1, 3, 9, 10, 12]])
    path = os.path.join(shared_dir, "mixed.vtu")
    write_on_rank0(meshio.Mesh(points, [("hexahedron", hexes), ("wedge", wedges)]), path)
    with pytest.raises(MeshError) as info:
        read_mesh(path)
    msg = str(info.value)
    assert "1 wedge" in msg and "8 hexahedra" in msg and "all-hexahedral" in msg


@pytest.mark.parallel
def test_inverted_cell_is_refused(shared_dir):
    points, hexes, _, _ = box_2x2x2()
    hexes[5] = hexes[5][[4, 5, 6, 7, 0, 1, 2, 3]]  # top and bottom swapped: det J < 0
    path = os.path.join(shared_dir, "inverted.vtu")
    write_on_rank0(meshio.Mesh(points, [("hexahedron", hexes)]), path)
    with pytest.raises(MeshError) as info:
        read_mesh(path)
    msg = str(info.value)
    vertices = "; ".join("(" + ", ".join(f"{x:.6g}" for x in points[v]) + ")"
                         for v in hexes[5])
    assert "inverted" in msg and "1 cell(s)" in msg and "first: cell" in msg
    assert vertices in msg


@pytest.mark.parallel
def test_quads_that_are_not_faces_are_refused(shared_dir):
    # A quad across the cube's diagonal plane: its four vertices are no face of a cell.
    diagonal = np.array([[0, 4, 13, 9]])
    path = box_msh(os.path.join(shared_dir, "bad_quads.msh"), extra_quads=diagonal)
    with pytest.raises(MeshError) as info:
        read_mesh(path)
    msg = str(info.value)
    assert "'bottom'" in msg and "1 of the 5 quadrilaterals" in msg
    assert "not faces" in msg and "(0, 0, 0)" in msg
