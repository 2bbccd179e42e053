"""Crash-safe checkpoints of a run's whole state, and restart from them on any rank count.

``write_checkpoint(directory, mesh, step, time, vertex, cell, data, meta)`` gathers the
owned rows of the vertex and cell fields on rank 0, writes ``directory/checkpoint.h5`` as a
temporary file in the same directory, syncs it to disk and renames it over the previous one:
a run killed at any moment (also while writing) leaves the previous checkpoint whole.
``read_checkpoint(directory, mesh)`` gives the fields back on the ranks' local vertices and
cells, matched by coordinates (vertices) and centroids (cells) rounded to 1e-9 of the mesh's
size, so a restart may use another number of ranks; a checkpoint of another mesh (another
coordinate checksum, plexem.mesh.identity) is refused.

Layout of checkpoint.h5::

    attrs      format, step, time, mesh checksum/cells/vertices/generator, meta (JSON)
    /vertex/coordinates (num_global_vertices, 3), /vertex/<name> (num_global_vertices, k)
    /cell/centroids     (num_global_cells, 3),    /cell/<name>   (num_global_cells, k)
    /data/<name>        small arrays of the run (histories, counters), as given
"""

import json
import os
import pathlib

import numpy as np

from plexem.mesh.identity import mesh_identity
from plexem.mesh.positions import rows_by_position

FORMAT = "plexem checkpoint 1"
NAME = "checkpoint.h5"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing, unreadable, or of another mesh or run."""


def checkpoint_path(directory):
    return pathlib.Path(directory) / NAME


def _owned_rows(mesh):
    """(owned vertex mask, owned cell mask) of this rank."""
    from plexem.io.xdmf import owned_cells

    return np.asarray(mesh.vertex_owned, dtype=bool), owned_cells(mesh)


def _centroids(mesh):
    return mesh.coordinates[mesh.cell_vertices].mean(axis=1)


def _gather(comm, rows):
    parts = comm.gather(np.ascontiguousarray(rows), root=0)
    return np.concatenate(parts) if comm.rank == 0 else None


def write_checkpoint(directory, mesh, step, time, vertex=None, cell=None, data=None,
                     meta=None):
    """Write the checkpoint (collective).  ``vertex``/``cell``: {name: local array with one
    row per local vertex (ghosts included, ignored) / local cell}; ``data``: {name: array},
    rank 0's values are stored; ``meta``: a JSON-serialisable dict (e.g. the options)."""
    import h5py

    comm = mesh.comm
    vmask, cmask = _owned_rows(mesh)
    identity = mesh_identity(mesh)
    gathered = {"vertex/coordinates": _gather(comm, mesh.coordinates[vmask]),
                "cell/centroids": _gather(comm, _centroids(mesh)[cmask])}
    for name, arr in (vertex or {}).items():
        arr = np.asarray(arr, dtype=float)
        gathered[f"vertex/{name}"] = _gather(comm, arr.reshape(len(arr), -1)[vmask])
    for name, arr in (cell or {}).items():
        arr = np.asarray(arr, dtype=float)
        gathered[f"cell/{name}"] = _gather(comm, arr.reshape(len(arr), -1)[cmask])
    error = None
    if comm.rank == 0:
        path = checkpoint_path(directory)
        tmp = path.with_name(f".{NAME}.{os.getpid()}.tmp")
        try:
            with h5py.File(tmp, "w") as h5:
                h5.attrs["format"] = FORMAT
                h5.attrs["step"] = int(step)
                h5.attrs["time"] = float(time)
                for key, value in identity.items():
                    h5.attrs[f"mesh_{key}"] = value
                h5.attrs["meta"] = json.dumps(meta or {}, sort_keys=True)
                for key, arr in gathered.items():
                    h5.create_dataset(key, data=arr)
                for key, arr in (data or {}).items():
                    h5.create_dataset(f"data/{key}", data=np.asarray(arr))
                h5.flush()
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, path)
            _sync_directory(path.parent)
        except OSError as exc:
            error = f"cannot write the checkpoint {path}: {exc}"
            with _suppress():
                os.unlink(tmp)
    error = comm.bcast(error, root=0)
    if error:
        raise CheckpointError(error)


def _sync_directory(directory):
    with _suppress():
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class _suppress:
    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        return kind is not None and issubclass(kind, OSError)


class Checkpoint:
    """A checkpoint read back onto a mesh: ``step``, ``time``, ``meta`` (dict), ``data``
    ({name: array}), ``vertex`` / ``cell`` ({name: local array, one row per local vertex /
    cell})."""

    def __init__(self, step, time, meta, data, vertex, cell):
        self.step, self.time, self.meta, self.data = step, time, meta, data
        self.vertex, self.cell = vertex, cell


def read_checkpoint(directory, mesh):
    """The checkpoint in ``directory`` on ``mesh`` (collective); CheckpointError if there is
    none, it cannot be read, or it belongs to another mesh."""
    import h5py

    comm = mesh.comm
    path = checkpoint_path(directory)
    identity = mesh_identity(mesh)
    payload = error = None
    if comm.rank == 0:
        try:
            if not path.exists():
                raise CheckpointError(f"-restart {directory}: no checkpoint ({path} does not "
                                      "exist; runs write one with -checkpoint_every N)")
            with h5py.File(path, "r") as h5:
                if h5.attrs.get("format") != FORMAT:
                    raise CheckpointError(f"{path}: not a plexem checkpoint")
                theirs = {k: h5.attrs[f"mesh_{k}"] for k in ("checksum", "cells", "vertices")}
                mine = {k: identity[k] for k in theirs}
                if {k: (v.item() if hasattr(v, "item") else v) for k, v in theirs.items()} \
                        != mine:
                    raise CheckpointError(
                        f"-restart {directory}: the checkpoint is of another mesh "
                        f"({int(theirs['cells'])} cells, checksum {str(theirs['checksum'])[:12]}"
                        f"...; this run's mesh: {mine['cells']} cells, checksum "
                        f"{mine['checksum'][:12]}...)")
                payload = {"step": int(h5.attrs["step"]), "time": float(h5.attrs["time"]),
                           "meta": json.loads(h5.attrs["meta"]),
                           "data": {k: h5["data"][k][...] for k in h5.get("data", {})},
                           "vertex": {k: h5["vertex"][k][...] for k in h5["vertex"]},
                           "cell": {k: h5["cell"][k][...] for k in h5["cell"]}}
        except CheckpointError as exc:
            error = str(exc)
        except (OSError, KeyError, ValueError) as exc:
            error = f"-restart {directory}: cannot read {path} ({exc})"
    error = comm.bcast(error, root=0)
    if error:
        raise CheckpointError(error)
    payload = comm.bcast(payload, root=0)
    scale = max(1.0, float(np.abs(payload["vertex"]["coordinates"]).max()))
    vidx = _match(payload["vertex"].pop("coordinates"), mesh.coordinates, scale)
    cidx = _match(payload["cell"].pop("centroids"), _centroids(mesh), scale)
    vertex = {k: v[vidx] for k, v in payload["vertex"].items()}
    cell = {k: v[cidx] for k, v in payload["cell"].items()}
    return Checkpoint(payload["step"], payload["time"], payload["meta"], payload["data"],
                      vertex, cell)


def _match(stored, local, scale):
    """Index into ``stored`` of each row of ``local`` (same points, rounded)."""
    rows = rows_by_position(stored, local, scale)
    if (rows < 0).any():
        raise CheckpointError("the checkpoint does not hold every point of this mesh")
    return rows
