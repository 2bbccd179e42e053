"""Creating, labelling and distributing DMPlex meshes.

Every mesh is built serially on rank 0 (the other ranks hold an empty DMPlex), labelled
there, then distributed by the graph partitioner the builder is given (``partitioner``;
default: parmetis or ptscotch, whichever PETSc has).  Experiments read it from
``-petscpartitioner_type`` (plexem.mesh.options.partitioner_from_options).  A mesh is cut
the same way whatever the process partitioned before (PT-Scotch's generator is reset).
"""

import numpy as np

from plexem.mesh._interpolate import interpolate_hexes
from plexem.mesh.core import BOX_FACE_NAMES, Mesh, MeshError
from plexem.petsc import init, plex, reset_scotch_random
from plexem.petsc.plex import stratum

PETSc = init()

# The box generator and the version of its construction (mesh.generator).
BOX_GENERATOR = "plexem.mesh.build.create_box 1"


def default_partitioner():
    """The graph partitioner of a builder not told one: parmetis or ptscotch, whichever PETSc
    has, else PETSc's simple one."""
    for name in ("parmetis", "ptscotch"):
        if PETSc.Sys.hasExternalPackage(name):
            return name
    return "simple"


def distribute(dm, overlap=0, partitioner=None):
    """Distribute ``dm`` in place with the graph partitioner ``partitioner`` (a
    PetscPartitionerType name; None: default_partitioner()).  Labels travel with the points.
    Returns ``dm``.

    As every PETSc object, the partitioner then takes its -petscpartitioner_* options
    (PetscPartitionerSetFromOptions): a -petscpartitioner_type given overrides
    ``partitioner``, which is why experiments pass that option's value.
    """
    if dm.comm.getSize() == 1:
        return dm
    part = dm.getPartitioner()
    part.setType(partitioner or default_partitioner())
    part.setFromOptions()
    if part.getType() == "ptscotch":
        reset_scotch_random()
    dm.distribute(overlap=overlap)
    return dm


def face_centroids(dm, faces):
    """Centroids of the given face points (mean of their vertices) on this rank."""
    vstart, vend = dm.getDepthStratum(0)
    csec = dm.getCoordinateSection()
    carr = dm.getCoordinatesLocal().getArray(readonly=True)
    verts, counts = plex.closure_in_range(dm, faces, vstart, vend, 4)
    if (counts != 4).any():  # not all quadrilaterals (never in a hexahedral mesh)
        out = np.empty((len(faces), 3))
        for k, f in enumerate(faces):
            cl = dm.getTransitiveClosure(f)[0]
            vs = cl[(cl >= vstart) & (cl < vend)]
            out[k] = np.mean([carr[csec.getOffset(v):csec.getOffset(v) + 3] for v in vs],
                             axis=0)
        return out
    offs = plex.section_offsets(csec, verts.ravel()).astype(np.int64)
    x = carr[offs[:, None] + np.arange(3)[None, :]].reshape(len(faces), 4, 3)
    # Summed in closure order, as np.mean over the list of the vertex coordinates did.
    return x.mean(axis=1)


def boundary_faces(dm):
    """Points of the faces on the boundary of a serial DMPlex (support of size one)."""
    dm.createLabel("__boundary")
    dm.markBoundaryFaces("__boundary", 1)
    faces = stratum(dm, "__boundary")
    dm.removeLabel("__boundary")
    return faces


def label_points(dm, name, points):
    """Give ``points`` label ``name`` with value 1 (creating the label on every rank)."""
    if not dm.hasLabel(name):
        dm.createLabel(name)
    points = np.asarray(points, dtype=PETSc.IntType).ravel()
    if points.size:  # (an empty IS would still create the label's stratum 1)
        # One DMLabelInsertIS: DMLabelSetValue(p, 1) for every point, in C.
        iset = PETSc.IS().createGeneral(points, comm=PETSc.COMM_SELF)
        dm.getLabel(name).insertIS(iset, 1)
        iset.destroy()


