"""Reading all-hexahedral meshes from files: gmsh .msh (v2 and v4, ASCII or binary) and any
other format meshio reads.

Rank 0 reads the file, builds the DMPlex with ``dm_from_cells`` and labels it; the mesh is
then distributed like every other plexem mesh.  Named parts of the file become DMLabels:

- gmsh physical groups (``cell_data['gmsh:physical']`` with the names of ``field_data``;
  an unnamed group with tag t is called ``region_<t>``),
- meshio ``cell_sets`` (Abaqus, FLAC3D, gmsh 4),
- in .vtu/.vtk files, the integer cell data through which meshio stores cell sets there
  (key: the set names joined with '-', value: index of the set, -1 for none), so set names
  written to VTK files must not contain '-'.

Groups of hexahedra give cell labels, groups of quadrilaterals give face labels (each quad
is matched to the DMPlex face with the same four vertices).  Every error is decided on
rank 0 and raised as the same MeshError on every rank.
"""

import contextlib
import io
import os

import numpy as np

from plexem.mesh.build import distribute, dm_from_cells, label_points
from plexem.mesh.core import Mesh, MeshError
from plexem.petsc import init

PETSc = init()

# Labels DMPlex keeps for itself: a group with one of these names would corrupt the mesh.
_RESERVED_LABELS = ("depth", "celltype")
# meshio encodes cell sets as integer cell data in these formats (they have no sets).
_VTK_EXTENSIONS = (".vtu", ".vtk")
_ALL_HEX = "plexem needs all-hexahedral meshes (8-node hexahedra)"


def read_mesh(path, comm=None, name=None, check=True, partitioner=None):
    """Read an all-hexahedral mesh file into a distributed :class:`Mesh`.

    ``path`` is read on rank 0 only (with meshio); ``name`` defaults to the file's stem.
    Physical groups and cell sets become labels with value 1 on their cells (groups of
    hexahedra) or faces (groups of quadrilaterals); every label exists on every rank, empty
    where it has no points.  ``check`` runs the Mesh's Jacobian check, so an inverted cell
    raises MeshError naming it.  Raises MeshError on every rank if the file is missing or
    unreadable, holds no hexahedra or other 3D cells, or a group's quadrilaterals are not
    faces of the hexahedra.  ``partitioner``: see plexem.mesh.build.distribute.
    """
    comm = comm or PETSc.COMM_WORLD
    mpi = comm.tompi4py()
    rank0 = mpi.rank == 0
    path = os.fspath(path)
    if name is None:
        name = os.path.splitext(os.path.basename(path))[0] or "mesh"

    data = error = None
    if rank0:
        data, error = _on_rank0(_read_file, path)
    _raise_collectively(mpi, error)
    if rank0:
        hexes, coords, cell_groups, face_groups, file_points = data
    else:
        hexes, coords, cell_groups, face_groups, file_points = (None,) * 5
    mesh = _mesh_from_groups(hexes, coords, cell_groups, face_groups, file_points, comm,
                             name, check, path, partitioner)
    mesh.generator = f"file {os.path.basename(path)}"
    return mesh


def mesh_from_arrays(hexes, coords, cell_groups=None, face_groups=None, comm=None,
                     name="mesh", check=True, partitioner=None):
    """A distributed :class:`Mesh` from arrays held by rank 0 (other ranks pass None).

    ``hexes`` (n x 8, VTK order) index ``coords`` (m x 3); ``cell_groups`` maps a label
    name to hexahedron indices, ``face_groups`` a label name to quadrilaterals (k x 4
    vertex indices, any order).  Labels get value 1 on their cells or faces and exist on
    every rank.  Raises MeshError on every rank if a quadrilateral is not a face of the
    hexahedra.  The generators of plexem.mesh build their meshes through it.
    ``partitioner``: see plexem.mesh.build.distribute.
    """
    comm = comm or PETSc.COMM_WORLD
    cells, faces = None, None
    if comm.tompi4py().rank == 0:
        coords = np.asarray(coords, dtype=np.float64)
        names = list(dict.fromkeys(list(cell_groups or {}) + list(face_groups or {})))
        empty = np.zeros(0, dtype=np.int64)
        cells = {g: np.asarray((cell_groups or {}).get(g, empty), dtype=np.int64)
                 for g in names}
        faces = {}
        for g in names:
            quads = (face_groups or {}).get(g)
            quads = None if quads is None else np.asarray(quads, dtype=np.int64)
            faces[g] = None if quads is None else (quads, quads)
    return _mesh_from_groups(hexes, coords, cells, faces, coords, comm, name, check, name,
                             partitioner)


