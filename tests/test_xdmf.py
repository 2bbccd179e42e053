"""HDF5 + XDMF time series: round trips of every field kind, file structure, bad input.

Tests marked ``parallel`` are also run on 2 ranks (``mpirun -n 2 python -m pytest``).  Every
rank takes part in the writing and then reads the whole series back on its own, so the
checks after the collective part can fail on one rank without hanging the others.
"""

import os
import shutil
import tempfile
import xml.etree.ElementTree as ET
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from plexem.io.xdmf import XDMFWriter, read_xdmf
from plexem.mesh.build import create_box

TIMES = (0.0, 0.25, 1.0)


@pytest.fixture(scope="module")
def mesh():
    return create_box((3, 2, 2), lower=(0.0, -1.0, 0.5), upper=(1.5, 1.0, 2.5))


@pytest.fixture
def shared_dir(mesh):
    """A temporary directory that every rank of the mesh agrees on."""
    comm = mesh.comm
    path = comm.bcast(tempfile.mkdtemp(prefix="plexem-xdmf-") if comm.rank == 0 else None)
    yield path
    comm.barrier()
    if comm.rank == 0:
        shutil.rmtree(path, ignore_errors=True)


# -- analytic fields of the position p (n x 3) and the time t --------------------------------
def scalar(p, t):
    return (1.0 + p[:, 0] - 2.0 * p[:, 1] + 3.0 * p[:, 2] + t)[:, None]


def vector(p, t):
    x, y, z = p.T
    return np.column_stack([x * y + t, y - z, z * z * (1.0 + t)])


def sym6(p, t):
    """(xx, yy, zz, xy, yz, xz)."""
    x, y, z = p.T
    return np.column_stack([x, y + t, z, x * y, y * z - t, x * z])


def sym_full(p, t):
    """The full row-major 3x3 tensor of ``sym6``."""
    xx, yy, zz, xy, yz, xz = sym6(p, t).T
    return np.column_stack([xx, xy, xz, xy, yy, yz, xz, yz, zz])


def tensor(p, t):
    x, y, z = p.T
    return np.column_stack([x, 2 * y, 3 * z, x + y, y + z, z + x + t, x * y, y * z, z * x])


# kind -> (function giving what is written, function giving what is read back)
KINDS = {"scalar": (scalar, scalar), "vector": (vector, vector),
         "symtensor": (sym6, sym_full), "tensor": (tensor, tensor)}
NCOMP_READ = {"scalar": 1, "vector": 3, "symtensor": 9, "tensor": 9}


def centroids(coords, cells):
    return coords[cells].mean(axis=1)


def all_fields(mesh, t):
    """Every kind at vertices and cells; ghost vertices hold NaN, which must not be written."""
    ghost = ~np.asarray(mesh.vertex_owned)
    points = {"vertex": mesh.coordinates,
              "cell": centroids(mesh.coordinates, mesh.cell_vertices)}
    fields = {}
    for loc, p in points.items():
        for kind, (func, _) in KINDS.items():
            values = func(p, t)
            if loc == "vertex":
                values[ghost] = np.nan
            fields[f"{loc}_{kind}"] = (loc, values)
    return fields


def write_series(mesh, path, times=TIMES):
    with XDMFWriter(path, mesh) as writer:
        for t in times:
            writer.write(t, all_fields(mesh, t))
    mesh.comm.barrier()


# -- round trips -----------------------------------------------------------------------------
@pytest.mark.parallel
def test_round_trip_every_kind(mesh, shared_dir):
    path = os.path.join(shared_dir, "run.xdmf")
    write_series(mesh, path)
    series = read_xdmf(path)
    assert np.array_equal(series.times, TIMES)
    assert series.num_steps == len(TIMES)
    assert series.geometry.shape == (mesh.num_global_vertices, 3)
    assert series.topology.shape == (mesh.num_global_cells, 8)
    expected_names = {f"{loc}_{kind}" for loc in ("vertex", "cell") for kind in KINDS}
    assert set(series.field_names) == expected_names
    cell_points = centroids(series.geometry, series.topology)
    for step, t in enumerate(TIMES):
        for loc, points in (("vertex", series.geometry), ("cell", cell_points)):
            for kind, (_, expect) in KINDS.items():
                name = f"{loc}_{kind}"
                assert series.locations[name] == loc
                values = series.field(name, step)
                assert values.shape == (len(points), NCOMP_READ[kind]), name
                np.testing.assert_allclose(values, expect(points, t), rtol=1e-14, atol=1e-14,
                                           err_msg=f"{name} at step {step}")
    # Negative steps count from the end.
    np.testing.assert_array_equal(series.field("cell_tensor", -1), series.field("cell_tensor", 2))


