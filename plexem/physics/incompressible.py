"""Fully incompressible hyperelasticity in a displacement-pressure form, pointwise: the
formulation the condensed mixed loops (plexem.fem.mixed) integrate (paper eqs.
(3.3a), (3.3b), (3.3c); docs/model.md "Mechanics").

Field layout: components 0..2 the displacement u, component 3 the pressure p.
Kinematics: F = I + grad u, J = det F.  The law gives the Kirchhoff stress G = dPsi/dF F^T
(plexem.physics.hyperelasticity, relative to the rest state); the formulation adds the
pressure,

    Pi = G - p J I        (Kirchhoff),        P = Pi F^-T        (first Piola-Kirchhoff),

so p > 0 compresses.  With a test function N_a of the displacement, beta_a = F^-T grad N_a
(the spatial gradient of N_a) and P : grad(N_a e_i) = (Pi beta_a)_i.  The mass equation is
taken negated, r_p = -int (J - 1) q, so that the Jacobian of the pointwise u-p method is
symmetric; d(J - 1)/d u_(b,k) = J beta_(b,k) (dJ/dF = J F^-T).

Augmented Lagrangian (optional, gamma > 0): the stress sees the pressure p - gamma e_K, e_K
= (int_K (J - 1))/|K| the cell's mean volume change, which the P0 constraint makes zero at
every discrete solution.

Every function is inlined into the compiled loops; each one is one piece of the formula
above, evaluated with the loops' arrays (3 x 3 F, F^-1, G, Pi, P; dG[i, m, k, L] =
dG_im/dF_kL).
"""

import numba


@numba.njit(cache=True, inline="always")
def deformation_gradient(gu, F):
    """F = I + grad u, from the rows 0..2 of the solution gradient gu."""
    for i in range(3):
        for j in range(3):
            F[i, j] = gu[i, j] + (1.0 if i == j else 0.0)


@numba.njit(cache=True, inline="always")
def kinematics(gu, F, Finv):
    """F = I + grad u and F^-1; returns J = det F."""
    deformation_gradient(gu, F)
    J = (F[0, 0] * (F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1])
         - F[0, 1] * (F[1, 0] * F[2, 2] - F[1, 2] * F[2, 0])
         + F[0, 2] * (F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]))
    r = 1.0 / J
    Finv[0, 0] = (F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1]) * r
    Finv[0, 1] = (F[0, 2] * F[2, 1] - F[0, 1] * F[2, 2]) * r
    Finv[0, 2] = (F[0, 1] * F[1, 2] - F[0, 2] * F[1, 1]) * r
    Finv[1, 0] = (F[1, 2] * F[2, 0] - F[1, 0] * F[2, 2]) * r
    Finv[1, 1] = (F[0, 0] * F[2, 2] - F[0, 2] * F[2, 0]) * r
    Finv[1, 2] = (F[0, 2] * F[1, 0] - F[0, 0] * F[1, 2]) * r
    Finv[2, 0] = (F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]) * r
    Finv[2, 1] = (F[0, 1] * F[2, 0] - F[0, 0] * F[2, 1]) * r
    Finv[2, 2] = (F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]) * r
    return J


@numba.njit(cache=True, inline="always")
def spatial_gradient(Finv, d0, d1, d2, m):
    """Component m of beta = F^-T grad N, for a function N with material gradient
    grad N = (d0, d1, d2)."""
    return Finv[0, m] * d0 + Finv[1, m] * d1 + Finv[2, m] * d2


@numba.njit(cache=True, inline="always")
def total_stress(G, pj, Pi):
    """Pi = G - pj I, the Kirchhoff stress with the pressure, from the law's G and
    pj = p J (Pi may be G: in place)."""
    for i in range(3):
        for m in range(3):
            Pi[i, m] = G[i, m] - (pj if i == m else 0.0)


@numba.njit(cache=True, inline="always")
def first_piola(Pi, Finv, P):
    """P = Pi F^-T."""
    for i in range(3):
        for L in range(3):
            P[i, L] = Pi[i, 0] * Finv[L, 0] + Pi[i, 1] * Finv[L, 1] + Pi[i, 2] * Finv[L, 2]


@numba.njit(cache=True, inline="always")
def stress_derivative(dG, i, m, k, d0, d1, d2, pj, beta_k):
    """d Pi_im / d u_(b,k) for a trial function N_b with material gradient (d0, d1, d2) and
    beta_k = (F^-T grad N_b)_k: dG_im/dF_kL dN_b/dX_L - p J beta_k delta_im (pj = p J)."""
    t = dG[i, m, k, 0] * d0 + dG[i, m, k, 1] * d1 + dG[i, m, k, 2] * d2
    if i == m:
        t -= pj * beta_k
    return t


@numba.njit(cache=True, inline="always")
def piola_tangent(wb, dG, P, Finv, pj, i, k, out):
    """out[L] = sum_M (d P_iM / d F_kL) dN/dX_M for a test function N with wb = w F^-T grad N
    (w a quadrature weight): with dP_iM/dF_kL = dG_im/dF_kL F^-1_Mm - P_iL F^-1_Mk
    - p J F^-1_Mi F^-1_Lk,

        out[L] = sum_m wb_m dG[i, m, k, L] - wb_k P[i, L] - p J wb_i F^-1[L, k]

    (pj = p J).  The stiffness of the pair (N, N_b) is then sum_L out[L] dN_b/dX_L."""
    wk = wb[k]
    wi = pj * wb[i]
    for L in range(3):
        out[L] = (wb[0] * dG[i, 0, k, L] + wb[1] * dG[i, 1, k, L] + wb[2] * dG[i, 2, k, L]
                  - wk * P[i, L] - wi * Finv[L, k])


@numba.njit(cache=True, inline="always")
def constraint(J):
    """The volumetric constraint J - 1 = 0."""
    return J - 1.0


@numba.njit(cache=True, inline="always")
def constraint_derivative(J, beta_k):
    """d(J - 1)/d u_(b,k) = J beta_k, with beta_k = (F^-T grad N_b)_k (a weight w J gives
    that of w (J - 1))."""
    return J * beta_k


@numba.njit(cache=True, inline="always")
def augmented_shift(gamma, jint, vol):
    """gamma e_K, e_K = (int_K J - |K|)/|K| the mean of J - 1 over the cell (jint = int_K J,
    vol = |K|): what the augmented Lagrangian subtracts from the pressure."""
    return gamma * (jint - vol) / vol


@numba.njit(cache=True, inline="always")
def augmented_shift_derivative(gamma, vol):
    """d (augmented_shift) / d (int_K J) = gamma / |K|."""
    return gamma / vol
