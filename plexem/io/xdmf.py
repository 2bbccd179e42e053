"""Parallel HDF5 + XDMF time series of a hexahedral mesh, in the form ParaView reads.

``XDMFWriter(path, mesh)`` writes ``<stem>.h5`` beside ``<stem>.xdmf``; every rank writes
the vertices it owns (ghosts skipped) and its cells, at their global numbers.  Layout of the
HDF5 file (all floating-point data float64, row ``i`` = global vertex or cell ``i``)::

    /mesh                     attributes cells, vertices, generator, checksum
                              (plexem.mesh.identity)
    /mesh/geometry            (num_global_vertices, 3)   vertex coordinates
    /mesh/topology            (num_global_cells, 8)      int64 global vertex numbers, VTK order
    /steps/000000             group, attribute ``time``
    /steps/000000/<field>     (rows, 1 | 3 | 9), attributes ``location`` ('vertex' or 'cell')
                              and ``components`` (the component count given: 1, 3, 6 or 9)
    /steps/000001 ...

A symmetric tensor given as 6 components (xx, yy, zz, xy, yz, xz) is stored as the full
row-major 3x3 tensor (9 components), which is what ParaView shows as a tensor.

The XDMF file (version 3) holds one temporal collection of uniform hexahedral grids, one per
step, each referencing the shared geometry and topology and its step's fields.  Rank 0
rewrites it after every step, atomically and after the HDF5 file has been flushed, so that a
crash (or a ParaView session watching the run) only ever sees complete steps.  Before the
first step it holds the mesh alone.

``read_xdmf(path)`` reads such a pair back serially, going through the XDMF like ParaView.
"""

import contextlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET

import numpy as np

from plexem.mesh.identity import mesh_identity
from plexem.mesh.positions import rows_by_position

# XDMF Center of each location, and the reverse.
_CENTERS = {"vertex": "Node", "cell": "Cell"}
_LOCATIONS = {v: k for k, v in _CENTERS.items()}

# Accepted component counts: XDMF AttributeType, components stored, name used in messages.
_KINDS = {
    1: ("Scalar", 1, "scalar"),
    3: ("Vector", 3, "vector"),
    6: ("Tensor", 9, "symmetric tensor"),
    9: ("Tensor", 9, "tensor"),
}

# Row-major 3x3 tensor from (xx, yy, zz, xy, yz, xz).
SYM_TO_FULL = np.array([0, 3, 5, 3, 1, 4, 5, 4, 2])

# Field names end up in HDF5 paths and in the "file:path" text of XDMF DataItems.
_FORBIDDEN_IN_NAMES = ("/", ":")

_NUMPY_TYPES = {
    ("Float", "4"): np.float32, ("Float", "8"): np.float64,
    ("Int", "1"): np.int8, ("Int", "2"): np.int16, ("Int", "4"): np.int32,
    ("Int", "8"): np.int64,
    ("UInt", "1"): np.uint8, ("UInt", "2"): np.uint16, ("UInt", "4"): np.uint32,
    ("UInt", "8"): np.uint64,
    ("Char", "1"): np.int8, ("UChar", "1"): np.uint8,
}


def _raise_first(messages, exc_type=ValueError):
    """Raise ``exc_type`` with the first message of ``messages`` (one per rank) not None."""
    for rank, msg in enumerate(messages):
        if msg is not None:
            prefix = f"rank {rank}: " if len(messages) > 1 else ""
            raise exc_type(prefix + msg)


def _raise_collectively(comm, message, exc_type=ValueError):
    """Raise ``exc_type`` on every rank if any rank has a ``message`` (the first one wins).

    Checks that fail on one rank only (a wrong local array) must stop all ranks, or the
    others would wait forever in the next collective HDF5 call.
    """
    _raise_first(comm.allgather(message) if comm.size > 1 else [message], exc_type)