@pytest.mark.parallel
def test_geometry_and_topology_match_the_mesh(mesh, shared_dir):
    path = os.path.join(shared_dir, "mesh.xdmf")
    write_series(mesh, path, times=(0.0,))
    series = read_xdmf(path)
    geom, topo = series.geometry, series.topology
    # Every local vertex (ghosts too) sits at its global number.
    np.testing.assert_array_equal(geom[mesh.vertex_global], mesh.coordinates)
    # Each read-back cell's vertices have the coordinates of that cell, in the same order.
    np.testing.assert_array_equal(geom[topo[mesh.cell_global]],
                                  mesh.coordinates[mesh.cell_vertices])
    # Globally: every vertex is used, and every cell is a positively oriented VTK hexahedron.
    assert np.array_equal(np.unique(topo), np.arange(mesh.num_global_vertices))
    corners = geom[topo]
    edges = corners[:, [1, 3, 4]] - corners[:, [0]]
    assert np.all(np.einsum("ci,ci->c", np.cross(edges[:, 0], edges[:, 1]), edges[:, 2]) > 0)
    assert len(np.unique(np.round(geom, 12), axis=0)) == len(geom)


@pytest.mark.parallel
def test_the_file_records_what_defines_the_mesh(mesh, shared_dir):
    import h5py

    from plexem.mesh.identity import coordinate_checksum

    path = os.path.join(shared_dir, "identity.xdmf")
    write_series(mesh, path, times=(0.0,))
    want = mesh.identity()
    if mesh.comm.rank == 0:
        with h5py.File(path[:-len(".xdmf")] + ".h5", "r") as h5:
            attrs = dict(h5["mesh"].attrs)
            geometry = h5["mesh/geometry"][...]
        assert {k: (v.item() if hasattr(v, "item") else v) for k, v in attrs.items()} == want
        # The checksum is the one of the coordinates the file holds.
        assert coordinate_checksum(geometry) == want["checksum"]
        assert want["generator"].startswith("plexem.mesh.build.create_box")


@pytest.mark.parallel
def test_xdmf_is_well_formed_and_references_existing_datasets(mesh, shared_dir):
    path = os.path.join(shared_dir, "out.xdmf")
    write_series(mesh, path)
    root = ET.parse(path).getroot()
    assert root.tag == "Xdmf" and root.get("Version") == "3.0"
    (collection,) = root.find("Domain").findall("Grid")
    assert collection.get("GridType") == "Collection"
    assert collection.get("CollectionType") == "Temporal"
    grids = collection.findall("Grid")
    assert [float(g.find("Time").get("Value")) for g in grids] == list(TIMES)
    attribute_types = {"scalar": "Scalar", "vector": "Vector", "symtensor": "Tensor",
                       "tensor": "Tensor"}
    with h5py.File(os.path.join(shared_dir, "out.h5"), "r") as h5:
        for grid in grids:
            topo = grid.find("Topology")
            assert topo.get("TopologyType") == "Hexahedron"
            assert int(topo.get("NumberOfElements")) == mesh.num_global_cells
            assert grid.find("Geometry").get("GeometryType") == "XYZ"
            for attr in grid.findall("Attribute"):
                loc, kind = attr.get("Name").split("_")
                assert attr.get("Center") == {"vertex": "Node", "cell": "Cell"}[loc]
                assert attr.get("AttributeType") == attribute_types[kind]
            items = grid.iter("DataItem")
            for item in items:
                assert item.get("Format") == "HDF"
                fname, dpath = item.text.strip().split(":")
                assert fname == "out.h5"  # relative, so the pair can be moved together
                assert isinstance(h5.get(dpath), h5py.Dataset), dpath
                dims = tuple(int(d) for d in item.get("Dimensions").split())
                assert h5[dpath].shape == dims, dpath
        assert h5["steps/000001"].attrs["time"] == TIMES[1]
    # The atomic rewrites leave no temporary files behind.
    assert sorted(os.listdir(shared_dir)) == ["out.h5", "out.xdmf"]


@pytest.mark.parallel
def test_xdmf_is_complete_after_every_step(mesh, shared_dir):
    path = os.path.join(shared_dir, "live.xdmf")
    comm = mesh.comm
    seen = []
    with XDMFWriter(path, mesh) as writer:
        comm.barrier()
        seen.append(read_xdmf(path).num_steps)  # the mesh alone, before any step
        for t in TIMES:
            writer.write(t, all_fields(mesh, t))
            comm.barrier()
            # Read while the writer still has the HDF5 file open, as ParaView would.
            series = read_xdmf(path)
            seen.append((list(series.times), series.field("vertex_scalar", -1)))
        comm.barrier()
    assert seen[0] == 0
    for k, (times, values) in enumerate(seen[1:]):
        assert times == list(TIMES[:k + 1])
        np.testing.assert_allclose(values, scalar(series.geometry, TIMES[k]), rtol=1e-14)