def create_box(faces, lower=(0.0, 0.0, 0.0), upper=(1.0, 1.0, 1.0), comm=None,
               distribute_mesh=True, name="box", check=True, partitioner=None):
    """A structured box of hexahedra with ``faces`` = (nx, ny, nz) cells, distributed with
    ``partitioner`` (see distribute).

    The six faces carry the labels xmin, xmax, ymin, ymax, zmin, zmax.
    """
    comm = comm or PETSc.COMM_WORLD
    faces = [int(n) for n in faces]
    if len(faces) != 3 or min(faces) < 1:
        raise MeshError(f"box cell counts must be three positive integers, got {faces}")
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if np.any(upper <= lower):
        raise MeshError(f"box upper corner {upper.tolist()} must exceed lower {lower.tolist()}")
    rank0 = comm.getRank() == 0
    # Built on rank 0 only; distribute() spreads it with the partitioner.
    dm = _serial_box(faces, lower, upper, comm)
    for lname in BOX_FACE_NAMES:
        dm.createLabel(lname)
    if rank0:
        bfaces = boundary_faces(dm)
        cent = face_centroids(dm, bfaces)
        tol = 1e-10 * np.max(upper - lower)
        for k, lname in enumerate(BOX_FACE_NAMES):
            axis, side = divmod(k, 2)
            plane = upper[axis] if side else lower[axis]
            label_points(dm, lname, bfaces[np.abs(cent[:, axis] - plane) < tol])
    if distribute_mesh:
        distribute(dm, partitioner=partitioner)
    mesh = Mesh(dm, name=name, check=check)
    mesh.generator = f"{BOX_GENERATOR} {'x'.join(map(str, faces))}"
    return mesh


def _serial_box(faces, lower, upper, comm):
    """Hexahedral box on rank 0 from a cell list (other ranks: no cells)."""
    nx, ny, nz = faces
    rank0 = comm.getRank() == 0
    if rank0:
        xs = [np.linspace(lower[d], upper[d], faces[d] + 1) for d in range(3)]
        X, Y, Z = np.meshgrid(*xs, indexing="ij")
        coords = np.column_stack([X.ravel(order="F"), Y.ravel(order="F"), Z.ravel(order="F")])
        vid = np.arange((nx + 1) * (ny + 1) * (nz + 1)).reshape(
            (nx + 1, ny + 1, nz + 1), order="F")
        i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
        i, j, k = i.ravel(order="F"), j.ravel(order="F"), k.ravel(order="F")
        vtk = np.column_stack([vid[i, j, k], vid[i + 1, j, k], vid[i + 1, j + 1, k],
                               vid[i, j + 1, k], vid[i, j, k + 1], vid[i + 1, j, k + 1],
                               vid[i + 1, j + 1, k + 1], vid[i, j + 1, k + 1]])
    else:
        coords = np.zeros((0, 3))
        vtk = np.zeros((0, 8), dtype=np.int64)
    return dm_from_cells(vtk, coords, comm)


def dm_from_cells(vtk_cells, coords, comm):
    """An interpolated DMPlex of hexahedra from VTK-ordered cells (rank 0 holds them all).

    The same DMPlex as ``DMPlex().createFromCellList(3, cells, coords, interpolate=True)``
    (same points, cones, orientations, labels and coordinates), many times faster: the
    faces and edges come from plexem.mesh._interpolate instead of DMPlexInterpolate.  Input
    the fast path cannot take (vertex indices out of range, faces no orientation matches)
    goes to createFromCellList itself on every rank, which raises PETSc's own error.
    """
    from mpi4py import MPI

    from plexem.fem.reference import PETSC_TO_VTK_HEX

    cells = np.ascontiguousarray(np.asarray(vtk_cells)[:, PETSC_TO_VTK_HEX], dtype=PETSc.IntType)
    coords = np.ascontiguousarray(coords, dtype=np.float64)
    dag = None
    if cells.ndim == 2 and coords.ndim == 2 and coords.shape[1] == 3:
        dag = interpolate_hexes(cells, coords.shape[0])
    fast = dag is not None and dag.status == 0
    if not comm.tompi4py().allreduce(fast, op=MPI.LAND):
        return PETSc.DMPlex().createFromCellList(3, cells, coords, interpolate=True, comm=comm)
    dm = PETSc.DMPlex().create(comm=comm)
    dm.setDimension(3)
    return plex.build_hex_plex(dm, dag, coords)
