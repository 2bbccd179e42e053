"""The compiled set-up path (plexem.petsc.plex, plexem.mesh._interpolate) against the
straightforward per-point petsc4py loops it replaced, written out here as references.

Everything must agree exactly: the interpolated DMPlex with PETSc's own DMPlexInterpolate,
the Mesh arrays (cell_vertices, coordinates, global numbers, boundary faces) and the
FunctionSpace arrays (section, cell_dofs, Dirichlet dofs), on a small box and on the gmsh
ring, serially and on 2 ranks.
"""

import numpy as np
import pytest
from helpers import petsc_options
from mpi4py import MPI
from petsc4py import PETSc

from plexem.fem.reference import HEX_FACES, PETSC_TO_VTK_HEX
from plexem.fem.space import DirichletBC, Field, FunctionSpace
from plexem.mesh import build
from plexem.mesh.build import create_box, dm_from_cells, face_centroids, label_points
from plexem.mesh.core import BOX_FACE_NAMES, Mesh, MeshError
from plexem.mesh.importer import _read_file
from plexem.mesh.options import mesh_from_options
from plexem.mesh.ring import RING_FACE_NAMES, create_ring
from plexem.options import unused_options
from plexem.petsc import plex
from plexem.petsc.plex import stratum

pytestmark = pytest.mark.parallel

COMM = MPI.COMM_WORLD


# -- fixtures ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def box():
    return create_box((3, 4, 2), lower=(0.0, -1.0, 0.5), upper=(1.5, 1.0, 1.0))


@pytest.fixture(scope="module")
def ring_file(tmp_path_factory):
    """The gmsh ring's .msh file (written on rank 0, in a directory every rank sees)."""
    path = str(tmp_path_factory.mktemp("ring") / "ring.msh") if COMM.rank == 0 else None
    path = COMM.bcast(path, root=0)
    mesh = create_ring(0.125, msh_path=path if COMM.rank == 0 else None)
    return path, mesh


@pytest.fixture(scope="module")
def ring(ring_file):
    return ring_file[1]


def structured_cells(n):
    """VTK hexahedra and vertex coordinates of an n x n x n unit box, as create_box has them."""
    vid = np.arange((n + 1) ** 3).reshape((n + 1,) * 3, order="F")
    i, j, k = (a.ravel(order="F") for a in np.meshgrid(*[np.arange(n)] * 3, indexing="ij"))
    cells = np.column_stack([vid[i, j, k], vid[i + 1, j, k], vid[i + 1, j + 1, k],
                             vid[i, j + 1, k], vid[i, j, k + 1], vid[i + 1, j, k + 1],
                             vid[i + 1, j + 1, k + 1], vid[i, j + 1, k + 1]])
    xs = np.linspace(0.0, 1.0, n + 1)
    grid = np.meshgrid(xs, xs, xs, indexing="ij")
    return cells, np.column_stack([g.ravel(order="F") for g in grid])


def scrambled_cells(n, mirror, seed=1):
    """A box with cells and vertices in random order and each hexahedron's vertex list
    rotated (and, if ``mirror``, reflected: inverted cells, negative orientations)."""
    cells, coords = structured_cells(n)
    rng = np.random.default_rng(seed)
    cells = cells[rng.permutation(len(cells))]
    perm = rng.permutation(len(coords))
    cells, coords = np.argsort(perm)[cells], coords[perm]
    for c in range(len(cells)):
        shift = rng.integers(4)  # a rotation about the cell's vertical axis
        bottom, top = np.roll(cells[c, :4], shift), np.roll(cells[c, 4:], shift)
        if mirror and rng.integers(2):
            bottom, top = bottom[::-1], top[::-1]
        if rng.integers(2):  # upside down
            bottom, top = top[::-1], bottom[::-1]
        cells[c] = np.concatenate([bottom, top])
    return cells, coords