def owned_cells(mesh):
    """Mask of the local cells this rank owns: those that are not leaves of the point SF."""
    owned = getattr(mesh, "cell_owned", None)
    if owned is not None:
        return np.asarray(owned, dtype=bool)
    ncells = len(mesh.cell_vertices)
    owned = np.ones(ncells, dtype=bool)
    if mesh.comm.size == 1:
        # A serial DMPlex's point SF has no graph (petsc4py fails to return it) and no leaves.
        return owned
    _, ilocal, iremote = mesh.dm.getPointSF().getGraph()
    leaves = np.arange(len(iremote)) if ilocal is None else np.asarray(ilocal, dtype=np.int64)
    cstart, _ = mesh.dm.getHeightStratum(0)
    leaves = leaves[(leaves >= cstart) & (leaves < cstart + ncells)] - cstart
    owned[leaves] = False
    return owned


class _Layout:
    """Where the points this rank owns go in a global array (one per location)."""

    def __init__(self, comm, global_numbers, owned, total, what):
        numbers = np.asarray(global_numbers, dtype=np.int64)
        owned = np.asarray(owned, dtype=bool)
        order = np.argsort(numbers[owned], kind="stable")
        # Local indices of the owned points, sorted by global number, and those numbers.
        self.local = np.flatnonzero(owned)[order]
        self.rows = numbers[owned][order]
        self.total = int(total)
        n = len(self.rows)
        bad = None
        if n and (self.rows[0] < 0 or self.rows[-1] >= self.total
                  or np.any(np.diff(self.rows) <= 0)):
            bad = f"owned {what} have repeated or out-of-range global numbers"
        _raise_collectively(comm, bad, RuntimeError)
        counted = comm.allreduce(n) if comm.size > 1 else n
        if counted != self.total:
            raise RuntimeError(f"the ranks own {counted} {what} in all, but the mesh has "
                               f"{self.total}")
        # Owned points are numbered contiguously per rank, so one hyperslab per rank suffices;
        # the fallback (a sorted point list) keeps other numberings correct, only slower.
        self.slice = None
        if n and self.rows[-1] - self.rows[0] + 1 == n:
            self.slice = slice(int(self.rows[0]), int(self.rows[-1]) + 1)

    def write(self, dset, local_values):
        """Write this rank's owned rows of ``local_values`` (indexed by local point)."""
        if not len(self.local):
            # Independent I/O: a rank with nothing to write simply does not take part.
            return
        values = np.ascontiguousarray(local_values[self.local])
        if self.slice is not None:
            dset[self.slice] = values
        else:
            dset[self.rows] = values


def _open_h5(path, comm, mode="w"):
    """Open ``path`` for writing (``mode`` "w", or "r+" to go on with an existing file): with
    the MPI-IO driver on several ranks, serially on one."""
    import h5py

    kwargs = {}
    if comm.size > 1:
        if not h5py.get_config().mpi:
            raise RuntimeError(
                f"writing {path} from {comm.size} ranks needs an MPI-enabled h5py; this h5py "
                "is serial (Debian's h5py picks its MPI build only under mpirun, or with "
                "H5PY_ALWAYS_USE_MPI=1)")
        kwargs = {"driver": "mpio", "comm": comm}
    try:
        # Without the lock a ParaView (or read_xdmf) in another process can read the steps
        # already flushed while the run goes on; HDF5 would otherwise refuse to open it.
        return h5py.File(path, mode, locking=False, **kwargs)
    except TypeError:  # h5py < 3.5 has no locking argument
        return h5py.File(path, mode, **kwargs)


def _rows_by_position(stored, points):
    """Row of ``stored`` holding each of ``points``; ValueError if one is missing."""
    rows = rows_by_position(stored, points)
    if (rows < 0).any():
        raise ValueError("the file's mesh does not hold every point of this mesh")
    return rows


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path, data):
    """Replace ``path`` by ``data`` (bytes) so that readers see the old or the new file whole.

    The data goes to a temporary file in the same directory (so the rename cannot cross file
    systems), is synced to disk, then renamed over ``path``; the directory is synced too so
    the rename itself survives a crash.
    """
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=directory, prefix="." + os.path.basename(path) + ".",
                               suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as out:
            out.write(data)
            out.flush()
            os.fsync(out.fileno())
        # mkstemp creates the file private (0600); give it the permissions of a normal file.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):
        dfd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def _data_item(parent, text, shape, number_type):
    item = ET.SubElement(parent, "DataItem", Dimensions=" ".join(str(int(s)) for s in shape),
                         NumberType=number_type, Precision="8", Format="HDF")
    item.text = text
    return item


