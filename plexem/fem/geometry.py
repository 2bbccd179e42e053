"""Geometry of trilinear hexahedra at reference points (numba).

J[i, j] = d x_i / d xi_j = sum_a x_a[i] dphi_a/dxi_j.  Physical gradients are
grad phi_a = J^-T dphi_a.  The reference configuration never changes (the mechanics is
Lagrangian and the EP diffusion is pulled back), so this runs once per mesh.
"""

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def det3(a):
    return (a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
            - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
            + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]))


@numba.njit(cache=True, inline="always")
def inv3(a, out):
    """out = a^-1; returns det(a)."""
    d = det3(a)
    r = 1.0 / d
    out[0, 0] = (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]) * r
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * r
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * r
    out[1, 0] = (a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]) * r
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * r
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * r
    out[2, 0] = (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]) * r
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * r
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * r
    return d


@numba.njit(cache=True, inline="always")
def jacobian(xc, dphi_q, out):
    """out = J at one reference point from cell vertex coordinates xc (8 x 3)."""
    for i in range(3):
        for j in range(3):
            s = 0.0
            for a in range(8):
                s += xc[a, i] * dphi_q[a, j]
            out[i, j] = s


@numba.njit(cache=True)
def cell_geometry(coords, cell_vertices, dphi):
    """Inverse Jacobians (ncells x nq x 3 x 3) and determinants (ncells x nq)."""
    nc = cell_vertices.shape[0]
    nq = dphi.shape[0]
    invj = np.empty((nc, nq, 3, 3))
    detj = np.empty((nc, nq))
    xc = np.empty((8, 3))
    jac = np.empty((3, 3))
    for c in range(nc):
        for a in range(8):
            for i in range(3):
                xc[a, i] = coords[cell_vertices[c, a], i]
        for q in range(nq):
            jacobian(xc, dphi[q], jac)
            d = det3(jac)
            detj[c, q] = d
            if d > 0.0:
                inv3(jac, invj[c, q])
            else:
                invj[c, q, :, :] = 0.0
    return invj, detj


@numba.njit(cache=True)
def face_geometry(coords, cell_vertices, cells, lfaces, face_dphi, face_axis):
    """Surface elements at the Gauss points of boundary faces.

    For face k (cell cells[k], local face lfaces[k]) at point q: ``invj`` (cell J^-1, for
    gradients on the face), ``da`` (area element: |det J J^-T N|, N the reference
    outward normal) and ``normal`` (unit outward normal, Nanson's formula).
    """
    nf = cells.shape[0]
    nq = face_dphi.shape[1]
    invj = np.empty((nf, nq, 3, 3))
    da = np.empty((nf, nq))
    normal = np.empty((nf, nq, 3))
    xc = np.empty((8, 3))
    jac = np.empty((3, 3))
    for k in range(nf):
        c = cells[k]
        lf = lfaces[k]
        axis = face_axis[lf, 0]
        side = face_axis[lf, 1]
        for a in range(8):
            for i in range(3):
                xc[a, i] = coords[cell_vertices[c, a], i]
        for q in range(nq):
            jacobian(xc, face_dphi[lf, q], jac)
            d = inv3(jac, invj[k, q])
            # det J * J^-T N: column 'axis' of J^-1 is row 'axis' of J^-T.
            s = 0.0
            for i in range(3):
                v = d * side * invj[k, q, axis, i]
                normal[k, q, i] = v
                s += v * v
            s = np.sqrt(s)
            da[k, q] = s
            for i in range(3):
                normal[k, q, i] /= s
    return invj, da, normal