# -- reference computations: the per-point loops ------------------------------------------------
def dag_description(dm):
    """Everything of a DMPlex the solver can see: chart, cones, orientations, supports,
    cell types, depths, coordinates and label names."""
    p0, p1 = dm.getChart()
    pts = range(p0, p1)
    return {
        "chart": (p0, p1),
        "cones": [dm.getCone(p).tolist() for p in pts],
        "orientations": [dm.getConeOrientation(p).tolist() for p in pts],
        "supports": [dm.getSupport(p).tolist() for p in pts],
        "celltypes": [dm.getCellType(p) for p in pts],
        "depths": [dm.getLabelValue("depth", p) for p in pts],
        "coordinates": dm.getCoordinatesLocal().getArray(readonly=True).tolist(),
        "labels": [dm.getLabelName(i) for i in range(dm.getNumLabels())],
        "celltype_strata": label_strata(dm, "celltype"),
        "depth_strata": label_strata(dm, "depth"),
    }


def label_strata(dm, name):
    """[(value, points)] of label ``name``, strata in the label's order."""
    label = dm.getLabel(name)
    out = []
    for v in label.getValueIS().getIndices().tolist():
        size = label.getStratumSize(v)
        out.append((v, label.getStratumIS(v).getIndices().tolist() if size else []))
    return out


def ref_cell_vertices(dm):
    cstart, cend = dm.getHeightStratum(0)
    vstart, vend = dm.getDepthStratum(0)
    out = np.empty((cend - cstart, 8), dtype=np.int32)
    for c in range(cstart, cend):
        closure = dm.getTransitiveClosure(c)[0]
        verts = closure[(closure >= vstart) & (closure < vend)]
        assert verts.size == 8
        out[c - cstart] = verts[PETSC_TO_VTK_HEX] - vstart
    return out


def ref_coordinates(dm):
    vstart, vend = dm.getDepthStratum(0)
    csec = dm.getCoordinateSection()
    carr = dm.getCoordinatesLocal().getArray(readonly=True)
    return np.array([carr[csec.getOffset(v):csec.getOffset(v) + 3] for v in range(vstart, vend)])


def ref_numbering(dm, start, end):
    sec = PETSc.Section().create(comm=dm.comm)
    sec.setChart(*dm.getChart())
    for p in range(start, end):
        sec.setDof(p, 1)
    sec.setUp()
    gsec = sec.createGlobalSection(dm.getPointSF())
    offs = np.array([gsec.getOffset(p) for p in range(start, end)], dtype=np.int64)
    return np.where(offs >= 0, offs, -(offs + 1)), offs >= 0


def ref_boundary_mask(mesh):
    dm = mesh.dm
    fstart, fend = dm.getHeightStratum(1)
    sizes = np.array([dm.getSupportSize(f) for f in range(fstart, fend)], dtype=float)
    if COMM.size > 1:
        sec = PETSc.Section().create(comm=dm.comm)
        sec.setChart(*dm.getChart())
        for f in range(fstart, fend):
            sec.setDof(f, 1)
        sec.setUp()
        fdm = dm.clone()
        fdm.setSection(sec)
        loc = fdm.createLocalVec()
        offs = np.array([sec.getOffset(f) for f in range(fstart, fend)], dtype=np.int64)
        loc.getArray()[offs] = sizes
        glob = fdm.createGlobalVec()
        glob.zeroEntries()
        fdm.localToGlobal(loc, glob, addv=PETSc.InsertMode.ADD_VALUES)
        fdm.globalToLocal(glob, loc, addv=PETSc.InsertMode.INSERT_VALUES)
        sizes = loc.getArray(readonly=True)[offs].copy()
    return sizes == 1


def ref_boundary_faces(mesh, name):
    dm = mesh.dm
    fstart, fend = dm.getHeightStratum(1)
    boundary = ref_boundary_mask(mesh)
    cells, lfaces = [], []
    for f in stratum(dm, name):
        if not fstart <= f < fend or not boundary[f - fstart]:
            continue
        c = dm.getSupport(f)[0] - mesh.cstart
        fverts = {v - mesh.vstart for v in dm.getTransitiveClosure(f)[0]
                  if mesh.vstart <= v < mesh.vend}
        ks = [k for k in range(6) if set(mesh.cell_vertices[c][HEX_FACES[k]].tolist()) == fverts]
        cells.append(c)
        lfaces.append(ks[0])
    return np.array(cells, dtype=np.int32), np.array(lfaces, dtype=np.int32)


