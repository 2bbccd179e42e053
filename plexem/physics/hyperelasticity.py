"""Orthotropic active-strain hyperelasticity, pointwise: the Kirchhoff stress
G(u) = dPsi/dF F^T and its derivative dG/dF for any strain-energy law of
plexem.physics.materials (paper eqs. (2.1)-(2.4); docs/model.md "Kinematics and the material
frame", "Active strain", "Passive law").

Active strain: F = F_E F_A with F_A = I + gf f0(x)f0 + gs s0(x)s0 + gn n0(x)n0, so the law sees
C_E = F_A^-T C F_A^-1, whose frame components are linear in C:

    c_k = A_k : C,   A_k = sym(e_i (x) e_j) / ((1 + g_i)(1 + g_j))   for (i, j) = ff, ss, nn,
                                                                  fs, fn, sn.
This reproduces docs/model.md's I1E = (1 - a_n) I1 + (a_n - a_f) I4f + (a_n - a_s) I4s (since
1 - a_i = 1/(1 + g_i)^2), I4fE, I4sE and I8fsE.  With psi_k = dPsi/dc_k and
psi_kl = d2Psi/dc_k dc_l (the law's job), and B_k = F A_k, H_k = B_k F^T:

    S = 2 sum_k psi_k A_k,   G = F S F^T = 2 sum_k psi_k H_k,
    dG_im/dF_kL = delta_ik (F S)_mL + (F S)_iL delta_mk + 4 sum_pq psi_pq (H_p)_im (B_q)_kL.

All of it is computed from the scaled frame vectors E_i = e_i / g_i and their push-forwards
w_i = F E_i (3 x 3 each): c_(ij) = w_i . w_j, H_(ij) = sym(w_i (x) w_j), B_(ij) =
sym(w_i (x) E_j) (sym: the mean of both orders), so no 3 x 3 tensor A_k is ever formed,
which saves most of the multiply-adds of forming A_k, B_k and H_k.

The reference state is made stress-free at p = 0: most laws (Holzapfel-Ogden's isotropic
term, neo-Hookean) have a spherical stress G(I) = p_ref I at rest, which the incompressible
pressure would otherwise have to carry.  The kernels use G - p_ref J I (adding
-p_ref (J - 1) to Psi, which under J = 1 changes nothing but the meaning of p: plexem's p is
the pressure relative to the rest state, the paper's minus p_ref).  ``reference_pressure``
computes p_ref for any law.

An active stress T_a (x) f0 (x) f0 (second Piola-Kirchhoff) may be added instead of or next
to the active strain: G_a = T_a (F f0) (x) (F f0).

The kernels of the mechanics loops (plexem.fem.mixed), ``stress_residual`` (G) and
``stress_jacobian`` (G and dG/dF), are the template plexem.physics.templates.stress_kernels,
specialised per law (its ``energy``) by plexem.fem.codegen so that numba's cache works.
"""

import math

import numba
import numpy as np

from plexem.views import scratch_view  # noqa: F401  (the stress kernels' work views)

# Layout of the constants array of the mechanics kernels.
# K_AUGMENTED: the augmented-Lagrangian coefficient gamma (plexem.physics.incompressible),
# read by the loops of plexem.fem.mixed, not by these kernels.
K_ACTIVE_STRAIN, K_GAMMA0, K_K0, K_ACTIVE_STRESS, K_P_REF, K_AUGMENTED, K_MATERIAL = range(7)
# Layout of the per-point auxiliary array: xi, then the frame (f0, s0, n0: 9).
A_XI, A_FRAME, NAUX = 0, 1, 10
# (i, j) frame pairs of the six components c_k.
PAIRS = np.array([[0, 0], [1, 1], [2, 2], [0, 1], [0, 2], [1, 2]], dtype=np.int64)
WORK_SIZE = 320


@numba.njit(cache=True, inline="always")
def material_frame(a, start, frame):
    """Orthonormal frame rows (f0, s0, n0 = f0 x s0) from the (possibly interpolated,
    hence not exactly orthonormal) f0 and s0 in a[start:start + 6], by Gram-Schmidt."""
    f = start
    s = start + 3
    nf = math.sqrt(a[f] * a[f] + a[f + 1] * a[f + 1] + a[f + 2] * a[f + 2])
    for i in range(3):
        frame[0, i] = a[f + i] / nf
    d = frame[0, 0] * a[s] + frame[0, 1] * a[s + 1] + frame[0, 2] * a[s + 2]
    for i in range(3):
        frame[1, i] = a[s + i] - d * frame[0, i]
    ns = math.sqrt(frame[1, 0] ** 2 + frame[1, 1] ** 2 + frame[1, 2] ** 2)
    for i in range(3):
        frame[1, i] /= ns
    frame[2, 0] = frame[0, 1] * frame[1, 2] - frame[0, 2] * frame[1, 1]
    frame[2, 1] = frame[0, 2] * frame[1, 0] - frame[0, 0] * frame[1, 2]
    frame[2, 2] = frame[0, 0] * frame[1, 1] - frame[0, 1] * frame[1, 0]


