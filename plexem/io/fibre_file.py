"""Fibre frames read back from a file: the XDMF series that run/lv_fibres.opts writes
(lv_fibres.xdmf, the vertex fields f0, s0, n0), on the same mesh, matched to this
partition's vertices by position (plexem.mesh.positions)."""

import numpy as np

from plexem.mesh.positions import rows_by_position


class FibreFileError(ValueError):
    """A fibre file that cannot serve this mesh, with a message naming the file."""


def read_fibre_file(mesh, path):
    """The frames (nverts x 9: f0, s0, n0) of the file's vertices at this rank's local
    vertices (collective).  The file must hold the vertex fields f0, s0 and n0 on a mesh
    with exactly this mesh's vertices; anything else raises FibreFileError on every rank."""
    from plexem.io.xdmf import read_xdmf

    comm = mesh.comm
    data = error = None
    if comm.rank == 0:
        try:
            series = read_xdmf(path)
            parts = [series.field(name, -1) for name in ("f0", "s0", "n0")]
            data = (series.geometry, np.hstack(parts))
        except (OSError, ValueError, KeyError, IndexError) as exc:
            error = f"fibre file {path}: {exc}"
    error = comm.bcast(error, root=0)
    if error:
        raise FibreFileError(error)
    geometry, frames = comm.bcast(data, root=0)
    rows = rows_by_position(geometry, mesh.coordinates)
    missing = comm.allreduce(int((rows < 0).sum()))
    if missing or mesh.num_global_vertices != len(geometry):
        raise FibreFileError(
            f"fibre file {path} was written on another mesh: it has {len(geometry)} "
            f"vertices, this mesh {mesh.num_global_vertices}, and {missing} of this mesh's "
            f"vertices are not among them")
    if frames.shape[1] != 9:
        raise FibreFileError(f"fibre file {path}: f0, s0, n0 must be 3-vectors per vertex")
    return np.ascontiguousarray(frames[rows])