def ref_face_centroids(dm, faces):
    vstart, vend = dm.getDepthStratum(0)
    csec = dm.getCoordinateSection()
    carr = dm.getCoordinatesLocal().getArray(readonly=True)
    out = np.empty((len(faces), 3))
    for k, f in enumerate(faces):
        cl = dm.getTransitiveClosure(f)[0]
        vs = cl[(cl >= vstart) & (cl < vend)]
        out[k] = np.mean([carr[csec.getOffset(v):csec.getOffset(v) + 3] for v in vs], axis=0)
    return out


def ref_space(space):
    """Section, cell_dofs and Dirichlet dofs of ``space`` rebuilt point by point."""
    mesh = space.mesh
    dm = space.mesh.dm
    sec = PETSc.Section().create(comm=dm.comm)
    sec.setNumFields(len(space.fields))
    for i, f in enumerate(space.fields):
        sec.setFieldName(i, f.name)
        sec.setFieldComponents(i, f.ncomp)
    sec.setChart(*dm.getChart())
    for i, f in enumerate(space.fields):
        start, end = ((mesh.vstart, mesh.vend) if f.family == "Q1"
                      else (mesh.cstart, mesh.cend))
        for p in range(start, end):
            sec.addDof(p, f.ncomp)
            sec.setFieldDof(p, i, f.ncomp)
    constrained, lists = {}, []
    for bc in space.bcs:
        fi = space.field_index(bc.field)
        f = space.fields[fi]
        comps = list(range(f.ncomp)) if bc.components is None else list(bc.components)
        verts = set()
        for p in stratum(dm, bc.label):
            cl = dm.getTransitiveClosure(int(p))[0]
            verts.update(int(v) for v in cl if mesh.vstart <= v < mesh.vend)
        verts = sorted(verts)
        lists.append((fi, comps, verts))
        for v in verts:
            d = constrained.setdefault(v, {})
            d[fi] = sorted(set(d.get(fi, [])) | set(comps))
    for p, d in constrained.items():
        for fi, comps in d.items():
            sec.addConstraintDof(p, len(comps))
            sec.setFieldConstraintDof(p, fi, len(comps))
    sec.setUp()
    for p, d in constrained.items():
        idx = []
        for fi, comps in d.items():
            sec.setFieldConstraintIndices(p, fi, comps)
            idx.extend(sec.getFieldOffset(p, fi) - sec.getOffset(p) + c for c in comps)
        sec.setConstraintIndices(p, sorted(idx))
    cols = []
    for i, f in enumerate(space.fields):
        if f.family == "Q1":
            voff = np.array([sec.getFieldOffset(v, i) for v in range(mesh.vstart, mesh.vend)])
            node = voff[mesh.cell_vertices]
            cols.append((node[:, :, None] + np.arange(f.ncomp)).reshape(mesh.num_cells, -1))
        else:
            coff = np.array([sec.getFieldOffset(c, i) for c in range(mesh.cstart, mesh.cend)])
            cols.append(coff[:, None] + np.arange(f.ncomp))
    idx, xyz, comp, which = [], [], [], []
    for k, (fi, comps, verts) in enumerate(lists):
        for p in verts:
            for c in comps:
                idx.append(sec.getFieldOffset(p, fi) + c)
                xyz.append(mesh.coordinates[p - mesh.vstart])
                comp.append(c)
                which.append(k)
    return {"section": sec, "cell_dofs": np.hstack(cols), "bc_dofs": np.array(idx),
            "bc_coords": np.array(xyz, dtype=float).reshape(-1, 3), "bc_comp": np.array(comp),
            "bc_which": np.array(which)}


