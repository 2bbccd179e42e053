"""Field values at arbitrary points ("probes") of a distributed hexahedral mesh.

Every rank is given the same points.  Each rank finds, among its own cells, one that
contains each point: a uniform bucket grid over the *points* is built, then one compiled
pass over the local cells tests each cell's bounding box against the points of the buckets
it overlaps and inverts the trilinear map by Newton's method for the candidates.  This
costs one sweep over the cells (no per-cell search structure), so a handful of points in
10^6 cells is as cheap as reading the coordinates, and ~10^4 points cost little more.

A point on a face, edge or vertex shared by several cells (possibly on several ranks) is
given to exactly one rank, the lowest that found it, so that ``evaluate`` can combine the
ranks' contributions by a plain sum: the owner contributes the interpolated value, every
other rank zero.

Probes see the mesh as it is when they are built (``mesh.coordinates``); build new ones
after moving the mesh.
"""

import math

import numba
import numpy as np

from plexem.fem.geometry import inv3
from plexem.fem.reference import XI_NODES, q1_basis

# Newton on the trilinear map converges quadratically from the cell centre for any point of
# a valid hexahedron; these bounds only stop it for points that are not in the cell.
_NEWTON_MAXIT = 40
_NEWTON_STEP = 1e-13  # |d xi| (reference coordinates are O(1)) at which xi is converged
_NEWTON_XI_MAX = 10.0  # |xi| beyond which the point is certainly outside the cell

# Two cells claiming a point whose "interiorness" max|xi| differs by less than this are
# considered tied (the point is on their common face); the first cell found keeps it.
_TIE = 1e-12


class ProbeError(ValueError):
    """A probe point lies outside the mesh (raised on every rank)."""


def _mpi():
    from mpi4py import MPI

    return MPI


@numba.njit(cache=True)
def _invert_trilinear(xc, target, nodes, xi, jac, jinv):
    """Reference coordinates xi (in place) with x(xi) = target for the cell xc (8 x 3).

    ``xc`` and ``target`` are relative to the cell centre, so that the residual is not
    swamped by round-off in large absolute coordinates.  Returns True if Newton converged.
    """
    r = np.empty(3)
    for j in range(3):
        xi[j] = 0.0
    for _ in range(_NEWTON_MAXIT):
        for i in range(3):
            r[i] = -target[i]
            for j in range(3):
                jac[i, j] = 0.0
        for a in range(8):
            f0 = 0.5 * (1.0 + nodes[a, 0] * xi[0])
            f1 = 0.5 * (1.0 + nodes[a, 1] * xi[1])
            f2 = 0.5 * (1.0 + nodes[a, 2] * xi[2])
            phi = f0 * f1 * f2
            d0 = 0.5 * nodes[a, 0] * f1 * f2
            d1 = 0.5 * nodes[a, 1] * f0 * f2
            d2 = 0.5 * nodes[a, 2] * f0 * f1
            for i in range(3):
                r[i] += phi * xc[a, i]
                jac[i, 0] += d0 * xc[a, i]
                jac[i, 1] += d1 * xc[a, i]
                jac[i, 2] += d2 * xc[a, i]
        # A folded map (det J <= 0, only possible well outside a valid cell) means the
        # point is not in this cell.
        if not inv3(jac, jinv) > 0.0:
            return False
        step = 0.0
        big = 0.0
        for j in range(3):
            dx = -(jinv[j, 0] * r[0] + jinv[j, 1] * r[1] + jinv[j, 2] * r[2])
            xi[j] += dx
            step = max(step, abs(dx))
            big = max(big, abs(xi[j]))
        if step < _NEWTON_STEP:
            return True
        if big > _NEWTON_XI_MAX:
            return False
    return False