@pytest.mark.parallel
def test_steps_may_leave_fields_out(mesh, shared_dir):
    path = os.path.join(shared_dir, "sparse.xdmf")
    u = vector(mesh.coordinates, 0.0)
    with XDMFWriter(path, mesh) as writer:
        writer.write(0.0, {"u": ("vertex", u)})
        writer.write(1.0, {})
        writer.write(2.0, {"u": ("vertex", 2 * u)})
    comm = mesh.comm
    comm.barrier()
    series = read_xdmf(path)
    assert [series.has_field("u", k) for k in range(3)] == [True, False, True]
    with pytest.raises(KeyError, match="step 1 has no field 'u'"):
        series.field("u", 1)
    np.testing.assert_allclose(series.field("u", 2), 2 * vector(series.geometry, 0.0))


@pytest.mark.parallel
def test_meshio_reads_the_series(mesh, shared_dir):
    """An independent XDMF reader finds the same mesh and values."""
    meshio = pytest.importorskip("meshio")
    path = os.path.join(shared_dir, "meshio.xdmf")
    write_series(mesh, path)
    with meshio.xdmf.TimeSeriesReader(path) as reader:
        points, cells = reader.read_points_cells()
        assert cells[0].type == "hexahedron"
        cell_points = centroids(points, cells[0].data)
        for step, t in enumerate(TIMES):
            time, point_data, cell_data = reader.read_data(step)
            assert time == t
            np.testing.assert_allclose(point_data["vertex_symtensor"], sym_full(points, t))
            np.testing.assert_allclose(cell_data["cell_vector"][0], vector(cell_points, t))


@pytest.mark.parallel
def test_any_global_numbering(mesh, shared_dir):
    """Owned points need not be numbered contiguously per rank (then written point-wise)."""
    perm = np.random.default_rng(7).permutation(mesh.num_global_vertices)
    renumbered = SimpleNamespace(**vars(mesh))
    renumbered.vertex_global = perm[mesh.vertex_global]
    path = os.path.join(shared_dir, "perm.xdmf")
    with XDMFWriter(path, renumbered) as writer:
        writer.write(0.0, {"u": ("vertex", vector(mesh.coordinates, 0.0))})
    mesh.comm.barrier()
    series = read_xdmf(path)
    np.testing.assert_array_equal(series.geometry[renumbered.vertex_global], mesh.coordinates)
    np.testing.assert_array_equal(series.geometry[series.topology[mesh.cell_global]],
                                  mesh.coordinates[mesh.cell_vertices])
    np.testing.assert_allclose(series.field("u", 0), vector(series.geometry, 0.0))


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parallel
def test_bad_input_is_rejected_and_the_writer_goes_on(mesh, shared_dir):
    path = os.path.join(shared_dir, "bad.xdmf")
    nv, nc = len(mesh.coordinates), len(mesh.cell_vertices)
    with XDMFWriter(path, mesh) as writer:
        writer.write(1.0, {"T": ("vertex", np.zeros(nv)), "s": ("cell", np.zeros((nc, 6)))})
        cases = [
            ({"T": ("vertex", np.zeros(nv + 1))}, 2.0, "rows, expected"),
            ({"T": ("cell", np.zeros(nc))}, 2.0, "cannot become a cell"),
            ({"T": ("vertex", np.zeros((nv, 3)))}, 2.0, "cannot become a vertex vector"),
            ({"s": ("cell", np.zeros((nc, 9)))}, 2.0, "symmetric tensor"),
            ({"q": ("face", np.zeros(nc))}, 2.0, "unknown location 'face'"),
            ({"q": ("vertex", np.zeros((nv, 2)))}, 2.0, "2 components"),
            ({"q": ("vertex", np.zeros((nv, 3, 3)))}, 2.0, r"shape \(n, ncomp\)"),
            ({"q": ("vertex", np.zeros(nv, dtype=complex))}, 2.0, "complex"),
            ({"q": np.zeros(nv)}, 2.0, r"\(location, array\)"),
            ({"a/b": ("vertex", np.zeros(nv))}, 2.0, "must not"),
            ({"": ("vertex", np.zeros(nv))}, 2.0, "non-empty"),
            ([("T", ("vertex", np.zeros(nv)))], 2.0, "mapping"),
            ({"T": ("vertex", np.zeros(nv))}, 1.0, "times must increase"),
            ({"T": ("vertex", np.zeros(nv))}, 0.5, "times must increase"),
            ({"T": ("vertex", np.zeros(nv))}, float("nan"), "finite"),
            ({"T": ("vertex", np.zeros(nv))}, "later", "real number"),
        ]
        for fields, time, message in cases:
            with pytest.raises(ValueError, match=message):
                writer.write(time, fields)
        writer.write(2.0, {"T": ("vertex", np.ones(nv))})
    with pytest.raises(ValueError, match="after close"):
        writer.write(3.0, {})
    mesh.comm.barrier()
    series = read_xdmf(path)
    assert list(series.times) == [1.0, 2.0]
    assert series.field_names == ["T", "s"]
    np.testing.assert_array_equal(series.field("T", 1), np.ones((mesh.num_global_vertices, 1)))


