"""The faces and edges of a hexahedral mesh, numbered and oriented exactly as PETSc 3.18's
DMPlexInterpolate numbers and orients them, computed in compiled loops.

DMPlexCreateFromCellListPetsc(interpolate=True) spends almost all its time in
DMPlexInterpolate: about 25 us per hexahedron (7 s for a 64^3 box, half a minute for
100^3).  This module computes the same DAG in about 1 us per hexahedron, and
plexem.petsc.plex.build_hex_plex hands it to PETSc.  PETSc's algorithm
(src/dm/impls/plex/plexinterpolate.c, DMPlexInterpolateFaces_Internal), run twice:

1. faces: cells in order, each cell's six faces in DMPlexGetRawFaces_Internal order; a
   face not met before (same sorted vertex set) gets the next number and, as cone, the
   vertices in that first cell's order.  The cell's cone is its faces, each with the
   orientation that takes the face's cone to the cell's raw face
   (DMPolytopeGetVertexOrientation: the first o in -4..3 whose vertex arrangement
   matches).
2. edges: faces in order, each face's four raw edges (consecutive cone vertices); new
   edges numbered and given vertex cones the same way; the face's cone becomes its edges,
   with segment orientations (-1 reversed, 0 same).

Points are numbered cells, vertices, faces, edges (a cell-vertex DMPlex numbers cells
then vertices, and each pass appends its new points).
"""

from collections import namedtuple

import numba
import numpy as np

# Vertices (closure positions) of the six faces of a DMPlex hexahedron.
HEX_RAW_FACES = np.array([
    [0, 1, 2, 3],  # bottom
    [4, 5, 6, 7],  # top
    [0, 3, 5, 4],  # front
    [2, 1, 7, 6],  # back
    [3, 2, 6, 5],  # right
    [0, 4, 7, 1],  # left
], dtype=np.int64)
# DMPolytopeTypeGetVertexArrangment(DM_POLYTOPE_QUADRILATERAL, o) for o = -4..3.
QUAD_ARRANGEMENTS = np.array([
    [2, 1, 0, 3], [1, 0, 3, 2], [0, 3, 2, 1], [3, 2, 1, 0],
    [0, 1, 2, 3], [1, 2, 3, 0], [2, 3, 0, 1], [3, 0, 1, 2],
], dtype=np.int64)

# Result of interpolate_hexes, in local numbers: cell_faces / cell_ornts (ncells x 6),
# face_edges / face_ornts (nfaces x 4), edge_verts (nedges x 2, vertex indices); status is
# 0, or -1 (a vertex index outside 0..nverts-1) or -2 (two cells share a face's vertices
# in orders no orientation relates): input PETSc rejects or mangles.
HexDAG = namedtuple("HexDAG", "ncells nverts cell_faces cell_ornts face_edges face_ornts "
                              "edge_verts status")


@numba.njit(cache=True, inline="always")
def _sort4(a, b, c, d):
    if a > b:
        a, b = b, a
    if c > d:
        c, d = d, c
    if a > c:
        a, c = c, a
    if b > d:
        b, d = d, b
    if b > c:
        b, c = c, b
    return a, b, c, d


@numba.njit(cache=True, inline="always")
def _quad_orientation(source, target, arrangements):
    """DMPolytopeGetVertexOrientation for quadrilaterals: the first o in -4..3 with
    source[arrangement(o)[j]] == target[j] for all j, or 4 if there is none."""
    for k in range(8):
        match = True
        for j in range(4):
            if source[arrangements[k, j]] != target[j]:
                match = False
                break
        if match:
            return k - 4
    return 4