@numba.njit(cache=True)
def _locate(coords, cell_vertices, points, order, bucket_start, lo, hi, size, nb, tol,
            nodes):
    """For each point, a local cell containing it (-1: none) and its reference coordinates.

    The points (all in the box from ``lo`` to ``hi``) are sorted into a uniform grid of
    nb[0] x nb[1] x nb[2] buckets of ``size`` from ``lo``: bucket b holds points
    ``order[bucket_start[b]:bucket_start[b + 1]]``.
    A point in several cells goes to the one where it is most interior (smallest
    max |xi|), on ties (a point on a face, edge or vertex) to the one with the
    lexicographically smallest centre: the same cell on any partition.  Also returns, per
    point, that max |xi| and centre (inf where none).
    """
    npts = points.shape[0]
    cells = np.full(npts, -1, dtype=np.int64)
    xi_out = np.zeros((npts, 3))
    best = np.full(npts, np.inf)
    best_centre = np.full((npts, 3), np.inf)
    xc = np.empty((8, 3))
    centre = np.empty(3)
    target = np.empty(3)
    xi = np.empty(3)
    jac = np.empty((3, 3))
    jinv = np.empty((3, 3))
    bmin = np.empty(3)
    bmax = np.empty(3)
    i0 = np.empty(3, dtype=np.int64)
    i1 = np.empty(3, dtype=np.int64)
    for c in range(cell_vertices.shape[0]):
        for d in range(3):
            bmin[d] = np.inf
            bmax[d] = -np.inf
        for a in range(8):
            v = cell_vertices[c, a]
            for d in range(3):
                bmin[d] = min(bmin[d], coords[v, d])
                bmax[d] = max(bmax[d], coords[v, d])
        # The vertices' box contains the cell (a trilinear cell lies in their convex hull);
        # widen it by a margin covering the reference tolerance plus round-off.
        ext = max(bmax[0] - bmin[0], max(bmax[1] - bmin[1], bmax[2] - bmin[2]))
        pad = (2.0 * tol + 1e-12) * ext
        outside = False
        for d in range(3):
            bmin[d] -= pad
            bmax[d] += pad
            # Cells beyond all points are skipped by comparing coordinates, not bucket
            # numbers, so that round-off in the bucket arithmetic cannot lose a point.
            if bmax[d] < lo[d] or bmin[d] > hi[d]:
                outside = True
                break
            # Clamped like the points' bucket numbers (in floating point first, so that
            # huge quotients cannot overflow the integer); monotone, so a point in the box
            # is in a bucket of the range.
            top = nb[d] - 1.0
            i0[d] = int(math.floor(min(max((bmin[d] - lo[d]) / size[d], 0.0), top)))
            i1[d] = int(math.floor(min(max((bmax[d] - lo[d]) / size[d], 0.0), top)))
        if outside:
            continue
        have_xc = False
        for iz in range(i0[2], i1[2] + 1):
            for iy in range(i0[1], i1[1] + 1):
                for ix in range(i0[0], i1[0] + 1):
                    b = ix + nb[0] * (iy + nb[1] * iz)
                    for k in range(bucket_start[b], bucket_start[b + 1]):
                        p = order[k]
                        inbox = True
                        for d in range(3):
                            if points[p, d] < bmin[d] or points[p, d] > bmax[d]:
                                inbox = False
                        if not inbox:
                            continue
                        if not have_xc:
                            for d in range(3):
                                s = 0.0
                                for a in range(8):
                                    s += coords[cell_vertices[c, a], d]
                                centre[d] = s / 8.0
                            for a in range(8):
                                for d in range(3):
                                    xc[a, d] = coords[cell_vertices[c, a], d] - centre[d]
                            have_xc = True
                        for d in range(3):
                            target[d] = points[p, d] - centre[d]
                        if not _invert_trilinear(xc, target, nodes, xi, jac, jinv):
                            continue
                        m = max(abs(xi[0]), max(abs(xi[1]), abs(xi[2])))
                        if m <= 1.0 + tol and (m < best[p] - _TIE or (
                                m <= best[p] + _TIE and
                                _centre_before(centre, best_centre[p], ext))):
                            best[p] = m
                            cells[p] = c
                            for d in range(3):
                                xi_out[p, d] = xi[d]
                                best_centre[p, d] = centre[d]
    return cells, xi_out, best, best_centre


@numba.njit(cache=True)
def _centre_before(a, b, ext):
    """a before b lexicographically, coordinates equal within 1e-9 of the cell size."""
    eps = 1e-9 * ext
    for d in range(3):
        if a[d] < b[d] - eps:
            return True
        if a[d] > b[d] + eps:
            return False
    return False