@pytest.mark.parallel
def test_bad_paths_are_rejected(mesh, shared_dir):
    with pytest.raises(ValueError, match="must end in .xdmf"):
        XDMFWriter(os.path.join(shared_dir, "out.h5"), mesh)
    with pytest.raises(ValueError, match="must not contain ':'"):
        XDMFWriter(os.path.join(shared_dir, "a:b.xdmf"), mesh)


@pytest.mark.parallel
def test_an_error_on_one_rank_stops_every_rank(mesh, shared_dir):
    comm = mesh.comm
    if comm.size < 2:
        pytest.skip("needs 2 ranks")
    nv = len(mesh.coordinates)
    with XDMFWriter(os.path.join(shared_dir, "one.xdmf"), mesh) as writer:
        rows = nv - 1 if comm.rank == 1 else nv
        with pytest.raises(ValueError, match="rank 1: field 'T'"):
            writer.write(0.0, {"T": ("vertex", np.zeros(rows))})
        with pytest.raises(ValueError, match="ranks disagree"):
            writer.write(float(comm.rank), {"T": ("vertex", np.zeros(nv))})
        with pytest.raises(ValueError, match="ranks disagree"):
            writer.write(0.0, {f"T{comm.rank}": ("vertex", np.zeros(nv))})
        writer.write(0.0, {"T": ("vertex", np.zeros(nv))})


def test_read_xdmf_rejects_broken_files(mesh, shared_dir):
    # Files of this rank only: this test has no collective part.
    stem = os.path.join(shared_dir, f"broken{mesh.comm.rank}")
    with open(stem + "-notxml.xdmf", "w") as out:
        out.write("<Xdmf><Domain>")
    with pytest.raises(ValueError, match="not well-formed"):
        read_xdmf(stem + "-notxml.xdmf")
    grid = ('<Xdmf Version="3.0"><Domain><Grid Name="m" GridType="Uniform">'
            '<Topology TopologyType="Hexahedron" NumberOfElements="1">'
            '<DataItem Dimensions="1 8" NumberType="Int" Precision="8" Format="HDF">'
            '{h5}:/mesh/topology</DataItem></Topology><Geometry GeometryType="XYZ">'
            '<DataItem Dimensions="8 3" NumberType="Float" Precision="8" Format="HDF">'
            '{h5}:/mesh/geometry</DataItem></Geometry></Grid></Domain></Xdmf>')
    with open(stem + "-missing.xdmf", "w") as out:
        out.write(grid.format(h5="nothere.h5"))
    with pytest.raises(ValueError, match="does not exist"):
        read_xdmf(stem + "-missing.xdmf")
    h5name = os.path.basename(stem) + ".h5"
    with h5py.File(stem + ".h5", "w") as h5:
        h5["mesh/geometry"] = np.zeros((8, 3))
    with open(stem + "-nodata.xdmf", "w") as out:
        out.write(grid.format(h5=h5name))
    with pytest.raises(ValueError, match="is not a dataset"):
        read_xdmf(stem + "-nodata.xdmf")


@pytest.mark.parallel
def test_a_restart_goes_on_with_the_series(mesh, shared_dir):
    # A run wrote steps 0, 0.25 and 1; its restart from a checkpoint at t = 0.5 keeps the
    # steps up to 0.5 (the later one was computed after the checkpoint and is redone).
    path = os.path.join(shared_dir, "resumed.xdmf")
    write_series(mesh, path)
    with XDMFWriter(path, mesh, resume_after=0.5) as writer:
        assert writer.times == [0.0, 0.25]
        for t in (0.75, 1.5):
            writer.write(t, all_fields(mesh, t))
    mesh.comm.barrier()
    series = read_xdmf(path)
    assert list(series.times) == [0.0, 0.25, 0.75, 1.5]
    for step, t in enumerate(series.times):
        np.testing.assert_allclose(series.field("vertex_scalar", step),
                                   scalar(series.geometry, t), rtol=1e-14)
        np.testing.assert_allclose(series.field("cell_vector", step),
                                   vector(centroids(series.geometry, series.topology), t),
                                   rtol=1e-14)
    # A series of another mesh is not continued.
    other = create_box((2, 2, 2))
    with pytest.raises(ValueError, match="another mesh"):
        XDMFWriter(path, other, resume_after=0.5)