def _mesh_from_groups(hexes, coords, cell_groups, face_groups, file_points, comm, name,
                      check, where, partitioner):
    """The DMPlex of rank 0's arrays (read_mesh's and mesh_from_arrays' common part),
    labelled and distributed; ``where`` names the source in messages."""
    mpi = comm.tompi4py()
    rank0 = mpi.rank == 0
    if not rank0:
        hexes, coords = np.zeros((0, 8), dtype=np.int64), np.zeros((0, 3))
    dm = dm_from_cells(hexes, coords, comm)

    points = error = None
    if rank0:
        points, error = _on_rank0(_group_points, dm, cell_groups, face_groups, file_points,
                                  where)
    _raise_collectively(mpi, error, dm)
    # Created on every rank in the same order (collectively), so that each label exists
    # everywhere, empty where it has no points.
    names = mpi.bcast(list(points) if rank0 else None, root=0)
    for lname in names:
        dm.createLabel(lname)
        if rank0:
            label_points(dm, lname, points[lname])
    distribute(dm, partitioner=partitioner)
    for lname in names:
        if not dm.hasLabel(lname):  # in case distribution leaves out a label empty here
            dm.createLabel(lname)
    return Mesh(dm, name=name, check=check)


def _on_rank0(func, *args):
    """(func(*args), None), or (None, the exception it raised)."""
    try:
        return func(*args), None
    except Exception as exc:  # any failure must reach the other ranks, see below
        return None, exc


def _raise_collectively(mpi, exc, dm=None):
    """Raise rank 0's exception ``exc`` (if any) on every rank, so that no rank waits for
    the others in a collective call; ``dm`` is destroyed first.

    The other ranks raise a MeshError with its message; rank 0 re-raises ``exc`` itself
    (the same MeshError, or an unexpected error with its traceback).
    """
    message = None
    if exc is not None:
        message = str(exc) if isinstance(exc, MeshError) else f"{type(exc).__name__}: {exc}"
    message = mpi.bcast(message, root=0)
    if message is None:
        return
    if dm is not None:
        dm.destroy()
    if exc is not None:
        raise exc
    raise MeshError(message)


def _cell_dimension(cell_type):
    """Topological dimension of a meshio cell type (-1 if unknown)."""
    try:
        from meshio._mesh import topological_dimension
    except ImportError:  # private in meshio 5: fall back on the names below
        topological_dimension = {}
    dim = topological_dimension.get(cell_type)
    if dim is None:
        # Types meshio's table lacks (polyhedra with n faces, ...), by name.
        for prefixes, d in [(("polyhedron", "tetra", "hexahedron", "wedge", "pyramid"), 3),
                            (("polygon", "triangle", "quad"), 2), (("line",), 1),
                            (("vertex",), 0)]:
            if cell_type.startswith(prefixes):
                return d
        return -1
    return dim


def _summary(counts):
    return ", ".join(f"{n} {t}" for t, n in counts.items())