def _bucket_grid(points):
    """A uniform grid over the points' bounding box with about one point per bucket.

    Returns (lo, hi, size, nb, order, bucket_start) as used by ``_locate``.  The bucket edge is
    found by bisection so that the count stays near the number of points whatever the
    shape of the point cloud (a line of probes gets a 1D grid, not a cube of empty buckets).
    """
    npts = points.shape[0]
    lo = points.min(axis=0) if npts else np.zeros(3)
    hi = points.max(axis=0) if npts else np.zeros(3)
    ext = hi - lo
    emax = float(ext.max())
    # Extents below round-off of the largest one are flat directions: one bucket across.
    flat = ext <= 1e-12 * emax

    def count(edge):
        return np.where(flat, 1, np.maximum(1, np.ceil(ext / edge))).astype(np.int64)

    if emax == 0.0 or npts <= 1:
        nb = np.ones(3, dtype=np.int64)
    else:
        small, large = emax / npts, emax  # count(small) >= npts >= count(large) = 1
        for _ in range(60):
            mid = math.sqrt(small * large)
            if np.prod(count(mid)) > npts:
                small = mid
            else:
                large = mid
        nb = count(large)
    size = np.where(flat, 1.0, ext / nb)
    idx = np.clip(np.floor((points - lo) / size), 0, nb - 1).astype(np.int64)
    bucket = idx[:, 0] + nb[0] * (idx[:, 1] + nb[1] * idx[:, 2])
    order = np.argsort(bucket, kind="stable").astype(np.int64)
    bucket_start = np.zeros(int(np.prod(nb)) + 1, dtype=np.int64)
    np.cumsum(np.bincount(bucket, minlength=int(np.prod(nb))), out=bucket_start[1:])
    return lo, hi, size, nb, order, bucket_start


def _fmt(x):
    return "(" + ", ".join(f"{v:.6g}" for v in x) + ")"


def _key_before(a, b):
    """(max |xi|, centre) a before b by _locate's rule, with its tolerances."""
    if a[0] < b[0] - _TIE:
        return True
    if a[0] > b[0] + _TIE:
        return False
    eps = 1e-9 * max(1.0, float(np.abs(a[1:]).max()))
    for d in range(1, 4):
        if a[d] < b[d] - eps:
            return True
        if a[d] > b[d] + eps:
            return False
    return False