@numba.njit(cache=True, inline="always")
def active_strain_factors(xi, k, g):
    """g = (1 + gamma_f, 1 + gamma_s, 1 + gamma_n) from xi (paper eq. (2.8)); all 1 when
    the active strain is off."""
    if k[K_ACTIVE_STRAIN] == 0.0:
        g[0] = 1.0
        g[1] = 1.0
        g[2] = 1.0
        return
    gf = k[K_GAMMA0] * xi
    gn = k[K_K0] * k[K_GAMMA0] * xi
    g[0] = 1.0 + gf
    g[1] = 1.0 / ((1.0 + gf) * (1.0 + gn))
    g[2] = 1.0 + gn


@numba.njit(cache=True, inline="always")
def scaled_frame(frame, g, E):
    """E[i] = e_i / g_i, the frame vectors scaled by the active stretches: the rows of
    F_A^-1 in the frame (F_A^-1 = sum_i e_i (x) e_i / g_i)."""
    for i in range(3):
        s = 1.0 / g[i]
        for t in range(3):
            E[i, t] = frame[i, t] * s


@numba.njit(cache=True, inline="always")
def push_forward(F, E, W):
    """W[i] = F E[i]: the scaled frame vectors carried by F (w_i = F_E e_i in the frame)."""
    for i in range(3):
        for r in range(3):
            W[i, r] = F[r, 0] * E[i, 0] + F[r, 1] * E[i, 1] + F[r, 2] * E[i, 2]


@numba.njit(cache=True, inline="always")
def elastic_components(W, c):
    """c_k = A_k : C = w_i . w_j for the pairs (i, j) of PAIRS: the frame components of
    C_E = F_A^-T C F_A^-1."""
    for kk in range(6):
        i = PAIRS[kk, 0]
        j = PAIRS[kk, 1]
        c[kk] = W[i, 0] * W[j, 0] + W[i, 1] * W[j, 1] + W[i, 2] * W[j, 2]


@numba.njit(cache=True, inline="always")
def frame_matrix_of(v, M):
    """The symmetric 3 x 3 frame matrix of six pair coefficients v (PAIRS order): M_ii =
    v_(ii), M_ij = M_ji = v_(ij) / 2, so that sum_k v_k A_k = sum_ij M_ij e_i (x) e_j / (g_i
    g_j) (A_k has sym(e_i (x) e_j), whose two terms share v_(ij))."""
    M[0, 0] = v[0]
    M[1, 1] = v[1]
    M[2, 2] = v[2]
    M[0, 1] = M[1, 0] = 0.5 * v[3]
    M[0, 2] = M[2, 0] = 0.5 * v[4]
    M[1, 2] = M[2, 1] = 0.5 * v[5]


@numba.njit(cache=True, inline="always")
def kirchhoff_stress(W, E, dpsi, P, T, G, FS):
    """G = F S F^T = 2 W^T P W and FS = F S = 2 W^T P E, with S = 2 sum_k psi_k A_k and P
    the frame matrix of psi (T = P W: scratch).  FS is what the tangent needs."""
    frame_matrix_of(dpsi, P)
    for i in range(3):
        for r in range(3):
            T[i, r] = P[i, 0] * W[0, r] + P[i, 1] * W[1, r] + P[i, 2] * W[2, r]
    for r in range(3):
        for t in range(r, 3):
            v = 2.0 * (W[0, r] * T[0, t] + W[1, r] * T[1, t] + W[2, r] * T[2, t])
            G[r, t] = v
            G[t, r] = v
        for L in range(3):
            FS[r, L] = 2.0 * (T[0, r] * E[0, L] + T[1, r] * E[1, L] + T[2, r] * E[2, L])