def _read_file(path):
    """Rank 0: read ``path``; return (hexes, coords, cell_groups, face_groups, file_points).

    hexes: VTK-ordered, renumbered to the vertices they use (coords); cell_groups maps a
    label name to hexahedron indices; face_groups maps it to quads in the numbering of
    ``coords`` (-1 for a vertex no hexahedron uses); file_points are the file's points
    (for messages).
    """
    if not os.path.exists(path):
        raise MeshError(f"mesh file '{path}' does not exist")
    if os.path.isdir(path):
        raise MeshError(f"mesh file '{path}' is a directory")
    mesh = _meshio_read(path)

    counts = {}
    for block in mesh.cells:
        counts[block.type] = counts.get(block.type, 0) + len(block.data)
    others = {t: n for t, n in counts.items()
              if n and t != "hexahedron" and _cell_dimension(t) == 3}
    nhex = counts.get("hexahedron", 0)
    if nhex == 0:
        found = _summary({t: n for t, n in counts.items() if n}) or "no cells at all"
        raise MeshError(f"{path}: the mesh has no hexahedra (found: {found}); {_ALL_HEX}")
    if others:
        raise MeshError(f"{path}: the mesh has {_summary(others)} cells besides {nhex} "
                        f"hexahedra; {_ALL_HEX}")
    file_points = np.asarray(mesh.points, dtype=np.float64)
    if file_points.ndim != 2 or file_points.shape[1] != 3:
        raise MeshError(f"{path}: points have {file_points.shape[-1]} coordinates; a "
                        "hexahedral mesh needs 3")

    blocks = _block_groups(mesh, path)
    hex_blocks = [k for k, b in enumerate(mesh.cells) if b.type == "hexahedron"]
    hexes = np.concatenate([np.asarray(mesh.cells[k].data, dtype=np.int64)
                            for k in hex_blocks])
    offsets = dict(zip(hex_blocks, np.cumsum([0] + [len(mesh.cells[k].data)
                                                    for k in hex_blocks])))
    cell_groups, face_groups = {}, {}
    for k, block in enumerate(mesh.cells):
        for gname, members in blocks[k].items():
            if block.type == "hexahedron":
                cell_groups.setdefault(gname, []).append(members + offsets[k])
            elif block.type == "quad":
                face_groups.setdefault(gname, []).append(
                    np.asarray(block.data, dtype=np.int64)[members])
            elif _cell_dimension(block.type) == 2:
                raise MeshError(f"{path}: group '{gname}' has {len(members)} {block.type} "
                                "cells; the faces of a hexahedral mesh are 4-node "
                                "quadrilaterals (quad)")
            # Groups of lines and vertices have no meaning for plexem: ignored.
    for gname in set(cell_groups) | set(face_groups):
        if gname in _RESERVED_LABELS:
            raise MeshError(f"{path}: group name '{gname}' is reserved by DMPlex; rename it")

    hexes, new_index = _unique_hexes(hexes, file_points, path)
    cell_groups = {g: np.unique(new_index[np.concatenate(m)]) for g, m in cell_groups.items()}
    # Vertices no hexahedron uses (gmsh's geometric points, ...) would be isolated DMPlex
    # vertices: drop them.
    used = np.unique(hexes)
    renumber = np.full(len(file_points), -1, dtype=np.int64)
    renumber[used] = np.arange(len(used))
    face_groups = {g: (renumber[np.concatenate(q)], np.concatenate(q))
                   for g, q in face_groups.items()}
    # One entry per label (cell groups first): a name may have cells, faces or both.
    names = list(dict.fromkeys(list(cell_groups) + list(face_groups)))
    empty = np.zeros(0, dtype=np.int64)
    cell_groups = {g: cell_groups.get(g, empty) for g in names}
    face_groups = {g: face_groups.get(g) for g in names}
    return renumber[hexes], file_points[used], cell_groups, face_groups, file_points


def _meshio_read(path):
    """meshio.read(path), or MeshError with meshio's reason."""
    import meshio

    out, err = io.StringIO(), io.StringIO()
    try:
        # meshio prints why each format it tries fails (often an empty line) and calls
        # sys.exit when none works: capture both, the prints are its reason.
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            return meshio.read(path)
    except (Exception, SystemExit) as exc:
        lines = (line.strip() for line in (out.getvalue() + err.getvalue()).splitlines())
        notes = [line.removeprefix("Error:").strip() for line in lines if line]
        if not isinstance(exc, SystemExit):
            notes.append(f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)
        reason = "; ".join(notes) or "no reason given"
        raise MeshError(f"meshio cannot read mesh file '{path}': {reason}") from None


def _block_groups(mesh, path):
    """For each cell block, {group name: indices of its cells in that block}."""
    out = [{} for _ in mesh.cells]

    def add(k, gname, members):
        members = np.asarray(members, dtype=np.int64).ravel()
        if members.size:
            prev = out[k].get(gname)
            out[k][gname] = members if prev is None else np.union1d(prev, members)

    # gmsh physical groups: tags are per dimension, names come from field_data.
    names = {}
    for fname, value in mesh.field_data.items():
        value = np.asarray(value).ravel()
        if value.size == 2 and value.dtype.kind in "iu":
            names[(int(value[1]), int(value[0]))] = fname
    physical = mesh.cell_data.get("gmsh:physical")
    if physical is not None:
        for k, (block, tags) in enumerate(zip(mesh.cells, physical)):
            tags = np.asarray(tags).ravel()
            dim = _cell_dimension(block.type)
            for tag in np.unique(tags):
                if tag > 0:  # gmsh 2 writes 0 for elements outside every physical group
                    gname = names.get((dim, int(tag)), f"region_{int(tag)}")
                    add(k, gname, np.flatnonzero(tags == tag))

    for gname, members in mesh.cell_sets.items():
        if gname.startswith("gmsh:"):  # gmsh:bounding_entities is topology, not a group
            continue
        if len(members) != len(mesh.cells):
            raise MeshError(f"{path}: cell set '{gname}' has {len(members)} blocks for "
                            f"{len(mesh.cells)} cell blocks")
        for k, m in enumerate(members):
            if m is not None:
                add(k, gname, m)

    if os.path.splitext(path)[1].lower() in _VTK_EXTENSIONS and not mesh.cell_sets:
        for key, arrays in mesh.cell_data.items():
            decoded = _decode_vtk_sets(key, arrays)
            for k, sets in enumerate(decoded or []):
                for gname, m in sets.items():
                    add(k, gname, m)
    return out