def section_description(sec, nfields):
    """Per point: dof, offset, constraints and the same per field."""
    out = []
    for p in range(*sec.getChart()):
        row = [sec.getDof(p), sec.getOffset(p), sec.getConstraintDof(p)]
        if sec.getConstraintDof(p):
            row.append(sec.getConstraintIndices(p).tolist())
        for f in range(nfields):
            row += [sec.getFieldDof(p, f), sec.getFieldOffset(p, f),
                    sec.getFieldConstraintDof(p, f)]
            if sec.getFieldConstraintDof(p, f):
                row.append(sec.getFieldConstraintIndices(p, f).tolist())
        out.append(row)
    return out


def global_offsets(gsec):
    return [gsec.getOffset(p) for p in range(*gsec.getChart())]


# -- the interpolated DMPlex ----------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["box", "scrambled", "mirrored", "ring"])
def test_dm_from_cells_is_petsc_interpolation(kind, ring_file):
    """Same DAG as DMPlexCreateFromCellListPetsc(interpolate=True), point by point."""
    if kind == "ring":
        hexes = coords = None
        if COMM.rank == 0:
            hexes, coords = _read_file(ring_file[0])[:2]
        hexes, coords = COMM.bcast((hexes, coords), root=0)
    elif kind == "box":
        hexes, coords = structured_cells(3)
    else:
        hexes, coords = scrambled_cells(3, mirror=kind == "mirrored")
    fast = dm_from_cells(hexes, coords, PETSc.COMM_SELF)
    cells = np.ascontiguousarray(hexes[:, PETSC_TO_VTK_HEX], dtype=PETSc.IntType)
    ref = PETSc.DMPlex().createFromCellList(3, cells, coords, interpolate=True,
                                            comm=PETSc.COMM_SELF)
    a, b = dag_description(fast), dag_description(ref)
    for key in a:
        assert a[key] == b[key], key


@pytest.mark.parametrize("mirror", [False, True])
def test_cell_vertices_of_scrambled_cells(mirror):
    """Cells with every face and edge orientation: the vertex order from the cones is the
    closure's."""
    hexes, coords = scrambled_cells(3, mirror=mirror, seed=2)
    dm = dm_from_cells(hexes, coords, PETSc.COMM_SELF)
    cstart, cend = dm.getHeightStratum(0)
    vstart, vend = dm.getDepthStratum(0)
    fast = plex.hex_closure_vertices(dm)
    closure, counts = plex.closure_in_range(dm, np.arange(cstart, cend), vstart, vend, 8)
    assert (counts == 8).all()
    np.testing.assert_array_equal(fast, closure)
    faces = np.concatenate([dm.getConeOrientation(c) for c in range(cstart, cend)])
    edges = np.concatenate([dm.getConeOrientation(f) for f in range(*dm.getHeightStratum(1))])
    # Orientations -4..0 (faces seen reversed by the second cell) or, with inverted
    # neighbours, all of -4..3; edges 0 and -1.
    assert len(np.unique(faces)) == (8 if mirror else 5) and len(np.unique(edges)) == 2
    mesh = Mesh(dm, check=False)
    np.testing.assert_array_equal(mesh.cell_vertices, ref_cell_vertices(dm))
    np.testing.assert_array_equal(mesh.cell_vertices, hexes[np.argsort(
        [int(np.flatnonzero((hexes == h).all(axis=1))[0]) for h in hexes])])


def test_the_partitioner_is_a_parameter_of_the_builders():
    """The builders take the partitioner as an argument; the experiments read it from
    -petscpartitioner_type (mesh_from_options, on every rank: a serial run uses the option
    too), and a given option still decides, as for every PETSc object."""
    by_argument = create_box((4, 3, 3), partitioner="simple")
    with petsc_options(petscpartitioner_type="simple"):
        by_option = create_box((4, 3, 3))
    with petsc_options(petscpartitioner_type="simple", mesh_box_faces="4,3,3"):
        from_options = mesh_from_options()
        assert "petscpartitioner_type" not in unused_options()
    for mesh in (by_option, from_options):
        for attr in ("cell_vertices", "coordinates", "vertex_global", "cell_global"):
            np.testing.assert_array_equal(getattr(by_argument, attr), getattr(mesh, attr))