@numba.njit(cache=True, inline="always")
def kirchhoff_tangent(W, E, FS, d2psi, M, U, DB, dG):
    """dG_im/dF_kL (module doc).  With B_q = F A_q = sym-pair (w_j (x) E_l) and H_p = F A_p
    F^T = sym-pair (w_i (x) w_j), the second-derivative term is sum_p H_p (x) DB_p with
    DB_p = 4 sum_q psi_pq B_q = 4 W^T M_p E (M_p: the frame matrix of row p of d2psi).  Rows
    of d2psi that are zero (components the law does not depend on: fn and sn for
    Holzapfel-Ogden) are skipped.  Each DB_p is added at once to the 9 contiguous (k, L)
    entries of every (i, m), which the compiler vectorises (unlike a sum over p
    innermost).  M, U, DB (3 x 3) are scratch; dG is symmetric in (i, m) because G is."""
    for i in range(3):
        for m in range(i, 3):
            for kc in range(3):
                for L in range(3):
                    dG[i, m, kc, L] = 0.0
    for p in range(6):
        nz = False
        for q in range(6):
            if d2psi[p, q] != 0.0:
                nz = True
        if not nz:
            continue
        frame_matrix_of(d2psi[p], M)
        for j in range(3):
            for L in range(3):
                U[j, L] = M[j, 0] * E[0, L] + M[j, 1] * E[1, L] + M[j, 2] * E[2, L]
        for kc in range(3):
            for L in range(3):
                DB[kc, L] = 4.0 * (W[0, kc] * U[0, L] + W[1, kc] * U[1, L]
                                   + W[2, kc] * U[2, L])
        a = PAIRS[p, 0]
        b = PAIRS[p, 1]
        for i in range(3):
            for m in range(i, 3):
                h = 0.5 * (W[a, i] * W[b, m] + W[b, i] * W[a, m])  # (H_p)_im
                for kc in range(3):
                    for L in range(3):
                        dG[i, m, kc, L] += h * DB[kc, L]
    for i in range(3):
        for m in range(i, 3):
            for L in range(3):
                dG[i, m, i, L] += FS[m, L]
                dG[i, m, m, L] += FS[i, L]
            if m != i:
                for kc in range(3):
                    for L in range(3):
                        dG[m, i, kc, L] = dG[i, m, kc, L]


@numba.njit(cache=True, inline="always")
def cofactor(F, cof):
    """cof = cof F = J F^-T (= dJ/dF); returns J."""
    cof[0, 0] = F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1]
    cof[0, 1] = F[1, 2] * F[2, 0] - F[1, 0] * F[2, 2]
    cof[0, 2] = F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]
    cof[1, 0] = F[0, 2] * F[2, 1] - F[0, 1] * F[2, 2]
    cof[1, 1] = F[0, 0] * F[2, 2] - F[0, 2] * F[2, 0]
    cof[1, 2] = F[0, 1] * F[2, 0] - F[0, 0] * F[2, 1]
    cof[2, 0] = F[0, 1] * F[1, 2] - F[0, 2] * F[1, 1]
    cof[2, 1] = F[0, 2] * F[1, 0] - F[0, 0] * F[1, 2]
    cof[2, 2] = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    return F[0, 0] * cof[0, 0] + F[0, 1] * cof[0, 1] + F[0, 2] * cof[0, 2]


@numba.njit(cache=True, inline="always")
def add_spherical(F, pref, G, cof):
    """G -= p_ref J I (cof: scratch 3 x 3, left holding cof F)."""
    J = cofactor(F, cof)
    for i in range(3):
        G[i, i] -= pref * J


@numba.njit(cache=True, inline="always")
def add_spherical_tangent(F, pref, dG, cof):
    """dG -= p_ref I (x) cof F."""
    cofactor(F, cof)
    for i in range(3):
        for kc in range(3):
            for L in range(3):
                dG[i, i, kc, L] -= pref * cof[kc, L]


@numba.njit(cache=True, inline="always")
def add_active_stress(F, f0, ta, G):
    """G += T_a (F f0)(x)(F f0), the push-forward of S_a = T_a f0 (x) f0."""
    for i in range(3):
        fi = F[i, 0] * f0[0] + F[i, 1] * f0[1] + F[i, 2] * f0[2]
        for m in range(3):
            fm = F[m, 0] * f0[0] + F[m, 1] * f0[1] + F[m, 2] * f0[2]
            G[i, m] += ta * fi * fm


@numba.njit(cache=True, inline="always")
def add_active_tangent(F, f0, ta, dG):
    """dG += d/dF of T_a (F f0)(x)(F f0)."""
    for m in range(3):
        fm = F[m, 0] * f0[0] + F[m, 1] * f0[1] + F[m, 2] * f0[2]
        for i in range(3):
            for L in range(3):
                dG[i, m, i, L] += ta * f0[L] * fm
                dG[m, i, i, L] += ta * fm * f0[L]