def _decode_vtk_sets(key, arrays):
    """Undo meshio's ``cell_sets_to_data`` (cell sets stored as integer cell data).

    Returns, per block, {set name: cell indices}, or None if ``key`` is not such an array
    (float data, gmsh's own arrays, values that are not indices of the '-'-split names).
    """
    if key.startswith("gmsh:"):
        return None
    arrays = [np.asarray(a) for a in arrays]
    if not arrays or any(a.dtype.kind not in "iu" or a.ndim != 1 for a in arrays):
        return None
    values = np.concatenate(arrays)
    names = key.split("-")
    if values.size == 0 or values.min() < -1 or values.max() >= len(names):
        return None
    return [{names[i]: np.flatnonzero(a == i) for i in np.unique(a) if i >= 0}
            for a in arrays]


def _unique_hexes(hexes, points, path):
    """Drop repeated hexahedra (gmsh 2 repeats an element once per physical group it is
    in); return the hexahedra and the new index of each original one.

    Raises MeshError for a hexahedron with a repeated vertex or two different hexahedra on
    the same eight vertices (both would make a broken DMPlex).
    """
    _, first, inverse = np.unique(hexes, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    keep = np.sort(first)
    # New index of original hexahedron i: position of its first copy among those kept.
    new_index = np.searchsorted(keep, first[inverse])
    hexes = hexes[keep]
    key = np.sort(hexes, axis=1)
    degenerate = np.flatnonzero((np.diff(key, axis=1) == 0).any(axis=1))
    if degenerate.size:
        c = degenerate[0]
        raise MeshError(f"{path}: {degenerate.size} hexahedra have a repeated vertex; first: "
                        f"hexahedron {keep[c]} (in file order) with vertices "
                        f"{_vertex_list(points, hexes[c])}")
    _, first_key, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    if (counts > 1).any():
        c = first_key[np.flatnonzero(counts > 1)[0]]
        twins = np.flatnonzero((key == key[c]).all(axis=1))
        raise MeshError(f"{path}: hexahedra {keep[twins[0]]} and {keep[twins[1]]} (in file "
                        f"order) have the same eight vertices in different orders: "
                        f"{_vertex_list(points, hexes[c])}")
    return hexes, new_index


def _vertex_list(points, vertices):
    return "; ".join("(" + ", ".join(f"{x:.6g}" for x in points[v]) + ")" for v in vertices)


def _group_points(dm, cell_groups, face_groups, file_points, path):
    """Rank 0: the DMPlex points of every group, {label name: point array}."""
    cstart = dm.getHeightStratum(0)[0]
    out = {}
    for gname, cells in cell_groups.items():
        faces = np.zeros(0, dtype=np.int64)
        if face_groups[gname] is not None:
            quads, file_quads = face_groups[gname]
            faces = _match_faces(dm, quads, file_quads, file_points, gname, path)
        out[gname] = np.concatenate([cstart + cells, faces])
    return out


def _match_faces(dm, quads, file_quads, file_points, gname, path):
    """The DMPlex face of each quad (same four vertices), or MeshError naming the first
    quad that is not a face of the hexahedra."""
    vstart, vend = dm.getDepthStratum(0)
    fstart, fend = dm.getHeightStratum(1)
    faces = np.empty(len(quads), dtype=np.int64)
    bad = []
    for k, quad in enumerate(quads):
        faces[k] = _face_of(dm, quad, (vstart, vend), (fstart, fend))
        if faces[k] < 0:
            bad.append(k)
    if bad:
        raise MeshError(f"{path}: {len(bad)} of the {len(quads)} quadrilaterals of group "
                        f"'{gname}' are not faces of the hexahedra; first: vertices "
                        f"{_vertex_list(file_points, file_quads[bad[0]])}")
    return np.unique(faces)


def _face_of(dm, quad, vrange, frange):
    """The face point whose vertices are ``quad`` (any order), or -1."""
    (vstart, vend), (fstart, fend) = vrange, frange
    if (quad < 0).any() or len(set(quad.tolist())) != 4:
        return -1
    verts = [int(v) + vstart for v in quad]
    # The face holds the two edges from the first vertex to its neighbours in the quad;
    # finding them without trusting the quad's vertex order accepts any numbering.
    edges = []
    for v in verts[1:]:
        join = dm.getJoin([verts[0], v])
        if len(join) == 1:
            edges.append(int(join[0]))
    if len(edges) != 2:
        return -1
    join = dm.getJoin(edges)
    if len(join) != 1 or not fstart <= join[0] < fend:
        return -1
    face = int(join[0])
    closure = dm.getTransitiveClosure(face)[0]
    if set(closure[(closure >= vstart) & (closure < vend)].tolist()) != set(verts):
        return -1
    return face