def test_dm_from_cells_on_rank0_distributes_like_petsc(monkeypatch):
    """A box built with PETSc's interpolation gives the same distributed Mesh.

    (With the 'simple' partitioner: PT-Scotch may split the same mesh differently from one
    call to the next.)
    """
    with petsc_options(petscpartitioner_type="simple"):
        fast = create_box((4, 3, 3))

    def petsc_dm_from_cells(vtk_cells, coords, comm):
        cells = np.ascontiguousarray(np.asarray(vtk_cells)[:, PETSC_TO_VTK_HEX],
                                     dtype=PETSc.IntType)
        return PETSc.DMPlex().createFromCellList(3, cells, coords, interpolate=True, comm=comm)

    monkeypatch.setattr(build, "dm_from_cells", petsc_dm_from_cells)
    with petsc_options(petscpartitioner_type="simple"):
        ref = create_box((4, 3, 3))
    assert dag_description(fast.dm) == dag_description(ref.dm)
    for attr in ("cell_vertices", "coordinates", "vertex_global", "vertex_owned",
                 "cell_global"):
        np.testing.assert_array_equal(getattr(fast, attr), getattr(ref, attr))
    for name in BOX_FACE_NAMES:
        np.testing.assert_array_equal(stratum(fast.dm, name), stratum(ref.dm, name))


def test_dm_from_cells_bad_input_raises_petsc_errors():
    """Input outside the fast path goes to PETSc, which raises its own error."""
    cells, coords = structured_cells(1)
    with pytest.raises(PETSc.Error):
        dm_from_cells(cells, coords[:-1], PETSc.COMM_SELF)  # vertex 7 has no coordinates
    # Two cells on the same eight vertices, the second with a top face no rotation or
    # reflection of the first's matches: DMPlexInterpolate finds no orientation.
    twisted = cells[0][[0, 1, 2, 3, 4, 6, 5, 7]]
    with pytest.raises(PETSc.Error):
        dm_from_cells(np.vstack([cells, twisted]), coords, PETSc.COMM_SELF)


# -- Mesh arrays ------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["box", "ring"])
def test_mesh_arrays_match_point_loops(which, box, ring):
    mesh = box if which == "box" else ring
    dm = mesh.dm
    np.testing.assert_array_equal(mesh.cell_vertices, ref_cell_vertices(dm))
    assert mesh.cell_vertices.dtype == np.int32
    np.testing.assert_array_equal(mesh.coordinates, ref_coordinates(dm).reshape(-1, 3))
    number, owned = ref_numbering(dm, mesh.vstart, mesh.vend)
    np.testing.assert_array_equal(mesh.vertex_global, number)
    np.testing.assert_array_equal(mesh.vertex_owned, owned)
    assert mesh.num_global_vertices == COMM.allreduce(int(owned.sum()))
    number, owned = ref_numbering(dm, mesh.cstart, mesh.cend)
    np.testing.assert_array_equal(mesh.cell_global, number)
    assert mesh.num_global_cells == COMM.allreduce(int(owned.sum()))
    np.testing.assert_array_equal(mesh._boundary_face_mask(), ref_boundary_mask(mesh))
    names = BOX_FACE_NAMES if which == "box" else RING_FACE_NAMES
    total = 0
    for name in names:
        cells, lfaces = mesh.boundary_faces(name)
        rcells, rlfaces = ref_boundary_faces(mesh, name)
        np.testing.assert_array_equal(cells, rcells)
        np.testing.assert_array_equal(lfaces, rlfaces)
        assert cells.dtype == lfaces.dtype == np.int32
        faces = stratum(dm, name)
        np.testing.assert_array_equal(face_centroids(dm, faces), ref_face_centroids(dm, faces))
        total += COMM.allreduce(len(cells))
    assert total > 0