class XDMFWriter:
    """Time series of vertex and cell fields of ``mesh`` in ``path`` (.xdmf) and its .h5 file.

    Collective: every rank of ``mesh.comm`` constructs it, calls ``write`` with the same
    times and field names (each with its own local arrays) and ``close``.  Usable as a
    context manager.  Attributes: ``path``, ``h5_path``, ``times`` (list of written times).
    """

    def __init__(self, path, mesh, resume_after=None):
        self.comm = mesh.comm
        self._h5 = None
        path = os.fspath(path)
        bad = None
        if not path.endswith(".xdmf"):
            bad = f"XDMF output path must end in .xdmf, got '{path}'"
        elif ":" in os.path.basename(path):
            bad = f"XDMF output file name must not contain ':' (XDMF uses it), got '{path}'"
        _raise_collectively(self.comm, bad)
        path = os.path.abspath(path)
        paths = self.comm.allgather(path) if self.comm.size > 1 else [path]
        if any(p != paths[0] for p in paths):
            raise ValueError(f"the ranks were given different XDMF paths: {sorted(set(paths))}")
        self.path = path
        self.h5_path = path[:-len(".xdmf")] + ".h5"
        # DataItems name the HDF5 file relative to the XDMF so the pair can be moved.
        self._h5_name = os.path.basename(self.h5_path)
        self.name = getattr(mesh, "name", "mesh")
        self._nlocal = {"vertex": len(mesh.coordinates), "cell": len(mesh.cell_vertices)}
        self.times = []
        # Per step: (time, [(name, location, attribute type, stored components, h5 path)]).
        self._steps = []
        # Field name -> (location, components given), fixed by the first step that has it.
        self._kinds = {}
        self._next_index = 0  # the number of the next step's HDF5 group
        resume = resume_after is not None and self.comm.bcast(
            os.path.exists(self.h5_path) and os.path.exists(self.path), root=0)
        if resume:
            self._resume(mesh, float(resume_after))
            return
        self._layouts = {
            "vertex": _Layout(self.comm, mesh.vertex_global, mesh.vertex_owned,
                              mesh.num_global_vertices, "vertices"),
            "cell": _Layout(self.comm, mesh.cell_global, owned_cells(mesh),
                            mesh.num_global_cells, "cells"),
        }
        self._rows = {loc: lay.total for loc, lay in self._layouts.items()}
        # An XDMF left by an earlier run would name datasets that truncating the HDF5 file
        # removes: take it away first, so that no XDMF ever points at missing data.
        if self.comm.rank == 0:
            with contextlib.suppress(FileNotFoundError):
                os.remove(self.path)
        self.comm.barrier()
        self._h5 = _open_h5(self.h5_path, self.comm)
        h5 = self._h5
        h5.attrs["format"] = "plexem XDMF time series 1"
        geom = h5.create_dataset("mesh/geometry", (self._rows["vertex"], 3), dtype="f8")
        topo = h5.create_dataset("mesh/topology", (self._rows["cell"], 8), dtype="i8")
        self._layouts["vertex"].write(geom, np.asarray(mesh.coordinates, dtype=np.float64))
        cells = np.asarray(mesh.vertex_global, dtype=np.int64)[np.asarray(mesh.cell_vertices)]
        self._layouts["cell"].write(topo, cells.reshape(-1, 8))
        # What defines the mesh, so that files of two runs compare at a glance.
        for key, value in mesh_identity(mesh).items():
            h5["mesh"].attrs[key] = value
        h5.flush()
        self._write_xdmf()

    def _resume(self, mesh, after):
        """Go on with the series an earlier run of this mesh left (a restart): its steps up
        to time ``after`` are kept, later ones (computed after the checkpoint) removed, and
        new steps are written in the file's own vertex and cell order, matched by
        coordinates, so the restart may run on another number of ranks."""
        import h5py

        identity = mesh_identity(mesh)
        info = error = None
        if self.comm.rank == 0:
            try:
                with h5py.File(self.h5_path, "r", locking=False) as h5:
                    stored = {k: h5["mesh"].attrs.get(k) for k in ("checksum", "cells")}
                    if str(stored["checksum"]) != identity["checksum"]:
                        raise ValueError(f"{self.h5_path} holds another mesh; cannot go on "
                                         "with its series")
                    geometry = h5["mesh/geometry"][...]
                    topology = h5["mesh/topology"][...]
                    steps = []
                    for key in sorted(h5.get("steps", {})):
                        group = h5["steps"][key]
                        fields = [(name, str(d.attrs["location"]), int(d.attrs["components"]),
                                   d.shape[1]) for name, d in group.items()]
                        steps.append((key, float(group.attrs["time"]), fields))
                info = (geometry, geometry[topology].mean(axis=1), steps)
            except (OSError, KeyError, ValueError) as exc:
                error = f"cannot go on with {self.h5_path}: {exc}"
        _raise_collectively(self.comm, self.comm.bcast(error, root=0) if self.comm.size > 1
                            else error)
        geometry, centroids, steps = self.comm.bcast(info, root=0)
        rows_v = _rows_by_position(geometry, mesh.coordinates)
        rows_c = _rows_by_position(centroids, mesh.coordinates[mesh.cell_vertices].mean(axis=1))
        self._layouts = {
            "vertex": _Layout(self.comm, rows_v, mesh.vertex_owned, len(geometry), "vertices"),
            "cell": _Layout(self.comm, rows_c, owned_cells(mesh), len(centroids), "cells")}
        self._rows = {loc: lay.total for loc, lay in self._layouts.items()}
        self.comm.barrier()
        self._h5 = _open_h5(self.h5_path, self.comm, mode="r+")
        for key, time, fields in steps:
            if time > after * (1 + 1e-12) + 1e-12:
                del self._h5["steps"][key]  # collective: every rank deletes the same groups
                continue
            entries = []
            for name, location, ncomp, stored in fields:
                atype = _KINDS[ncomp][0]
                entries.append((name, location, atype, stored, f"/steps/{key}/{name}"))
                self._kinds.setdefault(name, (location, ncomp))
            self._steps.append((time, entries))
            self.times.append(time)
            self._next_index = int(key) + 1
        self._h5.flush()
        self._write_xdmf()

    # -- validation -------------------------------------------------------------------------
    def _check_time(self, time):
        if isinstance(time, (bool, np.bool_)):
            return None, f"time must be a real number, got {time!r}"
        try:
            value = float(time)
        except (TypeError, ValueError):
            return None, f"time must be a real number, got {time!r}"
        if not math.isfinite(value):
            return None, f"time must be finite, got {value}"
        if self.times and not value > self.times[-1]:
            return None, (f"times must increase: step {len(self.times)} has time {value!r}, "
                          f"not after the previous step's {self.times[-1]!r}")
        return value, None

    def _prepare_field(self, name, spec):
        """(location, ncomp, stored local array) of one field, or an error message."""
        if not isinstance(name, str) or not name.strip():
            return None, f"field names must be non-empty strings, got {name!r}"
        if name.startswith(".") or any(c in name for c in _FORBIDDEN_IN_NAMES):
            return None, (f"field name {name!r} must not start with '.' nor contain "
                          + " or ".join(repr(c) for c in _FORBIDDEN_IN_NAMES))
        try:
            location, array = spec
        except (TypeError, ValueError):
            return None, f"field '{name}' must be given as (location, array)"
        if location not in _CENTERS:
            return None, (f"field '{name}': unknown location {location!r} "
                          f"(use 'vertex' or 'cell')")
        if np.iscomplexobj(array):
            return None, f"field '{name}': complex values cannot be written"
        try:
            values = np.asarray(array, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            return None, f"field '{name}': values are not real numbers ({exc})"
        if values.ndim == 1:
            values = values[:, None]
        if values.ndim != 2:
            return None, (f"field '{name}': array must have shape (n, ncomp), got "
                          f"{values.shape}")
        nrows, ncomp = values.shape
        expected = self._nlocal[location]
        if nrows != expected:
            what = ("local vertices, ghosts included" if location == "vertex"
                    else "local cells")
            return None, (f"field '{name}' ({location}): array has {nrows} rows, expected "
                          f"{expected} (the number of {what})")
        if ncomp not in _KINDS:
            return None, (f"field '{name}': {ncomp} components; use 1 (scalar), 3 (vector), "
                          "6 (symmetric tensor xx, yy, zz, xy, yz, xz) or 9 (tensor)")
        known = self._kinds.get(name)
        if known is not None and known != (location, ncomp):
            return None, (f"field '{name}' was written as a {known[0]} {_KINDS[known[1]][2]} "
                          f"({known[1]} components) before and cannot become a {location} "
                          f"{_KINDS[ncomp][2]} ({ncomp} components)")
        if ncomp == 6:
            values = values[:, SYM_TO_FULL]
        return (location, ncomp, values), None

    def _prepare(self, time, fields):
        """Check every rank's input; returns (time, {name: prepared field}, field order)."""
        prepared = {}
        value, error = self._check_time(time)
        if error is None:
            try:
                items = list(fields.items())
            except AttributeError:
                items, error = [], "fields must be a mapping of name -> (location, array)"
            for name, spec in items:
                entry, error = self._prepare_field(name, spec)
                if error is not None:
                    break
                prepared[name] = entry
        signature = None
        if error is None:
            signature = (value, [(n, e[0], e[1]) for n, e in prepared.items()])
        gathered = self.comm.allgather((error, signature)) if self.comm.size > 1 \
            else [(error, signature)]
        _raise_first([err for err, _ in gathered])
        first = gathered[0][1]
        for rank, (_, sig) in enumerate(gathered):
            if sig[0] != first[0] or sorted(sig[1]) != sorted(first[1]):
                raise ValueError(f"the ranks disagree on the step: rank 0 writes time "
                                 f"{first[0]!r} with fields {sorted(first[1])}, rank {rank} "
                                 f"time {sig[0]!r} with {sorted(sig[1])}")
        # Rank 0's field order, so that every rank creates the datasets in the same order.
        return value, prepared, [n for n, _, _ in first[1]]

    # -- writing ----------------------------------------------------------------------------
    def write(self, time, fields):
        """Write one step (collective).

        ``time``: a real number, larger than the previous step's.  ``fields``: a mapping of
        name to ``(location, array)`` with location 'vertex' (array of shape
        (nverts_local, ncomp), ghost vertices included; their values are ignored) or 'cell'
        ((ncells_local, ncomp)); ncomp 1 (scalar; a 1-D array is accepted), 3 (vector),
        6 (symmetric tensor xx, yy, zz, xy, yz, xz, stored as a full 3x3 tensor) or 9
        (row-major tensor).  A field keeps its location and ncomp over the steps, but a step
        may leave fields out.  Raises ValueError on every rank if the input of any rank is
        wrong; nothing is written then.
        """
        if self._h5 is None:
            raise ValueError(f"{self.path}: write() after close()")
        value, prepared, order = self._prepare(time, fields)
        step = self._next_index
        self._next_index += 1
        group_path = f"steps/{step:06d}"
        group = self._h5.create_group(group_path)
        group.attrs["time"] = value
        entries = []
        for name in order:
            location, ncomp, values = prepared[name]
            atype, stored, _ = _KINDS[ncomp]
            dset = group.create_dataset(name, (self._rows[location], stored), dtype="f8")
            dset.attrs["location"] = location
            dset.attrs["components"] = ncomp
            self._layouts[location].write(dset, values)
            entries.append((name, location, atype, stored, f"/{group_path}/{name}"))
        # The XDMF may only name data that is on disk.
        self._h5.flush()
        self.times.append(value)
        self._steps.append((value, entries))
        for name in order:
            self._kinds.setdefault(name, prepared[name][:2])
        self._write_xdmf()

    def _mesh_elements(self, grid):
        nv, nc = self._rows["vertex"], self._rows["cell"]
        topo = ET.SubElement(grid, "Topology", TopologyType="Hexahedron",
                             NumberOfElements=str(nc), NodesPerElement="8")
        _data_item(topo, f"{self._h5_name}:/mesh/topology", (nc, 8), "Int")
        geom = ET.SubElement(grid, "Geometry", GeometryType="XYZ")
        _data_item(geom, f"{self._h5_name}:/mesh/geometry", (nv, 3), "Float")

    def xdmf_text(self):
        """The XDMF document describing the steps written so far (bytes, UTF-8)."""
        root = ET.Element("Xdmf", Version="3.0")
        domain = ET.SubElement(root, "Domain")
        if not self._steps:
            self._mesh_elements(ET.SubElement(domain, "Grid", Name=self.name,
                                              GridType="Uniform"))
        else:
            series = ET.SubElement(domain, "Grid", Name=self.name, GridType="Collection",
                                   CollectionType="Temporal")
            for step, (time, entries) in enumerate(self._steps):
                grid = ET.SubElement(series, "Grid", Name=f"step_{step}", GridType="Uniform")
                # repr() is the shortest text that reads back as the same double.
                ET.SubElement(grid, "Time", Value=repr(time))
                # Each step repeats the references (not the data) to geometry and topology:
                # plain XML that every XDMF reader understands, unlike xi:include.
                self._mesh_elements(grid)
                for name, location, atype, stored, h5path in entries:
                    attr = ET.SubElement(grid, "Attribute", Name=name, AttributeType=atype,
                                         Center=_CENTERS[location])
                    _data_item(attr, f"{self._h5_name}:{h5path}",
                               (self._rows[location], stored), "Float")
        ET.indent(root)
        return (b'<?xml version="1.0" encoding="utf-8"?>\n'
                + ET.tostring(root, encoding="unicode").encode("utf-8") + b"\n")

    def _write_xdmf(self):
        error = None
        if self.comm.rank == 0:
            try:
                write_atomic(self.path, self.xdmf_text())
            except OSError as exc:
                error = f"cannot write {self.path}: {exc}"
        if self.comm.size > 1:
            error = self.comm.bcast(error)
        if error is not None:
            raise OSError(error)

    def close(self):
        """Flush and close the HDF5 file (collective); the XDMF is already complete."""
        if self._h5 is None:
            return
        h5, self._h5 = self._h5, None
        h5.flush()
        h5.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


# -- reading ---------------------------------------------------------------------------------
class _DataRef:
    """One DataItem: where its values are and what shape and type the XDMF says they have."""

    def __init__(self, item, xdmf_path):
        self.xdmf_path = xdmf_path
        dims = item.get("Dimensions")
        if not dims:
            raise ValueError(f"{xdmf_path}: DataItem without Dimensions")
        self.shape = tuple(int(d) for d in dims.split())
        # XDMF2 says NumberType, XDMF3 DataType; files in the wild use either.
        number_type = item.get("DataType") or item.get("NumberType") or "Float"
        precision = item.get("Precision", "4")
        try:
            self.dtype = np.dtype(_NUMPY_TYPES[(number_type, precision)])
        except KeyError:
            raise ValueError(f"{xdmf_path}: unsupported DataItem type {number_type} of "
                             f"precision {precision}") from None
        self.format = item.get("Format", "XML")
        text = (item.text or "").strip()
        if self.format == "HDF":
            fname, sep, dpath = text.partition(":/")
            if not sep:
                raise ValueError(f"{xdmf_path}: HDF DataItem '{text}' is not 'file.h5:/path'")
            self.h5_file = os.path.join(os.path.dirname(xdmf_path), fname)
            self.h5_path = "/" + dpath
            self.text = None
        elif self.format == "XML":
            self.text = text
        else:
            raise ValueError(f"{xdmf_path}: unsupported DataItem Format '{self.format}'")

    def key(self):
        return (self.format, getattr(self, "h5_file", None), getattr(self, "h5_path", None),
                self.text, self.shape)

    def read(self, files):
        """The values, shaped as the XDMF says; ``files`` caches open HDF5 files."""
        if self.format == "XML":
            values = np.array(self.text.split(), dtype=self.dtype)
        else:
            dset = self._dataset(files)
            values = np.asarray(dset[()], dtype=self.dtype)
        if values.size != math.prod(self.shape):
            raise ValueError(f"{self.xdmf_path}: {self.describe()} holds {values.size} values, "
                             f"but its DataItem says {self.shape}")
        return values.reshape(self.shape)

    def check(self, files):
        """Fail unless the referenced dataset exists with as many values as declared."""
        if self.format == "XML":
            return
        dset = self._dataset(files)
        if math.prod(dset.shape) != math.prod(self.shape):
            raise ValueError(f"{self.xdmf_path}: {self.describe()} has shape {dset.shape}, "
                             f"but its DataItem says {self.shape}")

    def describe(self):
        if self.format == "XML":
            return "inline DataItem"
        return f"{os.path.basename(self.h5_file)}:{self.h5_path}"

    def _dataset(self, files):
        import h5py

        if self.h5_file not in files:
            if not os.path.exists(self.h5_file):
                raise ValueError(f"{self.xdmf_path}: HDF5 file {self.h5_file} does not exist")
            files[self.h5_file] = _open_h5_read(self.h5_file)
        h5 = files[self.h5_file]
        dset = h5.get(self.h5_path)
        if not isinstance(dset, h5py.Dataset):
            # A broken file, not a caller's wrong type: ValueError like every other check.
            raise ValueError(  # noqa: TRY004
                f"{self.xdmf_path}: {self.describe()} is not a dataset")
        return dset


def _open_h5_read(path):
    import h5py

    try:
        # No lock, so that a series can be read while its writer (in this process or another)
        # still has the file open; safe because the XDMF only names data already flushed.
        return h5py.File(path, "r", locking=False)
    except TypeError:  # h5py < 3.5 has no locking argument
        return h5py.File(path, "r")


class XDMFTimeSeries:
    """A time series read by ``read_xdmf``.

    Attributes: ``path``, ``times`` (float array, one per step), ``geometry`` (N x 3),
    ``topology`` (M x 8 global vertex numbers, VTK/XDMF hexahedron order), ``field_names``
    (every field of any step, in order of first appearance), ``locations`` (name ->
    'vertex' or 'cell'), ``num_steps``.
    """

    def __init__(self, path, times, geometry, topology, steps):
        self.path = path
        self.times = np.asarray(times, dtype=np.float64)
        self.geometry = geometry
        self.topology = topology
        self._steps = steps
        self.locations = {}
        for step in steps:
            for name, (location, _) in step.items():
                self.locations.setdefault(name, location)
        self.field_names = list(self.locations)

    @property
    def num_steps(self):
        return len(self._steps)

    def has_field(self, name, step):
        """Whether step ``step`` holds field ``name``."""
        return name in self._steps[step]

    def field(self, name, step):
        """Values of field ``name`` at step ``step`` (an index; negative counts from the end).

        Shape (rows, ncomp): rows in global vertex or cell numbering (see ``locations``),
        ncomp 1, 3 or 9 (symmetric tensors come back as full 3x3 tensors, row-major).
        """
        if not -self.num_steps <= step < self.num_steps:
            raise IndexError(f"{self.path}: step {step} out of range ({self.num_steps} steps)")
        if name not in self._steps[step]:
            raise KeyError(f"{self.path}: step {step} has no field '{name}' (it has "
                           f"{', '.join(self._steps[step]) or 'none'})")
        _, ref = self._steps[step][name]
        files = {}
        try:
            values = ref.read(files)
        finally:
            for h5 in files.values():
                h5.close()
        return values.reshape(values.shape[0], -1)


def _only_item(element, xdmf_path):
    items = element.findall("DataItem")
    if len(items) != 1:
        raise ValueError(f"{xdmf_path}: {element.tag} '{element.get('Name', '')}' must hold "
                         f"one DataItem, has {len(items)}")
    return _DataRef(items[0], xdmf_path)


def _grid_mesh(grid, xdmf_path):
    topo, geom = grid.find("Topology"), grid.find("Geometry")
    if topo is None or geom is None:
        raise ValueError(f"{xdmf_path}: grid '{grid.get('Name', '')}' lacks its Topology or "
                         "Geometry")
    ttype = topo.get("TopologyType") or topo.get("Type")
    if ttype != "Hexahedron":
        raise ValueError(f"{xdmf_path}: topology type {ttype}, expected Hexahedron")
    gtype = geom.get("GeometryType") or geom.get("Type") or "XYZ"
    if gtype != "XYZ":
        raise ValueError(f"{xdmf_path}: geometry type {gtype}, expected XYZ")
    return _only_item(topo, xdmf_path), _only_item(geom, xdmf_path)


def read_xdmf(path):
    """Read an XDMF file of hexahedra with its HDF5 data (serial; any rank count wrote it).

    Goes through the XDMF the way ParaView does: the temporal collection (or a single uniform
    grid), each step's Time, Topology, Geometry and Attributes, the DataItems they name.
    Checks that every referenced dataset exists with the declared size.  Returns an
    ``XDMFTimeSeries``; raises ValueError on a file that is not such a series.
    """
    path = os.path.abspath(os.fspath(path))
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ValueError(f"{path}: not well-formed XML ({exc})") from None
    if root.tag != "Xdmf":
        raise ValueError(f"{path}: root element is <{root.tag}>, not <Xdmf>")
    domain = root.find("Domain")
    top = domain.find("Grid") if domain is not None else None
    if top is None:
        raise ValueError(f"{path}: no Domain/Grid")
    if top.get("GridType") == "Collection":
        if top.get("CollectionType") != "Temporal":
            raise ValueError(f"{path}: grid collection is {top.get('CollectionType')}, "
                             "expected Temporal")
        grids = top.findall("Grid")
        if not grids:
            raise ValueError(f"{path}: empty temporal collection")
    else:
        grids = [top]
    topo_ref, geom_ref = _grid_mesh(grids[0], path)
    times, steps = [], []
    for grid in grids:
        t_ref, g_ref = _grid_mesh(grid, path)
        if t_ref.key() != topo_ref.key() or g_ref.key() != geom_ref.key():
            raise ValueError(f"{path}: grid '{grid.get('Name', '')}' has its own mesh; only "
                             "series on one fixed mesh are supported")
        attributes = grid.findall("Attribute")
        time = grid.find("Time")
        if time is None and not attributes and len(grids) == 1:
            continue  # a mesh written before any step
        if time is None:
            if len(grids) > 1:
                raise ValueError(f"{path}: grid '{grid.get('Name', '')}' has no Time")
            times.append(0.0)
        else:
            times.append(float(time.get("Value")))
        step = {}
        for attr in attributes:
            name, center = attr.get("Name"), attr.get("Center", "Node")
            if center not in _LOCATIONS:
                raise ValueError(f"{path}: attribute '{name}' has Center {center}, expected "
                                 "Node or Cell")
            step[name] = (_LOCATIONS[center], _only_item(attr, path))
        steps.append(step)
    files = {}
    try:
        geometry = geom_ref.read(files).astype(np.float64).reshape(-1, 3)
        topology = topo_ref.read(files).astype(np.int64).reshape(-1, 8)
        rows = {"vertex": len(geometry), "cell": len(topology)}
        if topology.size and (topology.min() < 0 or topology.max() >= len(geometry)):
            raise ValueError(f"{path}: topology refers to vertices outside 0..{len(geometry)}")
        for k, step in enumerate(steps):
            for name, (location, ref) in step.items():
                ref.check(files)
                if not ref.shape or ref.shape[0] != rows[location]:
                    raise ValueError(f"{path}: step {k} field '{name}' has shape {ref.shape}, "
                                     f"expected {rows[location]} rows ({location} field)")
    finally:
        for h5 in files.values():
            h5.close()
    return XDMFTimeSeries(path, times, geometry, topology, steps)