class Probes:
    """Points located in a distributed mesh, for evaluating fields there on every rank.

    ``points`` (npts x 3) must be the same on all ranks; ``tol`` is how far outside a
    cell, in reference coordinates, a point may be (xi in [-1 - tol, 1 + tol]^3) and still
    count as in it, so that points on the boundary survive round-off.  Building Probes is
    collective; a point in no cell raises ProbeError on every rank.

    Attributes (all per rank, npts rows):
    ``points``; ``owner`` (the rank that evaluates each point, the same on all ranks);
    ``multiplicity`` (how many ranks found each point: > 1 on partition interfaces);
    ``cells`` (local cell of the points this rank owns, -1 for the others);
    ``xi`` (their reference coordinates, NaN for the others);
    ``weights`` (npts x 8 Q1 basis values at xi, zero for the others).
    """

    def __init__(self, mesh, points, tol=1e-10, name="probes"):
        MPI = _mpi()
        self.mesh = mesh
        self.name = name
        self.tol = float(tol)
        comm = mesh.comm
        points = np.asarray(points, dtype=np.float64)
        if points.ndim == 1 and points.size == 3:
            points = points.reshape(1, 3)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"{name}: points must be an (npts x 3) array, got shape "
                             f"{points.shape}")
        if not self.tol >= 0.0:
            raise ValueError(f"{name}: tol must be non-negative, got {tol}")
        self._check_same_points(points)
        self.points = np.ascontiguousarray(points)
        npts = len(points)

        lo, hi, size, nb, order, start = _bucket_grid(self.points)
        cells, xi, inside, centre = _locate(mesh.coordinates, mesh.cell_vertices, self.points,
                                            order, start, lo, hi, size, nb, self.tol,
                                            XI_NODES)

        # Owner: the rank whose cell comes first by _locate's rule (most interior, then the
        # smallest centre), the lowest such rank (comm.size where none found the point), so
        # that a point on a face between cells reads the same cell on any partition.
        found = cells >= 0
        keys = comm.allgather(np.column_stack([inside, centre]))
        owner = np.full(npts, comm.size, dtype=np.int64)
        for p in np.flatnonzero(np.isfinite([min(k[i, 0] for k in keys)
                                             for i in range(npts)])):
            first = None
            for r, k in enumerate(keys):
                if not np.isfinite(k[p, 0]):
                    continue
                if first is None or _key_before(k[p], keys[first][p]):
                    first = r
            owner[p] = first
        multiplicity = found.astype(np.int64)
        comm.Allreduce(MPI.IN_PLACE, multiplicity, op=MPI.SUM)
        self.owner = owner
        self.multiplicity = multiplicity
        missing = np.flatnonzero(owner == comm.size)
        if missing.size:
            self._raise_outside(missing)

        mine = owner == comm.rank
        self.cells = np.where(mine, cells, -1)
        self.xi = np.where(mine[:, None], xi, np.nan)
        self.weights = np.zeros((npts, 8))
        if mine.any():
            self.weights[mine] = q1_basis(xi[mine])[0]
        self._mine = np.flatnonzero(mine)

    def _check_same_points(self, points):
        """ValueError on every rank unless all ranks passed the same, finite points."""
        MPI = _mpi()
        comm = self.mesh.comm
        counts = np.array([points.shape[0], -points.shape[0]])
        comm.Allreduce(MPI.IN_PLACE, counts, op=MPI.MAX)
        if counts[0] != -counts[1]:
            raise ValueError(f"{self.name}: ranks passed between {-counts[1]} and {counts[0]} "
                             "points; probes need the same points on every rank")
        finite = bool(np.isfinite(points).all())
        clean = np.where(np.isfinite(points), points, 0.0).ravel()
        # One reduction for the rest: the points' maximum, the maximum of their negatives
        # (minus the minimum) and a not-finite flag; equal max and min mean equal points.
        buf = np.concatenate([clean, -clean, [0.0 if finite else 1.0]])
        comm.Allreduce(MPI.IN_PLACE, buf, op=MPI.MAX)
        n = clean.size
        if buf[2 * n] > 0:
            raise ValueError(f"{self.name}: probe points must be finite (a rank passed NaN "
                             "or inf)")
        if not np.array_equal(buf[:n], -buf[n:2 * n]):
            bad = int(np.flatnonzero(buf[:n] != -buf[n:2 * n])[0]) // 3
            raise ValueError(f"{self.name}: probe {bad} differs between ranks; probes need "
                             "the same points on every rank")

    def _raise_outside(self, missing):
        """Raise ProbeError (every rank gets here: ``owner`` is the same everywhere)."""
        lo, hi = self.mesh.bounding_box()
        i = int(missing[0])
        more = (f"; {missing.size} of {len(self.points)} probes are outside (indices "
                f"{', '.join(str(int(k)) for k in missing[:10])}"
                f"{', ...' if missing.size > 10 else ''})" if missing.size > 1 else "")
        raise ProbeError(f"{self.name}: probe {i} at {_fmt(self.points[i])} is outside the "
                         f"mesh '{self.mesh.name}' (bounding box {_fmt(lo)} to {_fmt(hi)}; "
                         f"no cell contains it within reference tolerance {self.tol:g})"
                         f"{more}")

    def __len__(self):
        return len(self.points)

    def _gather(self, local):
        """Sum the owners' rows (zero elsewhere) over the ranks: every rank gets all."""
        MPI = _mpi()
        self.mesh.comm.Allreduce(MPI.IN_PLACE, local, op=MPI.SUM)
        return local

    @staticmethod
    def _as_columns(values, count, what):
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 1:
            values = values[:, None]
        if values.ndim != 2 or values.shape[0] != count:
            raise ValueError(f"{what} must have one row per local {what.split()[0]} "
                             f"({count}), got shape {values.shape}")
        return values

    def evaluate(self, vertex_values):
        """Q1 field at the points: (npts x ncomp), the same on every rank (collective).

        ``vertex_values``: this rank's values at its local vertices, (nverts) or
        (nverts x ncomp), e.g. ``space.field_array(lvec, name)`` of a local Vec with its
        ghost values filled.  A 1D input gives ncomp = 1.
        """
        vals = self._as_columns(vertex_values, self.mesh.coordinates.shape[0],
                                "vertex values")
        out = np.zeros((len(self.points), vals.shape[1]))
        k = self._mine
        if k.size:
            nodal = vals[self.mesh.cell_vertices[self.cells[k]]]  # nown x 8 x ncomp
            out[k] = np.einsum("pa,pac->pc", self.weights[k], nodal)
        return self._gather(out)

    def evaluate_cells(self, cell_values):
        """P0 field at the points: the value of the containing cell, (npts x ncomp).

        ``cell_values``: (ncells) or (ncells x ncomp) on this rank.  A point on a face
        between cells takes the value of one of them (the one it is most inside, up to
        round-off).
        """
        vals = self._as_columns(cell_values, self.mesh.cell_vertices.shape[0], "cell values")
        out = np.zeros((len(self.points), vals.shape[1]))
        k = self._mine
        if k.size:
            out[k] = vals[self.cells[k]]
        return self._gather(out)