def test_box_labels_are_the_planes():
    """The six box labels hold exactly the boundary faces on their planes."""
    mesh = create_box((2, 3, 4), lower=(0.0, 0.0, 0.0), upper=(2.0, 3.0, 4.0))
    lo, hi = np.zeros(3), np.array([2.0, 3.0, 4.0])
    counts = {"xmin": 12, "xmax": 12, "ymin": 8, "ymax": 8, "zmin": 6, "zmax": 6}
    for k, name in enumerate(BOX_FACE_NAMES):
        faces = stratum(mesh.dm, name)
        axis, side = divmod(k, 2)
        cent = face_centroids(mesh.dm, faces)
        assert np.allclose(cent[:, axis], hi[axis] if side else lo[axis])
        assert COMM.allreduce(len(faces)) == counts[name]


def test_label_points_is_set_value_loop():
    cells, coords = structured_cells(2)
    a = dm_from_cells(cells, coords, PETSc.COMM_SELF)
    b = dm_from_cells(cells, coords, PETSc.COMM_SELF)
    pts = np.array([30, 5, 30, 41, 7])
    label_points(a, "part", pts)
    label_points(a, "empty", [])
    b.createLabel("part")
    b.createLabel("empty")
    for p in pts:
        b.getLabel("part").setValue(int(p), 1)
    for dm in (a, b):
        assert dm.getLabel("empty").getNumValues() == 0
    np.testing.assert_array_equal(stratum(a, "part"), stratum(b, "part"))
    assert a.getLabel("part").getValueIS().getIndices().tolist() == [1]


def test_non_hexahedra_rejected_with_the_same_message():
    tet = np.array([[0, 1, 2, 3]], dtype=PETSc.IntType)
    coords = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    dm = PETSc.DMPlex().createFromCellList(3, tet, coords, interpolate=True,
                                           comm=PETSc.COMM_SELF)
    with pytest.raises(MeshError, match=r"^cell 0 has 4 vertices; plexem needs hexahedra"):
        Mesh(dm, check=False)


# -- FunctionSpace arrays -------------------------------------------------------------------------
def spaces(mesh, which):
    if which == "box":
        fields = [Field("v"), Field("u", "Q1", 3), Field("p", "P0", 2)]
        bcs = [DirichletBC("u", "xmin", components=[2, 0]), DirichletBC("v", "zmax"),
               DirichletBC("u", "ymax", components=[1]), DirichletBC("u", "xmin", value=1.0)]
    else:
        fields = [Field("v"), Field("n"), Field("xi")]
        bcs = [DirichletBC("v", "inner"), DirichletBC("xi", "bottom", value=2.0),
               DirichletBC("v", "top")]
    yield FunctionSpace(mesh, [Field("u")])
    yield FunctionSpace(mesh, fields[:1], bcs=[b for b in bcs if b.field == fields[0].name])
    yield FunctionSpace(mesh, fields, bcs=bcs)


@pytest.mark.parametrize("which", ["box", "ring"])
def test_space_arrays_match_point_loops(which, box, ring):
    mesh = box if which == "box" else ring
    for space in spaces(mesh, which):
        ref = ref_space(space)
        nf = len(space.fields)
        assert section_description(space.section, nf) == section_description(ref["section"], nf)
        gref = ref["section"].createGlobalSection(mesh.dm.getPointSF())
        assert global_offsets(space.global_section) == global_offsets(gref)
        np.testing.assert_array_equal(space.cell_dofs, ref["cell_dofs"])
        assert space.cell_dofs.dtype == PETSc.IntType
        for key in ("bc_dofs", "bc_coords", "bc_comp", "bc_which"):
            np.testing.assert_array_equal(getattr(space, key), ref[key].reshape(
                getattr(space, key).shape), err_msg=key)
        for i, f in enumerate(space.fields):
            start, end = ((mesh.vstart, mesh.vend) if f.family == "Q1"
                          else (mesh.cstart, mesh.cend))
            np.testing.assert_array_equal(
                space.field_offsets(i),
                [ref["section"].getFieldOffset(p, i) for p in range(start, end)])
