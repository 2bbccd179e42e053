"""Reference hexahedron [-1, 1]^3: Gauss quadrature and the Q1 (trilinear) basis.

Node order is VTK's (see plexem.mesh.core): node a sits at
(XI_NODES[a, 0], XI_NODES[a, 1], XI_NODES[a, 2]).  P0 has one basis function, 1, per
component and needs no tabulation.
"""

import numpy as np

XI_NODES = np.array([
    [-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
    [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1],
], dtype=np.float64)

# DMPlex closure position of each VTK hex vertex (the permutation is its own inverse).
PETSC_TO_VTK_HEX = np.array([0, 3, 2, 1, 4, 5, 6, 7])

# Local faces of the VTK hex, each listed so that its normal by the right-hand rule points
# out of the cell; with the reference axis and side of each face (axis, -1 or +1).
HEX_FACES = np.array([
    [0, 4, 7, 3],  # xi = -1
    [1, 2, 6, 5],  # xi = +1
    [0, 1, 5, 4],  # eta = -1
    [3, 7, 6, 2],  # eta = +1
    [0, 3, 2, 1],  # zeta = -1
    [4, 5, 6, 7],  # zeta = +1
], dtype=np.int32)
HEX_FACE_AXIS = np.array([[0, -1], [0, 1], [1, -1], [1, 1], [2, -1], [2, 1]])


def gauss_1d(n):
    """n-point Gauss-Legendre rule on [-1, 1]: (points, weights)."""
    return np.polynomial.legendre.leggauss(n)


def gauss_hex(n):
    """Tensor Gauss rule with n points per direction (n = 2 or 3 give 2^3 and 3^3)."""
    x, w = gauss_1d(n)
    pts = np.array([[x[i], x[j], x[k]] for k in range(n) for j in range(n) for i in range(n)])
    wts = np.array([w[i] * w[j] * w[k] for k in range(n) for j in range(n) for i in range(n)])
    return pts, wts


def gauss_quad_face(n, face_axis, side):
    """Gauss points on the reference face {xi[face_axis] = side} as 3D points, with the
    2D weights (the face measure is applied by the geometry)."""
    x, w = gauss_1d(n)
    others = [a for a in range(3) if a != face_axis]
    pts = np.zeros((n * n, 3))
    wts = np.zeros(n * n)
    q = 0
    for j in range(n):
        for i in range(n):
            pts[q, face_axis] = side
            pts[q, others[0]] = x[i]
            pts[q, others[1]] = x[j]
            wts[q] = w[i] * w[j]
            q += 1
    return pts, wts


def q1_basis(points):
    """Q1 basis values (npts x 8) and reference gradients (npts x 8 x 3) at ``points``."""
    points = np.atleast_2d(points)
    s = XI_NODES
    f = (1 + points[:, None, :] * s[None, :, :]) / 2  # npts x 8 x 3 one-dimensional factors
    phi = f.prod(axis=2)
    dphi = np.empty(points.shape[:1] + (8, 3))
    for d in range(3):
        others = [e for e in range(3) if e != d]
        dphi[:, :, d] = (s[None, :, d] / 2) * f[:, :, others[0]] * f[:, :, others[1]]
    return phi, dphi


class Quadrature:
    """A cell rule and the six face rules, with Q1 tabulations at their points."""

    def __init__(self, order=2):
        if order not in (2, 3):
            raise ValueError(f"quadrature order must be 2 or 3 points per direction, got {order}")
        self.order = order
        self.points, self.weights = gauss_hex(order)
        self.phi, self.dphi = q1_basis(self.points)
        fp, fw, fphi, fdphi = [], [], [], []
        for axis, side in HEX_FACE_AXIS:
            p, w = gauss_quad_face(order, axis, side)
            ph, dph = q1_basis(p)
            fp.append(p)
            fw.append(w)
            fphi.append(ph)
            fdphi.append(dph)
        self.face_points = np.array(fp)      # 6 x nqf x 3
        self.face_weights = np.array(fw)     # 6 x nqf
        self.face_phi = np.array(fphi)       # 6 x nqf x 8
        self.face_dphi = np.array(fdphi)     # 6 x nqf x 8 x 3