@numba.njit(cache=True)
def _faces(cells, nverts, raw_faces, arrangements):
    """Pass 1: faces of the cells (vertex indices), first-met numbering."""
    ncells = cells.shape[0]
    cell_faces = np.empty((ncells, 6), dtype=np.int64)
    cell_ornts = np.empty((ncells, 6), dtype=np.int64)
    # Faces are found through the smallest of their vertices: bucket b lists the faces
    # whose smallest vertex is b (at most the number of raw faces with that minimum).
    start = np.zeros(nverts + 1, dtype=np.int64)
    for c in range(ncells):
        for lf in range(6):
            m = cells[c, raw_faces[lf, 0]]
            for j in range(1, 4):
                m = min(m, cells[c, raw_faces[lf, j]])
            start[m + 1] += 1
    for v in range(nverts):
        start[v + 1] += start[v]
    fill = np.zeros(nverts, dtype=np.int64)
    bucket = np.empty(6 * ncells, dtype=np.int64)
    key = np.empty((6 * ncells, 3), dtype=np.int64)   # the other three sorted vertices
    cone = np.empty((6 * ncells, 4), dtype=np.int64)
    raw = np.empty(4, dtype=np.int64)
    nfaces = 0
    for c in range(ncells):
        for lf in range(6):
            for j in range(4):
                raw[j] = cells[c, raw_faces[lf, j]]
            s0, s1, s2, s3 = _sort4(raw[0], raw[1], raw[2], raw[3])
            f = -1
            for j in range(start[s0], start[s0] + fill[s0]):
                g = bucket[j]
                if key[g, 0] == s1 and key[g, 1] == s2 and key[g, 2] == s3:
                    f = g
                    break
            if f < 0:
                f = nfaces
                nfaces += 1
                bucket[start[s0] + fill[s0]] = f
                fill[s0] += 1
                key[f, 0], key[f, 1], key[f, 2] = s1, s2, s3
                cone[f, :] = raw
            cell_faces[c, lf] = f
            o = _quad_orientation(cone[f], raw, arrangements)
            if o == 4:
                return cell_faces, cell_ornts, cone[:0], -2
            cell_ornts[c, lf] = o
    return cell_faces, cell_ornts, cone[:nfaces].copy(), 0


@numba.njit(cache=True)
def _edges(face_verts, nverts):
    """Pass 2: edges of the faces (vertex cones ``face_verts``), first-met numbering."""
    nfaces = face_verts.shape[0]
    face_edges = np.empty((nfaces, 4), dtype=np.int64)
    face_ornts = np.empty((nfaces, 4), dtype=np.int64)
    start = np.zeros(nverts + 1, dtype=np.int64)
    for f in range(nfaces):
        for k in range(4):
            start[min(face_verts[f, k], face_verts[f, (k + 1) % 4]) + 1] += 1
    for v in range(nverts):
        start[v + 1] += start[v]
    fill = np.zeros(nverts, dtype=np.int64)
    bucket = np.empty(4 * nfaces, dtype=np.int64)
    cone = np.empty((4 * nfaces, 2), dtype=np.int64)
    nedges = 0
    for f in range(nfaces):
        for k in range(4):
            a, b = face_verts[f, k], face_verts[f, (k + 1) % 4]
            lo, hi = min(a, b), max(a, b)
            e = -1
            for j in range(start[lo], start[lo] + fill[lo]):
                g = bucket[j]
                if max(cone[g, 0], cone[g, 1]) == hi:
                    e = g
                    break
            if e < 0:
                e = nedges
                nedges += 1
                bucket[start[lo] + fill[lo]] = e
                fill[lo] += 1
                cone[e, 0], cone[e, 1] = a, b
            face_edges[f, k] = e
            # Segment arrangements: o = -1 reversed (tried first), 0 same.
            face_ornts[f, k] = -1 if (cone[e, 1] == a and cone[e, 0] == b) else 0
    return face_edges, face_ornts, cone[:nedges].copy()


def interpolate_hexes(cells, nverts):
    """The interpolated DAG (a HexDAG) of hexahedra ``cells`` (ncells x 8 vertex indices in
    DMPlex closure order) on ``nverts`` vertices."""
    cells = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 8)
    nc = cells.shape[0]
    empty = np.zeros((0, 4), dtype=np.int64)
    if nc and (cells.min() < 0 or cells.max() >= nverts):
        return HexDAG(nc, nverts, None, None, empty, empty, empty[:, :2], -1)
    cell_faces, cell_ornts, face_verts, status = _faces(cells, nverts, HEX_RAW_FACES,
                                                        QUAD_ARRANGEMENTS)
    if status:
        return HexDAG(nc, nverts, None, None, empty, empty, empty[:, :2], status)
    face_edges, face_ornts, edge_verts = _edges(face_verts, nverts)
    return HexDAG(nc, nverts, cell_faces, cell_ornts, face_edges, face_ornts, edge_verts, 0)
