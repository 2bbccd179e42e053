"""Normal-displacement constraints u.n = g on any labelled boundary part, exactly, by a nodal
change of basis (used by plexem.fem.space for ``NormalBC``).

The discrete normal of a vertex is the area-weighted normal of the label's faces around it
(the sum of their area vectors, over all ranks, normalised).  Where it is a coordinate axis
(planar faces normal to x, y or z), u.n = g is a component constraint u_axis = sign * g, as
a Dirichlet condition.  Elsewhere (curved faces, oblique planes) the vertex is *rotated*: its
three components are stored in an orthonormal frame (q1, q2, q3) whose leading k vectors
span the normals constrained there, and those k frame components are section constraints.

Several conditions at one vertex (an edge where u.n on ``inner`` meets u.n on ``bottom``,
a corner, a Dirichlet component) are combined: with the constraint normals n_1..n_m (the
Dirichlet components' axes first, then the normals in the order of the conditions),
Gram-Schmidt gives q_1..q_k and n_i . u = g_i becomes L c = g, L[i, j] = n_i . q_j (lower
triangular), c_j = q_j . u the constrained frame components.  A normal that lies in the span
of the earlier ones (|n - proj| < DEPENDENT) is dropped (the earlier condition wins, so a
Dirichlet condition always wins); one that is nearly so (< NEARLY_DEPENDENT, about 6
degrees) is an error: the two conditions would fix the vertex in an ill-conditioned way.

Layout: local Vecs are Cartesian everywhere (kernels, outputs and probes never see a frame);
global Vecs hold the free frame components of the rotated vertices.  With P the matrix from
global (frame) dofs to the global dofs of the same field without the frame constraints
(P[(v, i), (v, j)] = q_j[i]), the residual is P^T r and the Jacobian P^T A P (MatPtAP),
where r and A are assembled as usual in Cartesian components: exact, and independent of
the kernels and of the element loops.  Since P has orthonormal columns, rigid-body modes m
of the Cartesian problem are P^T m (plexem.fem.space.FunctionSpace.local_to_global).
"""

import numpy as np

from plexem.fem.reference import HEX_FACES
from plexem.petsc import init
from plexem.petsc.plex import sum_over_ranks

PETSc = init()

# |n_j| below this off the axis: the normal is that coordinate axis.
AXIS_TOLERANCE = 1e-10
DEPENDENT = 1e-8
NEARLY_DEPENDENT = 0.1


def vertex_normals(mesh, label):
    """(local vertex indices, unit normals m x 3) of the vertices of boundary ``label``'s
    faces, the normal being the sum of the area vectors of the label's faces around the
    vertex on all ranks (so owner and ghost copies agree bitwise).  Collective; fails
    clearly (MeshError) if ``label`` is absent or marks faces inside the domain."""
    cells, lfaces = mesh.boundary_faces(label)
    acc = np.zeros((mesh.num_vertices, 4))
    if len(cells):
        verts = mesh.cell_vertices[cells][np.arange(len(cells))[:, None], HEX_FACES[lfaces]]
        x = mesh.coordinates[verts]  # nfaces x 4 x 3, counter-clockwise seen from outside
        area = 0.5 * np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 1])
        for c in range(4):
            np.add.at(acc[:, :3], verts[:, c], area)
            np.add.at(acc[:, 3], verts[:, c], 1.0)
    acc = sum_over_ranks(mesh.dm, mesh.vstart, mesh.vend, acc)
    verts = np.flatnonzero(acc[:, 3] > 0)
    n = acc[verts, :3]
    return verts, n / np.linalg.norm(n, axis=1)[:, None]


def axis_of(normals):
    """Per normal: its coordinate axis (0, 1, 2) if it is one, else -1."""
    axis = np.argmax(np.abs(normals), axis=1)
    off = np.abs(normals).copy()
    off[np.arange(len(normals)), axis] = 0.0
    return np.where(off.max(axis=1, initial=0.0) < AXIS_TOLERANCE, axis, -1)


