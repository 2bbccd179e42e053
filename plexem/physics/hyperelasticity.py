"""Orthotropic active-strain hyperelasticity, pointwise: the Kirchhoff stress
G(u) = dPsi/dF F^T and its derivative dG/dF for any strain-energy law of
plexem.physics.materials (paper eqs. (2.10)-(2.14); MODEL.md "Kinematics", "Active strain",
"Passive law").

Active strain: F = F_E F_A with F_A = I + gf f0(x)f0 + gs s0(x)s0 + gn n0(x)n0, so the law sees
C_E = F_A^-T C F_A^-1, whose frame components are linear in C:

    c_k = A_k : C,   A_k = sym(e_i (x) e_j) / ((1 + g_i)(1 + g_j))   for (i, j) = ff, ss, nn,
                                                                  fs, fn, sn.
This reproduces MODEL.md's I1E = (1 - a_n) I1 + (a_n - a_f) I4f + (a_n - a_s) I4s (since
1 - a_i = 1/(1 + g_i)^2), I4fE, I4sE and I8fsE.  With psi_k = dPsi/dc_k and
psi_kl = d2Psi/dc_k dc_l (the law's job), and B_k = F A_k, H_k = B_k F^T:

    S = 2 sum_k psi_k A_k,   G = F S F^T = 2 sum_k psi_k H_k,
    dG_im/dF_kL = delta_ik (F S)_mL + (F S)_iL delta_mk + 4 sum_pq psi_pq (H_p)_im (B_q)_kL.

The reference state is made stress-free at p = 0: most laws (Holzapfel-Ogden's isotropic
term, neo-Hookean) have a spherical stress G(I) = p_ref I at rest, which the incompressible
pressure would otherwise have to carry.  The kernels use G - p_ref J I (adding
-p_ref (J - 1) to Psi, which under J = 1 changes nothing but the meaning of p: plexem's p is
the pressure relative to the rest state, the paper's minus p_ref).  ``reference_pressure``
computes p_ref for any law.

An active stress T_a (x) f0 (x) f0 (second Piola-Kirchhoff) may be added instead of or next
to the active strain: G_a = T_a (F f0) (x) (F f0).

``KERNEL_TEMPLATE`` is the source of the pointwise kernels of the three-field loop
(plexem.fem.mixed), specialised per law by plexem.fem.codegen so numba's cache works.
"""

import math

import numba
import numpy as np

try:  # numba's extension internals, for scratch_view (a fallback below if they move)
    from numba.core import cgutils, types
    from numba.core.imputils import impl_ret_borrowed
    from numba.extending import intrinsic
    from numba.np.arrayobj import make_array, populate_array
except ImportError:  # pragma: no cover
    intrinsic = None

# Layout of the constants array of the mechanics kernels.
# K_AUGMENTED: the augmented-Lagrangian coefficient of the two-field loop (plexem.fem.mixed),
# read by the loop, not by these kernels.
K_ACTIVE_STRAIN, K_GAMMA0, K_K0, K_ACTIVE_STRESS, K_P_REF, K_AUGMENTED, K_MATERIAL = range(7)
# Layout of the per-point auxiliary array: xi, then the frame (f0, s0, n0: 9).
A_XI, A_FRAME, NAUX = 0, 1, 10
# (i, j) frame pairs of the six components c_k.
PAIRS = np.array([[0, 0], [1, 1], [2, 2], [0, 1], [0, 2], [1, 2]], dtype=np.int64)
WORK_SIZE = 320


