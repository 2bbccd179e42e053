"""Mesh import (plexem.mesh.importer) and the gmsh ring (plexem.mesh.ring).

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
from plexem.mesh.core import MeshError, stratum
from plexem.mesh.importer import read_mesh
from plexem.mesh.quality import quality_report
from plexem.mesh.ring import RING_FACE_NAMES, RING_LAYOUTS, create_ring, ring_divisions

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
def test_ring_cell_counts_scale_by_eight():
    counts = []
    for size in (0.125, 0.0625):
        mesh = create_ring(size)
        n_r, n_theta, n_y = ring_divisions(size)
        assert mesh.num_global_cells == n_r * n_theta * n_y
        counts.append(mesh.num_global_cells)
    assert counts == [80, 640]
    assert 7 <= counts[1] / counts[0] <= 9


@pytest.mark.parallel
def test_ring_volume_converges():
    exact = math.pi * (R_OUT**2 - R_IN**2) * HEIGHT
    errors = [abs(total_volume(create_ring(size)) - exact) / exact
              for size in (0.125, 0.0625, 0.03125)]
    # Trilinear cells inscribe the circles: the error is second order in the cell size.
    # (Not for the unstructured layout: with the same edge length h on both circles, the
    # area an inscribed polygon loses, about pi h^2 / 6, is the same for the outer circle
    # and the inner hole, so the volume errors cancel; its face areas are checked instead.)
    assert errors[0] > errors[1] > errors[2]
    assert errors[1] / errors[2] > 3.0
    assert errors[2] < 2e-3


def _valences(mesh):
    """Global counts of the cells around each vertex of the bottom face y = 0 (a polar grid
    has 4 at every vertex off the curved edges)."""
    x = mesh.coordinates
    bottom = np.abs(x[mesh.cell_vertices][:, :, 1]) < 1e-12
    ids = mesh.cell_vertices[bottom]
    r = np.hypot(x[ids, 0], x[ids, 2])
    interior = (r > R_IN + 1e-9) & (r < R_OUT - 1e-9)
    key = np.round(x[ids[interior]][:, [0, 2]], 9)
    _, counts = np.unique(key, axis=0, return_counts=True)
    return counts


def test_unstructured_ring_is_unstructured_and_keeps_its_quality():
    """The paper's "unstructured hexahedral meshes" (section 4.1): every size an independent
    gmsh mesh of hexahedra whose cross-section has irregular vertex valences, about 6-8
    times more cells per halving, and no quality lost with refinement (measured smallest
    scaled Jacobian 0.76, 0.72, 0.71)."""
    counts, worst = [], []
    for size in (0.125, 0.0625, 0.03125):
        mesh = create_ring(size, layout="unstructured")
        q = quality_report(mesh)
        counts.append(mesh.num_global_cells)
        worst.append(q["scaled_jacobian_min"])
        valence = _valences(mesh)
        assert set(valence) - {4}, f"size {size}: every interior vertex has valence 4"
        assert valence.min() >= 3, (size, np.unique(valence))
    assert min(worst) > 0.6, worst
    ratios = np.array(counts[1:]) / counts[:-1]
    assert np.all((ratios > 5.5) & (ratios < 9)), counts
    # The transfinite layout is the polar grid: valence 4 everywhere inside.
    assert set(_valences(create_ring(0.0625))) == {4}


def test_unknown_ring_layout_is_refused():
    with pytest.raises(MeshError, match="layout must be one of transfinite, unstructured"):
        create_ring(0.125, layout="polar")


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
        assert np.all(np.abs(r - radius) < 1e-10), name
    for name, y in (("bottom", 0.0), ("top", HEIGHT)):
        x = label_vertices(ring, name)
        assert np.all(np.abs(x[:, 1] - y) < 1e-12), name
    lo, hi = ring.bounding_box()
    assert np.allclose(lo, [-R_OUT, 0.0, -R_OUT]) and np.allclose(hi, [R_OUT, HEIGHT, R_OUT])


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
    for stem in variants:
        again = read_mesh(os.path.join(shared_dir, stem + ".msh"))
        assert again.name == stem
        assert again.num_global_cells == mesh.num_global_cells == 80
        assert again._global_label_size("ring") == 80
        for name in RING_FACE_NAMES:
            assert again._global_label_size(name) == mesh._global_label_size(name) == 40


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