class Frames:
    """The rotated vertices of a space's vector field and their frames.

    ``vertices``: local vertex indices (sorted); ``q``: (nf x 3 x 3), q[f, j] the frame
    vector j; ``k``: constrained frame components per vertex (the leading ones); ``rows``:
    per kept constraint (vertex position f, row i, source, normal) with source a
    (condition, tag) pair the space evaluates; ``lower``: (nf x 3 x 3) L padded with the identity.
    """

    def __init__(self, vertices, constraints, coordinates, names):
        """``constraints[f]``: the list of (normal, source) at vertices[f], in priority
        order; ``names[source[0]]`` names a condition in error messages."""
        nf = len(vertices)
        self.vertices = np.asarray(vertices, dtype=np.int64)
        self.q = np.zeros((nf, 3, 3))
        self.k = np.zeros(nf, dtype=np.int64)
        self.lower = np.tile(np.eye(3), (nf, 1, 1))
        self.rows = []
        for f in range(nf):
            q = []
            kept = []
            for normal, source in constraints[f]:
                w = np.asarray(normal, dtype=float)
                for v in q:
                    w = w - (v @ w) * v
                size = np.linalg.norm(w)
                if size < DEPENDENT:
                    continue
                if size < NEARLY_DEPENDENT:
                    others = ", ".join(sorted({names[s[0]] for _, s in kept}))
                    x = coordinates[vertices[f]]
                    raise ValueError(
                        f"condition '{names[source[0]]}' and {others} constrain nearly the "
                        f"same direction at the vertex {np.round(x, 6).tolist()} (angle "
                        f"{np.degrees(np.arcsin(min(1.0, size))):.2g} degrees): merge the "
                        "labels into one condition or keep only one")
                q.append(w / size)
                kept.append((normal, source))
            self.k[f] = len(q)
            for i, (normal, source) in enumerate(kept):
                for j in range(i + 1):
                    self.lower[f, i, j] = np.asarray(normal) @ q[j]
                self.rows.append((f, i, source, np.asarray(normal, dtype=float)))
            q = _complete(q)
            self.q[f] = np.array(q)

    def frame_values(self, g):
        """The constrained frame components c (nf x 3, zero beyond k) from the constraint
        values g (nf x 3, in the order of ``rows`` per vertex): L c = g."""
        return np.linalg.solve(self.lower, g[:, :, None])[:, :, 0]


def _complete(q):
    """An orthonormal basis of R^3 starting with the orthonormal vectors q (a list)."""
    q = list(q)
    given = len(q)
    for e in np.eye(3)[np.argsort([abs(sum(v[i] ** 2 for v in q)) for i in range(3)])]:
        if len(q) == 3:
            break
        w = e.copy()
        for v in q:
            w = w - (v @ w) * v
        if np.linalg.norm(w) > 0.5:
            q.append(w / np.linalg.norm(w))
    if given < 3 and np.linalg.det(np.array(q)) < 0:  # right-handed (a free vector flips)
        q[-1] = -q[-1]
    return q


def to_cartesian(arr, dofs, q):
    """arr[dofs] (nf x 3, frame components) -> Cartesian components, in place."""
    if len(dofs):
        arr[dofs] = np.einsum("fji,fj->fi", q, arr[dofs])


def to_frame(arr, dofs, q):
    """arr[dofs] (nf x 3, Cartesian components) -> frame components, in place."""
    if len(dofs):
        arr[dofs] = np.einsum("fji,fi->fj", q, arr[dofs])


def frame_matrix(comm, lg_frame, lg_cart, sizes, frame_dofs, q):
    """P (global Cartesian dofs x global frame dofs, AIJ): the identity on every dof not at
    a rotated vertex, P[(v, i), (v, j)] = q_j[i] there (free frame components j only).
    ``lg_*``: the local-to-global maps of the two layouts (negative: constrained),
    ``sizes`` = (owned Cartesian dofs, owned frame dofs), ``frame_dofs`` (nf x 3): the
    local dofs of the rotated vertices.  Collective."""
    mpi = comm.tompi4py()
    n_c, n_r = (int(s) for s in sizes)
    rstart = mpi.exscan(n_c) or 0
    owned = (lg_cart >= rstart) & (lg_cart < rstart + n_c)
    plain = owned & (lg_frame >= 0)
    plain[frame_dofs.reshape(-1)] = False
    rows, cols, vals = [lg_cart[plain]], [lg_frame[plain]], [np.ones(plain.sum())]
    mine = owned[frame_dofs[:, 0]]
    fd, qf = frame_dofs[mine], q[mine]
    for j in range(3):
        free = lg_frame[fd[:, j]] >= 0
        for i in range(3):
            rows.append(lg_cart[fd[free, i]])
            cols.append(lg_frame[fd[free, j]])
            vals.append(qf[free, j, i])
    rows, cols, vals = (np.concatenate(a) for a in (rows, cols, vals))
    order = np.lexsort((cols, rows))
    rows, cols, vals = rows[order] - rstart, cols[order], vals[order]
    ia = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n_c))])
    it = PETSc.IntType
    mat = PETSc.Mat().createAIJ(size=((n_c, PETSc.DECIDE), (n_r, PETSc.DECIDE)),
                                csr=(ia.astype(it), cols.astype(it), vals), comm=comm)
    mat.assemble()
    return mat