def _scratch_view(typingctx, buf, start, shape):
    """buf[start:start + prod(shape)] as a C-contiguous array of ``shape`` (a tuple of
    ints), sharing buf's memory: the kernels' views into their ``work`` scratch.  numba's
    ``reshape`` validates its argument at run time, 35-70 ns a call, and the kernels made 12
    such views per quadrature point (half the time of the Holzapfel-Ogden tangent,
    scaling/README.md, "Session 6"); this one is free.  No bounds check: the layouts of
    KERNEL_TEMPLATE stay within WORK_SIZE."""
    if not (isinstance(buf, types.Array) and buf.ndim == 1 and buf.layout == "C"
            and isinstance(start, types.Integer) and isinstance(shape, types.UniTuple)
            and isinstance(shape.dtype, types.Integer)):
        return None
    ndim = shape.count
    view_type = types.Array(buf.dtype, ndim, "C")

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, value=args[0])
        dims = [context.cast(builder, d, sig.args[2].dtype, types.intp)
                for d in cgutils.unpack_tuple(builder, args[2], ndim)]
        itemsize = context.get_constant(
            types.intp, context.get_abi_sizeof(context.get_data_type(buf.dtype)))
        strides = [None] * ndim
        stride = itemsize
        for d in range(ndim - 1, -1, -1):
            strides[d] = stride
            stride = builder.mul(stride, dims[d])
        offset = context.cast(builder, args[1], sig.args[1], types.intp)
        view = make_array(view_type)(context, builder)
        populate_array(view, data=builder.gep(src.data, [offset]), shape=dims, strides=strides,
                       itemsize=itemsize, meminfo=src.meminfo, parent=src.parent)
        return impl_ret_borrowed(context, builder, view_type, view._getvalue())

    return view_type(buf, start, shape), codegen


if intrinsic is not None:
    scratch_view = intrinsic(_scratch_view)
else:  # pragma: no cover
    @numba.njit(cache=True, inline="always")
    def scratch_view(buf, start, shape):
        size = 1
        for d in shape:
            size *= d
        return buf[start:start + size].reshape(shape)


@numba.njit(cache=True, inline="always")
def material_frame(a, frame):
    """Orthonormal frame rows (f0, s0, n0 = f0 x s0) from the (possibly interpolated,
    hence not exactly orthonormal) f0 and s0 in a[0:6], by Gram-Schmidt."""
    nf = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    for i in range(3):
        frame[0, i] = a[i] / nf
    d = frame[0, 0] * a[3] + frame[0, 1] * a[4] + frame[0, 2] * a[5]
    for i in range(3):
        frame[1, i] = a[3 + i] - d * frame[0, i]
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
def structural_tensors(frame, g, A):
    """A[k] = sym(e_i (x) e_j) / (g_i g_j) for the pairs (i, j) of PAIRS."""
    for kk in range(6):
        i = PAIRS[kk, 0]
        j = PAIRS[kk, 1]
        s = 0.5 / (g[i] * g[j])
        for r in range(3):
            for t in range(3):
                A[kk, r, t] = s * (frame[i, r] * frame[j, t] + frame[j, r] * frame[i, t])


@numba.njit(cache=True, inline="always")
def elastic_components(F, A, c):
    """c_k = A_k : C with C = F^T F."""
    for kk in range(6):
        s = 0.0
        for r in range(3):
            for t in range(3):
                crt = F[0, r] * F[0, t] + F[1, r] * F[1, t] + F[2, r] * F[2, t]
                s += A[kk, r, t] * crt
        c[kk] = s


@numba.njit(cache=True, inline="always")
def kirchhoff_stress(F, A, dpsi, B, G):
    """B_k = F A_k and G = 2 sum_k psi_k B_k F^T."""
    for kk in range(6):
        for i in range(3):
            for t in range(3):
                B[kk, i, t] = F[i, 0] * A[kk, 0, t] + F[i, 1] * A[kk, 1, t] + F[i, 2] * A[kk, 2, t]
    for i in range(3):
        for m in range(3):
            s = 0.0
            for kk in range(6):
                s += dpsi[kk] * (B[kk, i, 0] * F[m, 0] + B[kk, i, 1] * F[m, 1]
                                 + B[kk, i, 2] * F[m, 2])
            G[i, m] = 2.0 * s


