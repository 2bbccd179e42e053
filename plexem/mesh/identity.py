"""What defines a mesh, in a form two runs can compare at a glance.

Every mesh plexem builds carries a ``generator`` string (the function that made it and the
version of its construction, bumped whenever the same options would give other vertices)
and the options that built it.  ``mesh_identity`` adds the global cell and vertex counts and
a checksum of the vertex coordinates: the SHA-256 of the coordinates rounded to 1e-9 (in the
mesh's length unit: cm for the paper's meshes, mm for the benchmark's), as int64, sorted
lexicographically, so that neither the vertex numbering nor the distribution over ranks
changes it.  Runs write it to ``summary.json`` (key ``mesh``) and to their HDF5 files
(attributes of ``/mesh``).
"""

import hashlib

import numpy as np

# Coordinates are compared on this grid (mesh length units).
CHECKSUM_RESOLUTION = 1e-9


def coordinate_checksum(coordinates):
    """Hex SHA-256 of ``coordinates`` (n x 3, every vertex once) rounded to
    CHECKSUM_RESOLUTION and sorted; independent of the order of the rows."""
    x = np.asarray(coordinates, dtype=np.float64).reshape(-1, 3)
    q = np.rint(x / CHECKSUM_RESOLUTION).astype(np.int64)
    q = q[np.lexsort((q[:, 2], q[:, 1], q[:, 0]))]
    return hashlib.sha256(np.ascontiguousarray(q).astype("<i8").tobytes()).hexdigest()


def mesh_identity(mesh):
    """{cells, vertices, generator, checksum} of a distributed Mesh (collective; the owned
    vertices of every rank are gathered on rank 0 for the checksum, then broadcast)."""
    owned = mesh.coordinates[np.asarray(mesh.vertex_owned, dtype=bool)]
    parts = mesh.comm.gather(owned, root=0)
    checksum = None
    if mesh.comm.rank == 0:
        checksum = coordinate_checksum(np.concatenate(parts) if parts else np.zeros((0, 3)))
    checksum = mesh.comm.bcast(checksum, root=0)
    return {"cells": int(mesh.num_global_cells), "vertices": int(mesh.num_global_vertices),
            "generator": getattr(mesh, "generator", "unknown"), "checksum": checksum}