@numba.njit(cache=True, inline="always")
def kirchhoff_tangent(F, dpsi, d2psi, B, H, FS, DB, dG):
    """dG_im/dF_kL (module doc) from B_k = F A_k (kirchhoff_stress computes it); H, FS and
    DB (6 x 3 x 3) are scratch."""
    for i in range(3):
        for t in range(3):
            s = 0.0
            for kk in range(6):
                s += dpsi[kk] * B[kk, i, t]
            FS[i, t] = 2.0 * s
    for kk in range(6):
        for i in range(3):
            for m in range(3):
                H[kk, i, m] = B[kk, i, 0] * F[m, 0] + B[kk, i, 1] * F[m, 1] + B[kk, i, 2] * F[m, 2]
    # DB[p] = sum_q psi_pq B_q first (6 x 6 x 9), then the rank-6 sum: O(6 * 9 * 15), and
    # dG is symmetric in (i, m) because G is.
    for p in range(6):
        for kc in range(3):
            for L in range(3):
                t = 0.0
                for q in range(6):
                    t += d2psi[p, q] * B[q, kc, L]
                DB[p, kc, L] = 4.0 * t
    for i in range(3):
        for m in range(i, 3):
            for kc in range(3):
                for L in range(3):
                    v = 0.0
                    for p in range(6):
                        v += H[p, i, m] * DB[p, kc, L]
                    if i == kc:
                        v += FS[m, L]
                    if m == kc:
                        v += FS[i, L]
                    dG[i, m, kc, L] = v
                    dG[m, i, kc, L] = v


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


KERNEL_TEMPLATE = r'''
import numba
from plexem.physics.hyperelasticity import (A_FRAME, A_XI, K_ACTIVE_STRESS, K_MATERIAL,
                                            active_strain_factors, add_active_stress,
                                            add_active_tangent, elastic_components,
                                            K_P_REF, add_spherical, add_spherical_tangent,
                                            kirchhoff_stress,
                                            kirchhoff_tangent, material_frame,
                                            scratch_view, structural_tensors, WORK_SIZE)


@numba.njit(cache=True, inline="always")
def _stress(F, a, k, G, work):
    if work.shape[0] < WORK_SIZE:  # the scratch views below are unchecked
        raise ValueError("work: an array of WORK_SIZE numbers expected")
    frame = scratch_view(work, 0, (3, 3))
    A = scratch_view(work, 9, (6, 3, 3))
    B = scratch_view(work, 63, (6, 3, 3))
    c = work[180:186]
    dpsi = work[186:192]
    d2psi = scratch_view(work, 192, (6, 6))
    g = work[228:231]
    material_frame(a[A_FRAME:A_FRAME + 6], frame)
    xi = a[A_XI]
    active_strain_factors(xi, k, g)
    structural_tensors(frame, g, A)
    elastic_components(F, A, c)
    material_energy(c, k[K_MATERIAL:], dpsi, d2psi)
    kirchhoff_stress(F, A, dpsi, B, G)
    # Active stress T_a = -scale * xi (xi < 0 in contraction), along the reference fibre.
    ta = -k[K_ACTIVE_STRESS] * xi
    if ta != 0.0:
        add_active_stress(F, frame[0], ta, G)
    if k[K_P_REF] != 0.0:
        add_spherical(F, k[K_P_REF], G, scratch_view(work, 231, (3, 3)))
    return ta


@numba.njit(cache=True)
def stress_residual(F, a, x, k, G, work):
    # G(u) = dPsi/dF F^T at one point.
    _stress(F, a, k, G, work)


@numba.njit(cache=True)
def stress_jacobian(F, a, x, k, G, dG, work):
    # G(u) and dG/dF at one point.
    ta = _stress(F, a, k, G, work)
    frame = scratch_view(work, 0, (3, 3))
    B = scratch_view(work, 63, (6, 3, 3))
    H = scratch_view(work, 117, (6, 3, 3))
    FS = scratch_view(work, 171, (3, 3))
    dpsi = work[186:192]
    d2psi = scratch_view(work, 192, (6, 6))
    kirchhoff_tangent(F, dpsi, d2psi, B, H, FS, scratch_view(work, 240, (6, 3, 3)), dG)
    if ta != 0.0:
        add_active_tangent(F, frame[0], ta, dG)
    if k[K_P_REF] != 0.0:
        add_spherical_tangent(F, k[K_P_REF], dG, scratch_view(work, 231, (3, 3)))
'''
