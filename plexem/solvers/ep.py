"""The thermo-electric monodomain solver: the cell model's states (v, n, xi for the paper's
model) on Q1 nodes, advanced by PETSc TS ARKIMEX.

Semi-discrete system (paper eqs. (3.3d)-(3.3f); docs/model.md "Electrophysiology"):

    M dv/dt + K(v, F) v = M (f(v, n)/tau_v(T) + I_ext)      consistent mass M for v
    dn/dt  = g(v, n)/tau_n(T),   dxi/dt = l(xi, n)/tau_xi(T)   (lumped mass, nodal)

written as TS's F(t, U, Udot) = G(t, U) with
    F = [M vdot + K(v, F) v ; ndot ; xidot]   (I-function: the stiff diffusion, Newton)
    G = nodal reactions and stimulus          (RHS function: explicit)
The reactions come from an ionic model (plexem.physics.cell_model: the paper's Karma model
with cell shortening by default) and are evaluated at the nodes (the "ionic current
interpolation" of openCARP / CARP): with a mass matrix in F, PETSc's ARKIMEX needs G in
Udot units, and nodal G makes M (Udot - G) + K U = 0 the consistent Galerkin scheme with an
interpolated reaction.  The paper integrates f(v_h) at quadrature points instead; the two
differ by O(h^2).

The default ARKIMEX type "ars111" is exactly the paper's scheme, one implicit solve per
step: backward Euler for the diffusion at t + dt, forward Euler for the reactions at t.
plexem registers it (plexem.petsc.register_imex_euler).  PETSc's "1bee" is not that scheme:
it takes a full backward Euler step (for its error estimate) and then two IMEX half steps,
three implicit solves per step.  PETSc's ARKIMEX schemes whose explicit first stage slope is
used later (2c, 2d, 3, 4, 5, a2, ...) assume an identity mass (F = Udot + f(U)); they need
``-ep_mass lumped``, which divides the v rows by the lumped mass (F = Udot + M_L^-1 K v).
With the consistent mass only ars111, 1bee, l2 and ars122 are consistent; others are refused.

The diffusion.  plexem.physics.diffusion writes the law once, split as
D(v, F) = D(0, F) + s(v) N(F) with N(F) = J C^-1 and s(v) = D1 v + D2 v^2.  Only v
diffuses: the v operators live on a scalar Q1 space (27 nonzeros per row): the mass M, the
v-independent stiffness K0 = K(D(0, F)) and the exact v-block Jacobian J_v.  K0 and the
per-point tensors P = w det J invJ N(F) invJ^T (six numbers per Gauss point) are computed
from F at the Gauss points (per cell or per point) by one compiled loop, at construction
and by ``set_deformation``.  The residual is M vdot + K0 v + R1(v) with
R1(v) = int s(v) N(F) grad v . grad w, integrated at the same Gauss points as the generic
form by a compiled loop over P, sum-factorised over the tensor-product Q1 basis and Gauss
rule; with D1 = D2 = 0 the residual is two MatMults.  The v-block Jacobian
shift M + K0 + dR1/dv is assembled by a compiled loop straight into the CSR values (rows
owned by other ranks through MatSetValuesLocal); -ep_jacobian_assembly generic uses the
generic Form of plexem.physics.monodomain instead.  Both equal the generic assembly to
round-off (tests/test_ep.py).  The TS Jacobian is an AIJ matrix over (v, n, xi) with exactly
the sparsity it needs (v rows couple to v columns only, n and xi rows are diagonal), not the
full 3 x 3 blocks of DMCreateMatrix.

PETSc's ARKIMEX makes two calls per ars111 step whose results have weight zero in the
scheme: the I-function at the explicit first stage (t_n, U_n, Udot = 0), stored as that
stage's slope, which At[1, 0] = bt[0] = 0 never use, and the RHS G at the last stage
(t_n + dt, U_n+1), which b[1] = 0 and the absence of a later stage never use.  While
``run`` steps an ars111 TS the callbacks recognise them by their time (t_n, resp.
t_n + dt, against TSGetTime = t_n) and return zeros: the step is bitwise unchanged
(tests/test_ep.py) and costs two evaluations less.  Newton starts from the explicit Euler
predictor U_n + dt G(t_n, U_n) (ars111; -ep_initial_guess previous keeps PETSc's U_n).

Jacobian reuse.  The solver, not PETSc, decides when the I-Jacobian (and with it the
preconditioner) is rebuilt, so that the decision is part of its state (checkpoint_state):
it reads -ep_snes_lag_jacobian N and -ep_snes_lag_jacobian_persists, sets PETSc's own lag
to 1, and rebuilds in the I-Jacobian callback at every N-th Newton iteration (counted
across steps with ..._persists, else from the first iteration of each step; N = -1 or -2:
only when forced), and whenever forced: by ``refresh_jacobian``, by a new deformation
(``set_deformation``), by a new dt in ``run``.  Otherwise the callback leaves the matrix
untouched, and PETSc's PCSetUp, seeing an unchanged matrix state, keeps the preconditioner.
The residual is always exact, so the |F|_inf test stays honest.

Options (prefix ep_, plus PETSc's own -ep_ts_*, -ep_snes_*, -ep_ksp_*, -ep_pc_*):
  -ep_mass consistent|lumped       mass of v in the I-function
  -ep_snes_linf_atol 1e-7          Newton stops when |F|_inf < atol (the paper's test); 0
                                   leaves PETSc's default tests
  -ep_snes_lag_jacobian N, -ep_snes_lag_jacobian_persists   Jacobian reuse (above)
  -ep_initial_guess explicit|previous   Newton's start (ars111): predictor or U_n
  -ep_jacobian_assembly compiled|generic  how J_v is assembled (consistent mass)
"""

import numba
import numpy as np
from mpi4py import MPI

from plexem import options
from plexem.fem.assembly import Aux, Form, insertion_map
from plexem.fem.reference import XI_NODES, gauss_1d
from plexem.fem.space import Field, FunctionSpace
from plexem.fem.standard import mass_first_jacobian, unit_source_first
from plexem.petsc import (
    CSRArrays,
    aij_blocks,
    init,
    register_imex_euler,
    snes_set_lag_jacobian,
)
from plexem.physics import monodomain
from plexem.physics.cell_model import KARMA_ACTIVATION
from plexem.physics.diffusion import (
    DIFFUSION,
    is_nonlinear,
    rest_tensor,
    self_diffusion,
    self_diffusion_slope,
)
from plexem.physics.diffusion import constants as diffusion_constants
from plexem.solvers.nonlinear import SolverDivergedError, snes_reason_name

PETSc = init()

# PETSc log events (-log_view, scaling/bench_ep.py): where an EP step spends its time.
EVENTS = {name: PETSc.Log.Event(name) for name in ("EPIFunction", "EPIJacobian", "EPReaction")}
# The ARKIMEX types consistent with a non-identity mass in F; the others reuse the slope of
# their explicit first stage, which assumes F = Udot + f(U).
CONSISTENT_MASS_TYPES = ("ars111", "1bee", "l2", "ars122")


def parameter_values(pset):
    """{name: value} of a ParameterSet from its -<prefix><name> options."""
    return {n: options.get_real(pset.prefix + n, pset.defaults[n]) for n in pset.names}


# -- compiled loops ---------------------------------------------------------------------------
@numba.njit(cache=True)
def _fibres_at_points(phi, cell_vertices, nodal, out):
    """out[c, q] = sum_b phi_b(x_q) f0[vertex b of c]: nodal fibres at the Gauss points, as
    the generic loops interpolate them (not renormalised)."""
    for c in range(out.shape[0]):
        for q in range(out.shape[1]):
            for k in range(3):
                s = 0.0
                for b in range(8):
                    s += phi[q, b] * nodal[cell_vertices[c, b], k]
                out[c, q, k] = s


@numba.njit(inline="always")
def _congruence(g, A, w):
    """w g A g^T for a symmetric A, both as 6-tuples (xx, yy, zz, xy, xz, yz); g = invJ at
    the point (physical gradients are g^T times the reference ones)."""
    xx, yy, zz, xy, xz, yz = A
    t00 = g[0, 0] * xx + g[0, 1] * xy + g[0, 2] * xz  # T = g A
    t01 = g[0, 0] * xy + g[0, 1] * yy + g[0, 2] * yz
    t02 = g[0, 0] * xz + g[0, 1] * yz + g[0, 2] * zz
    t10 = g[1, 0] * xx + g[1, 1] * xy + g[1, 2] * xz
    t11 = g[1, 0] * xy + g[1, 1] * yy + g[1, 2] * yz
    t12 = g[1, 0] * xz + g[1, 1] * yz + g[1, 2] * zz
    t20 = g[2, 0] * xx + g[2, 1] * xy + g[2, 2] * xz
    t21 = g[2, 0] * xy + g[2, 1] * yy + g[2, 2] * yz
    t22 = g[2, 0] * xz + g[2, 1] * yz + g[2, 2] * zz
    return (w * (t00 * g[0, 0] + t01 * g[0, 1] + t02 * g[0, 2]),
            w * (t10 * g[1, 0] + t11 * g[1, 1] + t12 * g[1, 2]),
            w * (t20 * g[2, 0] + t21 * g[2, 1] + t22 * g[2, 2]),
            w * (t00 * g[1, 0] + t01 * g[1, 1] + t02 * g[1, 2]),
            w * (t00 * g[2, 0] + t01 * g[2, 1] + t02 * g[2, 2]),
            w * (t10 * g[2, 0] + t11 * g[2, 1] + t12 * g[2, 2]))


@numba.njit(inline="always")
def _scatter(c, ke, pos, ad, ao, ghost_vals, gk):
    """Adds cell c's element matrix ke (8 x 8) into the CSR values through its row of the
    insertion map (plexem.fem.assembly.insertion_map): pos[c, 8 i + j] >= 0 in ad,
    -(k + 2) at k in ao, -1 for a row owned by another rank (the v space has no
    constraints).  A cell with such rows copies them to ghost_vals[gk] (its other rows
    zero) and returns gk + 1, else gk."""
    ghost = False
    for i in range(8):
        for j in range(8):
            k = pos[c, 8 * i + j]
            if k >= 0:
                ad[k] += ke[i, j]
            elif k == -1:
                ghost = True
            else:
                ao[-k - 2] += ke[i, j]
    if not ghost:
        return gk
    for i in range(8):
        mine = pos[c, 8 * i] != -1
        for j in range(8):
            ghost_vals[gk, i, j] = 0.0 if mine else ke[i, j]
    return gk + 1


@numba.njit(cache=True, fastmath=True)
def _deformation_operators(cell_dofs, tab, invj, wdet, F, fibre, k, ptens, pos, ad, ao,
                           ghost_vals):
    """From F at the Gauss points: adds K0 = int D(0, F) grad phi_j . grad phi_i
    (plexem.physics.diffusion.rest_tensor) into the CSR values ad / ao (see _scatter), and,
    if ptens has rows, sets ptens[c, q] = w det J invJ N(F) invJ^T, the tensor of the
    v-dependent part s(v) N(F) (_nonlinear_residual, _nonlinear_jacobian).

    F (ncells, 1 or nq, 9) row-major and fibre (ncells, 1 or nq, 3): per cell or per point;
    tab[q] = (phi, d phi / d xi_0, d phi / d xi_1, d phi / d xi_2) at point q."""
    nc = cell_dofs.shape[0]
    nq = tab.shape[0]
    point_f = F.shape[1] > 1
    point_fib = fibre.shape[1] > 1
    want = ptens.shape[0] > 0
    ke = np.empty((8, 8))
    pg = np.empty((8, 3))
    gk = 0
    for c in range(nc):
        for i in range(8):
            for j in range(8):
                ke[i, j] = 0.0
        for q in range(nq):
            D, N, _ = rest_tensor(F[c, q if point_f else 0], fibre[c, q if point_fib else 0], k)
            g = invj[c, q]
            w = wdet[c, q]
            if want:
                pn = _congruence(g, N, w)
                for s in range(6):
                    ptens[c, q, s] = pn[s]
            p0, p1, p2, p3, p4, p5 = _congruence(g, D, w)
            t = tab[q]
            for j in range(8):
                pg[j, 0] = p0 * t[1, j] + p3 * t[2, j] + p4 * t[3, j]
                pg[j, 1] = p3 * t[1, j] + p1 * t[2, j] + p5 * t[3, j]
                pg[j, 2] = p4 * t[1, j] + p5 * t[2, j] + p2 * t[3, j]
            for i in range(8):
                b0, b1, b2 = t[1, i], t[2, i], t[3, i]
                for j in range(8):
                    ke[i, j] += b0 * pg[j, 0] + b1 * pg[j, 1] + b2 * pg[j, 2]
        gk = _scatter(c, ke, pos, ad, ao, ghost_vals, gk)


@numba.njit(inline="always")
def _line(bd, u0, u1):
    """The 1D linear interpolant of nodal values (u0, u1) at the two Gauss points, and its
    (constant) derivative; bd = (b[0, 0], b[0, 1], b[1, 0], b[1, 1], d[0], d[1]) with
    b[p, a] = phi_a(x_p), d[a] = phi_a'."""
    return bd[0] * u0 + bd[1] * u1, bd[2] * u0 + bd[3] * u1, bd[4] * u0 + bd[5] * u1


@numba.njit(inline="always")
def _line_t(bd, w0, w1, wd):
    """The transpose of _line: weights at the two points and on the derivative -> nodes."""
    return bd[0] * w0 + bd[2] * w1 + bd[4] * wd, bd[1] * w0 + bd[3] * w1 + bd[5] * wd


@numba.njit(cache=True, fastmath=True)
def _nonlinear_residual(cell_dofs, lex, bd, ptens, k, vloc, rloc):
    """rloc += int s(v) (N(F) grad v) . grad w over every cell (Q1, scalar) on the
    2 x 2 x 2 Gauss rule, s = plexem.physics.diffusion.self_diffusion, by sum
    factorisation: Q1 and the rule are tensor products, so v and its reference gradient at
    the 8 points come from 1D interpolation along x, y, z (_line), and d phi / d xi_k does
    not vary along xi_k, so each flux component is summed along its own direction before
    the transposed passes (_line_t).  Same integral as the direct 8 x 8 tabulation (to
    round-off), half the work.

    lex[a + 2 b + 4 c]: the cell's node at reference corner (a, b, c); Gauss point
    p + 2 q + 4 r sits at (x_p, x_q, x_r) (plexem.fem.reference.gauss_hex); ptens: the
    per-point tensors of _deformation_operators; k: the diffusion constants."""
    nc = cell_dofs.shape[0]
    u = np.empty(8)   # nodal values (lexicographic), then the cell's residual
    vq = np.empty(8)  # v at the points
    gx = np.empty(4)  # d v / d xi_0 at (q, r) as q + 2 r; gy at (p, r): p + 2 r; gz: p + 2 q
    gy = np.empty(4)
    gz = np.empty(4)
    sx = np.empty(4)  # flux components summed along their direction, indexed as gx, gy, gz
    sy = np.empty(4)
    sz = np.empty(4)
    for cell in range(nc):
        dofs = cell_dofs[cell]
        for i in range(8):
            u[i] = vloc[dofs[lex[i]]]
        for c in range(2):  # x-lines of the face z = c, then y-lines of their results
            x00, x10, xd0 = _line(bd, u[4 * c], u[4 * c + 1])
            x01, x11, xd1 = _line(bd, u[4 * c + 2], u[4 * c + 3])
            y00, y01, yd0 = _line(bd, x00, x01)
            y10, y11, yd1 = _line(bd, x10, x11)
            z0, z1, _ = _line(bd, xd0, xd1)
            if c == 0:
                a00, a10, a01, a11, ay0, ay1, az0, az1 = y00, y10, y01, y11, yd0, yd1, z0, z1
            else:  # z-lines between the two faces
                for i, (lo, hi) in enumerate(((a00, y00), (a10, y10), (a01, y01), (a11, y11))):
                    vq[i], vq[4 + i], gz[i] = _line(bd, lo, hi)
                gy[0], gy[2], _ = _line(bd, ay0, yd0)
                gy[1], gy[3], _ = _line(bd, ay1, yd1)
                gx[0], gx[2], _ = _line(bd, az0, z0)
                gx[1], gx[3], _ = _line(bd, az1, z1)
        for i in range(4):
            sx[i] = 0.0
            sy[i] = 0.0
            sz[i] = 0.0
        pt = ptens[cell]
        for i in range(8):
            p, q, r = i & 1, (i >> 1) & 1, i >> 2
            g0, g1, g2 = gx[q + 2 * r], gy[p + 2 * r], gz[p + 2 * q]
            a = self_diffusion(vq[i], k)
            sx[q + 2 * r] += a * (pt[i, 0] * g0 + pt[i, 3] * g1 + pt[i, 4] * g2)
            sy[p + 2 * r] += a * (pt[i, 3] * g0 + pt[i, 1] * g1 + pt[i, 5] * g2)
            sz[p + 2 * q] += a * (pt[i, 4] * g0 + pt[i, 5] * g1 + pt[i, 2] * g2)
        for c in range(2):  # transposed z-lines onto the face z = c, then y- and x-lines
            bz0, bz1, dz = bd[c], bd[2 + c], bd[4 + c]
            w0, w1 = _line_t(bd, dz * sz[0], dz * sz[2], bz0 * sy[0] + bz1 * sy[2])
            v0, v1 = _line_t(bd, dz * sz[1], dz * sz[3], bz0 * sy[1] + bz1 * sy[3])
            e0, e1 = _line_t(bd, bz0 * sx[0] + bz1 * sx[2], bz0 * sx[1] + bz1 * sx[3], 0.0)
            u[4 * c], u[4 * c + 1] = _line_t(bd, w0, v0, e0)
            u[4 * c + 2], u[4 * c + 3] = _line_t(bd, w1, v1, e1)
        for i in range(8):
            rloc[dofs[lex[i]]] += u[i]


@numba.njit(cache=True, fastmath=True)
def _nonlinear_jacobian(cell_dofs, tab, ptens, k, vloc, pos, ad, ao, ghost_vals):
    """Adds the Jacobian of _nonlinear_residual, int s(v) P grad phi_j . grad phi_i +
    s'(v) phi_j P grad v . grad phi_i (s, s' of plexem.physics.diffusion), into the CSR
    values ad / ao at pos (ghost rows to ghost_vals, see _scatter)."""
    nc = cell_dofs.shape[0]
    nq = tab.shape[0]
    ve = np.empty(8)
    ke = np.empty((8, 8))
    pg = np.empty((8, 3))
    gk = 0
    for c in range(nc):
        for i in range(8):
            ve[i] = vloc[cell_dofs[c, i]]
            for j in range(8):
                ke[i, j] = 0.0
        for q in range(nq):
            t = tab[q]
            vq = 0.0
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
            for i in range(8):
                vq += t[0, i] * ve[i]
                g0 += t[1, i] * ve[i]
                g1 += t[2, i] * ve[i]
                g2 += t[3, i] * ve[i]
            a = self_diffusion(vq, k)
            da = self_diffusion_slope(vq, k)
            p0, p1, p2 = ptens[c, q, 0], ptens[c, q, 1], ptens[c, q, 2]
            p3, p4, p5 = ptens[c, q, 3], ptens[c, q, 4], ptens[c, q, 5]
            s0 = da * (p0 * g0 + p3 * g1 + p4 * g2)
            s1 = da * (p3 * g0 + p1 * g1 + p5 * g2)
            s2 = da * (p4 * g0 + p5 * g1 + p2 * g2)
            for j in range(8):
                pg[j, 0] = a * (p0 * t[1, j] + p3 * t[2, j] + p4 * t[3, j])
                pg[j, 1] = a * (p3 * t[1, j] + p1 * t[2, j] + p5 * t[3, j])
                pg[j, 2] = a * (p4 * t[1, j] + p5 * t[2, j] + p2 * t[3, j])
            for i in range(8):
                b0, b1, b2 = t[1, i], t[2, i], t[3, i]
                gi = b0 * s0 + b1 * s1 + b2 * s2
                for j in range(8):
                    ke[i, j] += b0 * pg[j, 0] + b1 * pg[j, 1] + b2 * pg[j, 2] + gi * t[0, j]
        gk = _scatter(c, ke, pos, ad, ao, ghost_vals, gk)


def _sum_factorisation_tables(quadrature):
    """(lex, bd) of _nonlinear_residual for the 2-point tensor Gauss rule on the Q1 hex."""
    if quadrature.order != 2:
        raise ValueError(f"the EP residual loop needs the 2-point Gauss rule, got "
                         f"{quadrature.order} points per direction")
    corners = (XI_NODES + 1) / 2  # 0 or 1 per direction
    lex = np.argsort(corners @ np.array([1, 2, 4])).astype(np.int64)
    x = gauss_1d(2)[0]
    assert np.allclose(quadrature.points, [[x[k & 1], x[(k >> 1) & 1], x[k >> 2]]
                                           for k in range(8)]), "unexpected Gauss point order"
    b = (1 + x[:, None] * np.array([-1.0, 1.0])) / 2  # b[p, a] = phi_a(x_p) in 1D
    return lex, (b[0, 0], b[0, 1], b[1, 0], b[1, 1], -0.5, 0.5)


class EPSolver:
    """TS ARKIMEX for the cell model's states on a mesh; fields exposed as arrays for the
    coupling.

    ``temperature``: nodal array (local vertices) in degC.  ``pulses``: stimulus Pulses.
    ``model``: a plexem.physics.cell_model.IonicModel (default KARMA_ACTIVATION, whose
    parameters are ``karma`` and ``activation``, {name: value} each; another model takes
    ``parameters``, one such dict per parameter set).  ``fibres``: f0 per cell (ncells x 3)
    or per vertex (nverts x 3), default x.  ``deformation``: F per cell (ncells x 9) or per
    quadrature point (ncells x nq x 9), default identity; ``set_deformation`` replaces it
    (same shape) between steps or from the post-step hook.
    Matrices: ``mass`` (consistent mass of v, scalar space ``vspace``), ``stiffness`` (K0),
    ``jacobian`` (the TS I-Jacobian over the states).
    """

    def __init__(self, mesh, temperature, pulses=(), karma=None, activation=None,
                 diffusion=None, fibres=None, deformation=None, prefix="ep_", reactions=True,
                 model=None, parameters=None):
        self.mesh = mesh
        self.reactions = bool(reactions)
        self.prefix = prefix
        options.register_prefix(prefix)
        self.model = model or KARMA_ACTIVATION
        if self.model is KARMA_ACTIVATION and parameters is None:
            parameters = [karma, activation]
        elif karma is not None or activation is not None:
            raise ValueError("karma= and activation= set the default model's parameters; "
                             "give another model's as parameters=")
        self.cell_constants = self.model.constants(parameters)
        self.nstates = self.model.nstates
        self.space = FunctionSpace(mesh, [Field(f, "Q1", 1) for f in self.model.states],
                                   name="ep")
        self.vspace = FunctionSpace(mesh, [Field(self.model.states[0], "Q1", 1)], name="ep_v")
        kd = diffusion_constants(diffusion or DIFFUSION.defaults)
        self.constants = np.concatenate([kd, [0.0, 1.0]])  # SHIFT, MASS (monodomain.py)
        self.nonlinear = is_nonlinear(kd)
        self.mass_mode = options.get_string(prefix + "mass", "consistent",
                                            choices=("consistent", "lumped"))
        self.linf_atol = options.get_real(prefix + "snes_linf_atol", 1e-7, nonnegative=True)
        self.jacobian_assembly = options.get_string(prefix + "jacobian_assembly", "compiled",
                                                    choices=("compiled", "generic"))
        self._build_aux(fibres, deformation)
        # The exact v-block Jacobian (generic compiled assembly of the monodomain kernels).
        self.form = Form(self.vspace, monodomain.residual, monodomain.jacobian,
                         constants=self.constants, aux=self.aux)
        q = self.form.quadrature
        self._tab = np.ascontiguousarray(np.concatenate(
            [q.phi[:, None, :], q.dphi.transpose(0, 2, 1)], axis=1))
        self._lex, self._line_tables = _sum_factorisation_tables(q)
        self._owned_layout()
        temperature = np.asarray(temperature, dtype=float)
        if temperature.shape != (mesh.num_vertices,) or not np.all(np.isfinite(temperature)):
            raise ValueError("temperature must be a finite value per local vertex")
        self.temperature = temperature
        self.temperature_owned = np.ascontiguousarray(temperature[self.owned_vertices])
        self._rates = self.model.rates(self.temperature_owned, self.cell_constants)
        self.pulses = list(pulses)
        self.pulse_masks = [np.ascontiguousarray(p.mask(mesh)[self.owned_vertices])
                            for p in self.pulses]
        self._v = self.vspace.create_global_vec()
        self._vdot = self._v.duplicate()
        self._kv = self._v.duplicate()
        self._fv = self._v.duplicate()
        self._rv = self._v.duplicate()
        self._vloc = self.vspace.create_local_vec()
        self._rloc = self.vspace.create_local_vec()
        self.stiffness = None
        self._pos = None
        self._expand_map = None
        self._build_mass()
        self._build_stiffness()
        self._build_jacobian()
        self._build_ts()
        self.state = self.space.create_global_vec()
        self.state.zeroEntries()
        self.state.getArray().reshape(-1, self.nstates)[:] = self.model.initial_state()
        self.newton_its = []
        self.ksp_its = []
        # Jacobian reuse (module doc): whether one was built, at which v (owned values),
        # shift and run dt, how many Newton iterations used it, and a pending rebuild.
        self._jacobian_built = False
        self._jacobian_v = np.zeros(len(self.owned_vertices))
        self._jacobian_shift = 0.0
        self._jacobian_dt = None
        self._jacobian_age = 0
        self._jacobian_refresh = False
        self.jacobian_builds = 0
        self._run_dt = None

    # -- set-up -----------------------------------------------------------------------------
    def _build_aux(self, fibres, deformation):
        mesh = self.mesh
        nq = self.vspace.quadrature.points.shape[0]
        if fibres is None:
            fibres = np.tile([1.0, 0.0, 0.0], (mesh.num_cells, 1))
        fibres = np.array(fibres, dtype=float)
        if deformation is None:
            deformation = np.tile(np.eye(3).ravel(), (mesh.num_cells, 1))
        deformation = np.array(deformation, dtype=float)  # a copy: set_deformation writes it
        nodal = fibres if fibres.shape == (mesh.num_vertices, 3) else None
        cell = []
        if nodal is None:
            if fibres.shape != (mesh.num_cells, 3):
                raise ValueError(f"fibres must be (ncells, 3) or (nverts, 3), got "
                                 f"{fibres.shape}")
            cell.append(fibres)
            self._fibre_points = np.ascontiguousarray(fibres[:, None, :])
        else:
            self._fibre_points = np.empty((mesh.num_cells, nq, 3))
            _fibres_at_points(self.vspace.quadrature.phi, mesh.cell_vertices, nodal,
                              self._fibre_points)
        point = None
        if deformation.shape == (mesh.num_cells, 9):
            cell.append(deformation)
        elif deformation.shape == (mesh.num_cells, nq, 9):
            point = deformation
        else:
            raise ValueError(f"deformation must be (ncells, 9) or (ncells, {nq}, 9), got "
                             f"{deformation.shape}")
        self._deformation_per_point = point is not None
        self.aux = Aux(mesh, nq, nodal=nodal, cell=np.hstack(cell) if cell else None,
                       point=point)

    def _deformation_points(self):
        """F as (ncells, 1 or nq, 9): per cell or per Gauss point."""
        if self._deformation_per_point:
            return self.aux.point
        return np.ascontiguousarray(self.aux.cell[:, None, -9:])

    def set_deformation(self, F):
        """Use deformation gradients F (the shape given at construction: ncells x 9 or
        ncells x nq x 9) from now on: K0 and the per-point tensors are recomputed and the
        next Newton iteration rebuilds the Jacobian (also in the middle of a run, e.g. from
        the post-step hook)."""
        F = np.asarray(F, dtype=float)
        shape = self.aux.point.shape if self._deformation_per_point else \
            (self.mesh.num_cells, 9)
        if F.shape != shape:
            raise ValueError(f"set_deformation: F must be {shape}, as at construction, got "
                             f"{F.shape}")
        if self._deformation_per_point:
            self.aux.point[...] = F
        else:
            self.aux.cell[:, -9:] = F
        self._build_stiffness()
        self._jacobian_refresh = True

    def refresh_jacobian(self):
        """Rebuild the I-Jacobian (and so the preconditioner) at the next Newton iteration,
        whatever the lag."""
        self._jacobian_refresh = True

    def _owned_layout(self):
        """Owned vertices in the order of the global Vec's state tuples, the local offsets of
        every vertex's states and v dof; checks that the scalar v space numbers the vertices
        as the state space does (global index of v = nstates x the scalar one)."""
        mesh, ns = self.mesh, self.nstates
        self._vertex_base = self.space.field_offsets(0)
        self._vertex_vdof = self.vspace.field_offsets(0)
        numbers = []
        for space, width, offsets in ((self.space, ns, self._vertex_base),
                                      (self.vspace, 1, self._vertex_vdof)):
            g = space.create_global_vec()
            arr = g.getArray().reshape(-1, width)
            start = g.getOwnershipRange()[0] // width
            arr[:, 0] = start + np.arange(arr.shape[0])
            loc = space.global_to_local(g)
            numbers.append(np.rint(loc.getArray(readonly=True)[offsets]).astype(np.int64))
            loc.destroy()
            g.destroy()
        node = numbers[0]
        assert np.array_equal(node, numbers[1]), \
            "the v space and the state space number the vertices differently"
        owned = np.flatnonzero(np.asarray(mesh.vertex_owned, dtype=bool))
        self.owned_vertices = owned[np.argsort(node[owned], kind="stable")]
        first = self.state_range()[0]
        assert np.array_equal(node[self.owned_vertices],
                              first + np.arange(len(owned))), "unexpected global dof layout"
        self._local_v_rows = self._vertex_vdof[self.owned_vertices]

    def state_range(self):
        """(first, end) global node numbers of this rank's owned vertices."""
        g = self.vspace.create_global_vec()
        out = g.getOwnershipRange()
        g.destroy()
        return out

    def _vmatrix(self):
        """A new matrix on the v space: a copy of the pattern of the first one (whose
        preallocation is the expensive part of the set-up), assembled (zero values)."""
        first = getattr(self, "_first_vmatrix", None)
        if first is None:
            mat = self.vspace.create_matrix()
            if mat.getType() not in ("seqaij", "mpiaij"):
                raise options.OptionError(f"the EP operators need AIJ matrices, got "
                                          f"{mat.getType()} (-mat_type)")
            if not mat.assembled:
                mat.assemble()
            self._first_vmatrix = mat
            return mat
        mat = first.duplicate(copy=False)
        mat.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        if not mat.assembled:
            mat.assemble()
        return mat

    def _build_mass(self):
        vs = self.vspace
        zero = vs.create_global_vec()
        zero.zeroEntries()
        ml = vs.create_global_vec()
        Form(vs, unit_source_first, None).assemble_residual(zero, ml)
        self.lumped_mass = ml
        self.inv_lumped_mass = ml.copy()
        self.inv_lumped_mass.reciprocal()
        self.mass = None
        if self.mass_mode == "consistent":
            self.mass = self._vmatrix()
            Form(vs, None, mass_first_jacobian).assemble_jacobian(zero, self.mass)
        zero.destroy()

    def _build_stiffness(self):
        """K0 = K(D(0, F)) and the per-point tensors of the v-dependent part, from the
        current F, by one compiled loop straight into K0's CSR values."""
        if self.stiffness is None:
            self.stiffness = self._vmatrix()
            self._setup_insertion(self.stiffness)
        if self.nonlinear and getattr(self, "_ptens", None) is None:
            self._ptens = np.empty(self.form.geometry.wdet.shape + (6,))
        ptens = self._ptens if self.nonlinear else np.zeros((0, 1, 6))
        g = self.form.geometry
        k0 = self.stiffness
        k0.zeroEntries()
        ad, ao, _ = self._blocks(k0)
        with CSRArrays(ad) as (_, _, a):
            if ao is not None:
                with CSRArrays(ao) as (_, _, b):
                    _deformation_operators(self.vspace.cell_dofs, self._tab, g.invj, g.wdet,
                                           self._deformation_points(), self._fibre_points,
                                           self.constants, ptens, self._pos, a, b,
                                           self._ghost_vals)
            else:
                _deformation_operators(self.vspace.cell_dofs, self._tab, g.invj, g.wdet,
                                       self._deformation_points(), self._fibre_points,
                                       self.constants, ptens, self._pos, a, np.zeros(0),
                                       self._ghost_vals)
        self._add_ghost_rows(k0)
        k0.assemble()
        self._refresh_base()

    def _build_jacobian(self):
        """The v-block Jacobian (scalar AIJ, K0's pattern) and the AIJ over the states with
        its exact pattern: v rows as J_v's (columns times nstates), other rows diagonal."""
        ns = self.nstates
        self.jv = self._vmatrix()
        self._check_pattern(self.jv)
        ai, aj, _ = self.jv.getValuesCSR()
        nloc = len(ai) - 1
        rstart = self._v.getOwnershipRange()[0]
        lens = np.diff(ai)
        lensn = np.ones(ns * nloc, dtype=np.int64)
        lensn[0::ns] = lens
        ain = np.zeros(ns * nloc + 1, dtype=np.int64)
        np.cumsum(lensn, out=ain[1:])
        ajn = np.empty(ain[-1], dtype=np.int64)
        vrow = np.repeat(ain[0:-1:ns], lens) + (np.arange(len(aj)) - np.repeat(ai[:-1], lens))
        ajn[vrow] = ns * aj
        rows = ns * (rstart + np.arange(nloc))
        for s in range(1, ns):
            ajn[ain[s::ns][:nloc]] = rows + s
        it = PETSc.IntType
        self._ain = ain.astype(it)
        self._ajn = ajn.astype(it)
        self._avn = np.zeros(len(ajn))
        n = ns * nloc
        mat = PETSc.Mat().createAIJ(((n, PETSc.DECIDE), (n, PETSc.DECIDE)),
                                    csr=(self._ain, self._ajn, self._avn),
                                    comm=self.vspace.dm.comm)
        mat.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        mat.assemble()
        self.jacobian = mat

    def _build_ts(self):
        p = self.prefix
        register_imex_euler()
        for key, val in {"ts_type": "arkimex", "ts_arkimex_type": "ars111",
                         "ts_adapt_type": "none", "ts_exact_final_time": "matchstep",
                         "snes_type": "newtonls", "snes_linesearch_type": "basic",
                         "ksp_type": "bcgs", "ksp_rtol": "1e-4", "pc_type": "jacobi"}.items():
            options.set_default(p + key, val)
        if options.get_string(p + "ts_type") == "arkimex":
            kind = options.get_string(p + "ts_arkimex_type").lower()
            if self.mass_mode == "consistent" and kind not in CONSISTENT_MASS_TYPES:
                raise options.OptionError(
                    f"-{p}ts_arkimex_type {kind}: this scheme's explicit first stage assumes "
                    f"an identity mass; use -{p}mass lumped, or a type among "
                    f"{', '.join(CONSISTENT_MASS_TYPES)} with the consistent mass")
        # ars111's stage equation is M (Y - Z)/dt + K(Y) Y = 0 with Z = U_n + dt G(t_n, U_n):
        # Newton starts from Z (the explicit Euler predictor) rather than from U_n, so its
        # first residual is the small diffusion term only.  -ep_initial_guess previous keeps
        # PETSc's U_n.
        guess = options.get_string(p + "initial_guess", "explicit",
                                   choices=("explicit", "previous"))
        self._imex_euler = (options.get_string(p + "ts_type") == "arkimex"
                            and options.get_string(p + "ts_arkimex_type").lower() == "ars111")
        self._predict = guess == "explicit" and self._imex_euler
        self._stepping = False  # True while run() steps the TS (see _zero_weight_call)
        space = self.space
        ts = PETSc.TS().create(comm=space.dm.comm)
        ts.setOptionsPrefix(p)
        ts.setDM(space.dm)
        self._f = space.create_global_vec()
        self._g = space.create_global_vec()
        ts.setIFunction(self._ifunction, self._f)
        ts.setIJacobian(self._ijacobian, self.jacobian, self.jacobian)
        ts.setRHSFunction(self._rhs, self._g)
        ts.setFromOptions()
        snes = ts.getSNES()
        # The lag is applied by _ijacobian (module doc); PETSc calls it at every iteration.
        self.lag_jacobian = options.get_int(p + "snes_lag_jacobian", 1)
        if self.lag_jacobian == 0 or self.lag_jacobian < -2:
            raise options.OptionError(f"-{p}snes_lag_jacobian {self.lag_jacobian}: must be "
                                      f"-2, -1 or positive")
        self.lag_jacobian_persists = options.get_bool(p + "snes_lag_jacobian_persists", False)
        snes_set_lag_jacobian(snes, 1, False)
        if self.linf_atol > 0:
            snes.setConvergenceTest(self._converged)
        if self._predict:
            snes.setInitialGuess(self._initial_guess)
        self.ts = ts

    def _initial_guess(self, snes, x):
        """x = U_n + dt G(t_n, U_n) (ars111; G from the first stage, just evaluated)."""
        dt = self.ts.getTimeStep()
        self.state.copy(x)
        x.axpy(dt, self._g)

    # -- TS callbacks -----------------------------------------------------------------------
    def _diffusion(self, v, out):
        """out = K(v) v = K0 v + R1(v) for a global scalar Vec v."""
        self.stiffness.mult(v, out)
        if self.nonlinear:
            vs = self.vspace
            vs.global_to_local(v, self._vloc)
            self._rloc.zeroEntries()
            _nonlinear_residual(vs.cell_dofs, self._lex, self._line_tables, self._ptens,
                                self.constants, self._vloc.getArray(readonly=True),
                                self._rloc.getArray())
            vs.local_to_global(self._rloc, self._rv, add=True)
            out.axpy(1.0, self._rv)
        return out

    def _zero_weight_call(self, ts, t, at_step_start):
        """True for the two ARKIMEX calls of an ars111 step whose results have weight zero:
        the I-function at the explicit first stage (time t_n, ``at_step_start``) and the RHS
        at the last stage (time t_n + dt, not ``at_step_start``).  Stage times are t_n + dt c
        with c = (0, 1) and TSGetTime is t_n during the step, so the time tells the stage.
        Only while ``run`` steps the TS: direct calls are always evaluated."""
        return self._stepping and self._imex_euler and (t == ts.getTime()) == at_step_start

    def _ifunction(self, ts, t, u, udot, f):
        if self._zero_weight_call(ts, t, True):
            f.zeroEntries()
            return
        EVENTS["EPIFunction"].begin()
        ns = self.nstates
        ua = u.getArray(readonly=True).reshape(-1, ns)
        da = udot.getArray(readonly=True).reshape(-1, ns)
        self._v.getArray()[:] = ua[:, 0]
        self._diffusion(self._v, self._kv)
        fa = f.getArray().reshape(-1, ns)
        fa[:, 1:] = da[:, 1:]
        if self.mass_mode == "consistent":
            # vdot is exactly zero at the explicit first stage and at Newton's first iterate
            # from the predictor (Y = Z): M vdot is then skipped.
            moving = bool(da[:, 0].any())
            if self.mesh.comm.size > 1:
                moving = self.mesh.comm.allreduce(moving, op=MPI.LOR)
            if moving:
                self._vdot.getArray()[:] = da[:, 0]
                self.mass.multAdd(self._vdot, self._kv, self._fv)
                fa[:, 0] = self._fv.getArray(readonly=True)
            else:
                fa[:, 0] = self._kv.getArray(readonly=True)
        else:
            fa[:, 0] = da[:, 0] + self._kv.getArray(readonly=True) * \
                self.inv_lumped_mass.getArray(readonly=True)
        EVENTS["EPIFunction"].end()

    def _jacobian_due(self, ts):
        """Whether this Newton iteration rebuilds the Jacobian (module doc, Jacobian reuse)."""
        if not self._jacobian_built or self._jacobian_refresh:
            return True
        lag = self.lag_jacobian
        if lag < 0:
            return False
        if not self.lag_jacobian_persists and ts.getSNES().getIterationNumber() == 0:
            return True
        return self._jacobian_age >= lag

    def _ijacobian(self, ts, t, u, udot, shift, jmat, pmat):
        if self._stepping and not self._jacobian_due(ts):
            # Untouched matrix: PETSc sees its state unchanged and keeps the preconditioner.
            self._jacobian_age += 1
            return
        EVENTS["EPIJacobian"].begin()
        self._assemble_jacobian(u, shift, pmat)
        if jmat != pmat:
            jmat.assemble()
        self._jacobian_v[:] = u.getArray(readonly=True).reshape(-1, self.nstates)[:, 0]
        self._jacobian_built = True
        self._jacobian_shift = float(shift)
        self._jacobian_dt = self._run_dt if self._stepping else None
        self._jacobian_age = 1
        self._jacobian_refresh = False
        self.jacobian_builds += 1
        EVENTS["EPIJacobian"].end()

    def _assemble_jacobian(self, u, shift, mat):
        k = self.form.constants
        k[monodomain.SHIFT] = shift
        self._v.getArray()[:] = u.getArray(readonly=True).reshape(-1, self.nstates)[:, 0]
        if self.mass_mode == "consistent" and self.jacobian_assembly == "compiled":
            self._assemble_jv_compiled(shift)
        elif self.mass_mode == "consistent":
            k[monodomain.MASS] = 1.0
            self.form.assemble_jacobian(self._v, self.jv)
        else:
            k[monodomain.MASS] = 0.0
            self.form.assemble_jacobian(self._v, self.jv, diagonal=(
                self._local_v_rows, shift * self.lumped_mass.getArray(readonly=True)))
            self.jv.diagonalScale(L=self.inv_lumped_mass)
        self._expand(shift, mat)

    # -- compiled assembly: element matrices straight into the CSR values ----------------------
    def _blocks(self, mat):
        ad, ao, garray = aij_blocks(mat)
        return ad, ao, np.array(garray)

    def _setup_insertion(self, mat):
        """Positions of every element entry in the CSR blocks of the v pattern (which M, K0
        and J_v share: copies of the first matrix's pattern) and the cells with ghost rows."""
        pos = insertion_map(mat, self.vspace.cell_dofs)
        self._pos = pos
        self._ghost_cells = np.flatnonzero((pos == -1).any(axis=1))
        self._ghost_vals = np.zeros((len(self._ghost_cells), 8, 8))
        self._pattern = self._blocks(mat)
        if self.mass is not None:
            self._check_pattern(self.mass)

    def _check_pattern(self, other):
        ad, ao, garray = self._pattern
        oad, oao, og = self._blocks(other)
        for mine, theirs in ((ad, oad), (ao, oao)):
            if mine is None or theirs is None:
                assert mine is None and theirs is None, "patterns differ"
                continue
            with CSRArrays(mine) as (i1, j1, _), CSRArrays(theirs) as (i2, j2, _):
                assert np.array_equal(i1, i2) and np.array_equal(j1, j2), "patterns differ"
        assert np.array_equal(garray, og), "patterns differ"

    def _add_ghost_rows(self, mat):
        """The element rows owned by other ranks (ghost_vals) through MatSetValuesLocal."""
        dofs = self.vspace.cell_dofs
        for g, c in enumerate(self._ghost_cells):
            idx = dofs[c]
            mat.setValuesLocal(idx, idx, self._ghost_vals[g], addv=PETSc.InsertMode.ADD_VALUES)

    def _refresh_base(self):
        """Copies of the CSR values of M and K0 (after K0 changed), for J_v."""
        base = []
        for m in (self.mass, self.stiffness):
            vals = []
            if m is not None:
                ad, ao, _ = self._blocks(m)
                for blk in (ad, ao):
                    if blk is None:
                        vals.append(np.zeros(0))
                    else:
                        with CSRArrays(blk) as (_, _, a):
                            vals.append(a.copy())
            base.append(vals)
        self._base = base

    def _assemble_jv_compiled(self, shift):
        jv = self.jv
        ad, ao, _ = self._blocks(jv)
        (m_ad, m_ao), (k_ad, k_ao) = self._base
        vs = self.vspace
        if self.nonlinear:
            vs.global_to_local(self._v, self._vloc)
        with CSRArrays(ad) as (_, _, a):
            np.multiply(m_ad, shift, out=a)
            a += k_ad
            if ao is not None:
                with CSRArrays(ao) as (_, _, b):
                    np.multiply(m_ao, shift, out=b)
                    b += k_ao
                    self._nonlinear_into(a, b)
            else:
                self._nonlinear_into(a, np.zeros(0))
        if self.nonlinear:
            self._add_ghost_rows(jv)
        jv.assemble()

    def _nonlinear_into(self, a, b):
        if not self.nonlinear:
            return
        _nonlinear_jacobian(self.vspace.cell_dofs, self._tab, self._ptens, self.constants,
                            self._vloc.getArray(readonly=True), self._pos, a, b,
                            self._ghost_vals)

    def _expand(self, shift, mat):
        """The Jacobian over the states from J_v: its v rows are J_v's rows (columns times
        nstates, in the same order), the other rows hold shift on the diagonal."""
        if self._expand_map is None:
            self._setup_expand(mat)
        vpos, dpos = self._expand_map
        ad, ao, _ = self._blocks(self.jv)
        adn, aon, _ = self._blocks(mat)
        with CSRArrays(ad) as (_, _, a), CSRArrays(adn) as (_, _, an):
            an[vpos] = a
            an[dpos] = shift
        if ao is not None:
            with CSRArrays(ao) as (_, _, b), CSRArrays(aon) as (_, _, bn):
                bn[:] = b
        mat.assemble()

    def _setup_expand(self, mat):
        ns = self.nstates
        ad, ao, garray = self._blocks(self.jv)
        adn, aon, garrayn = self._blocks(mat)
        assert np.array_equal(garrayn, ns * garray), "unexpected state column map"
        with CSRArrays(ad) as (ia, ja, _), CSRArrays(adn) as (ian, jan, _):
            n = len(ia) - 1
            lens = np.diff(ia)
            assert np.array_equal(np.diff(ian)[0::ns], lens)
            startn = np.asarray(ian[0:-1:ns], dtype=np.int64)
            vpos = np.repeat(startn, lens) + (np.arange(ia[-1]) - np.repeat(ia[:-1], lens))
            assert np.array_equal(jan[vpos], ns * np.asarray(ja))
            dpos = []
            for s in range(1, ns):
                assert np.all(np.diff(ian)[s::ns] == 1)
                dpos.append(np.asarray(ian[s::ns][:n]))
            dpos = np.concatenate(dpos) if dpos else np.zeros(0, dtype=np.int64)
        if ao is not None:
            with CSRArrays(ao) as (io, jo, _), CSRArrays(aon) as (ion, jon, _):
                assert np.array_equal(np.asarray(ion)[0::ns], np.asarray(io)) and \
                    np.array_equal(jon, jo), "unexpected state off-diagonal block"
        self._expand_map = (vpos, dpos)

    def _rhs(self, ts, t, u, g):
        if self._zero_weight_call(ts, t, False):
            g.zeroEntries()
            return
        EVENTS["EPReaction"].begin()
        state = u.getArray(readonly=True).reshape(-1, self.nstates)
        out = g.getArray().reshape(-1, self.nstates)
        if self.reactions:
            self.model.rhs(state, self._rates, self.cell_constants, out)
        else:
            out[...] = 0.0
        for pulse, mask in zip(self.pulses, self.pulse_masks):
            if pulse.active(t):
                out[mask, 0] += pulse.amplitude
        if g != self._g:
            g.copy(self._g)
        EVENTS["EPReaction"].end()

    def _converged(self, snes, it, norms):
        fnorm = snes.getFunction()[0].norm(PETSc.NormType.NORM_INFINITY)
        if not np.isfinite(fnorm):
            return PETSc.SNES.ConvergedReason.DIVERGED_FNORM_NAN
        if fnorm < self.linf_atol:
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
        if it >= snes.getTolerances()[3]:
            return PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
        return PETSc.SNES.ConvergedReason.ITERATING

    # -- running ----------------------------------------------------------------------------
    def run(self, t_end, dt, observe=None, t0=0.0):
        """Advance the state from t0 to t_end with steps dt, calling observe(solver, t)
        after every step (return True from it to stop early).  Returns the final time.

        A Jacobian built in a run with another dt (or outside a run) is rebuilt at the first
        Newton iteration."""
        if not dt > 0:
            raise options.OptionError(f"the EP time step must be positive, got dt = {dt}")
        if not t_end > t0:
            raise options.OptionError(f"the end time {t_end} must exceed the start time {t0}")
        ts = self.ts
        snes = ts.getSNES()
        if self._jacobian_built and self._jacobian_dt != dt:
            self._jacobian_refresh = True
        self._run_dt = dt
        ts.setTime(t0)
        ts.setTimeStep(dt)
        ts.setMaxTime(t_end)
        ts.setMaxSteps(10 ** 9)
        ts.setStepNumber(0)
        self._observe = observe
        ts.setPostStep(self._post_step)
        ts.setErrorIfStepFails(False)
        self._stepping = True
        options.check_before_solve(self.mesh.comm)
        try:
            ts.solve(self.state)
        finally:
            self._stepping = False
        reason = ts.getConvergedReason()
        if reason < 0:
            hist = snes.getConvergenceHistory()[0] if snes.getConvergenceHistory() else []
            raise SolverDivergedError(
                f"{self.prefix}ts failed at step {ts.getStepNumber()}, t = {ts.getTime():.6g} ms"
                f" ({_ts_reason(reason)}); Newton: {snes_reason_name(snes.getConvergedReason())}"
                + (", residual norms " + ", ".join(f"{r:.3e}" for r in hist) if len(hist)
                   else ""))
        return ts.getTime()

    def _post_step(self, ts):
        snes = ts.getSNES()
        self.newton_its.append(snes.getIterationNumber())
        self.ksp_its.append(snes.getLinearSolveIterations())
        if self.newton_its[-1] > 0:
            # The first step with a Newton iteration set the linear solver up; -ts_view and
            # -ts_view_solution are read only when the whole run ends.
            options.check_after_solve(self.prefix, self.mesh.comm,
                                      read_at_end=("ts_view", "ts_view_solution"))
        state = self.state.getArray(readonly=True)
        if not np.all(np.isfinite(state)):
            bad = self.mesh.comm.allreduce(1)
        else:
            bad = self.mesh.comm.allreduce(0)
        if bad:
            raise SolverDivergedError(f"{self.prefix}ts: NaN or Inf in the state after step "
                                      f"{ts.getStepNumber()}, t = {ts.getTime():.6g} ms")
        if self._observe is not None and self._observe(self, ts.getTime()):
            ts.setConvergedReason(PETSc.TS.ConvergedReason.CONVERGED_USER)

    # -- checkpoints ------------------------------------------------------------------------
    def checkpoint_state(self):
        """Everything that changes the results from here on: {"vertex": {name: (nverts x k)
        local array}, "data": {name: small array}} with the state ("state", nstates
        columns), the v at which the current Jacobian was built ("jacobian_v"; J depends on
        no other state variable), and its shift, run dt, age in Newton iterations and a
        pending rebuild ("jacobian": built, shift, dt (NaN: none), age, refresh)."""
        dt = np.nan if self._jacobian_dt is None else self._jacobian_dt
        return {
            "vertex": {"state": self.local_fields(),
                       "jacobian_v": self._vertex_values(self._jacobian_v)[:, None]},
            "data": {"jacobian": np.array([float(self._jacobian_built), self._jacobian_shift,
                                           dt, float(self._jacobian_age),
                                           float(self._jacobian_refresh)])},
        }

    def restore_state(self, state):
        """Continue from ``checkpoint_state``'s dict: the state, and the Jacobian rebuilt at
        the saved v and shift with the deformation the solver holds now (set it first), with
        its age and pending rebuild, so that the run continues bit for bit."""
        vertex, data = state["vertex"], state["data"]
        fields = np.asarray(vertex["state"], dtype=float).reshape(self.mesh.num_vertices, -1)
        if fields.shape[1] != self.nstates:
            raise ValueError(f"restore_state: {fields.shape[1]} state columns, the model "
                             f"has {self.nstates}")
        self.set_state(*fields.T)
        built, shift, dt, age, refresh = np.asarray(data["jacobian"], dtype=float).ravel()
        self._jacobian_built = bool(built)
        self._jacobian_v[:] = np.asarray(vertex["jacobian_v"], dtype=float).reshape(
            self.mesh.num_vertices, -1)[self.owned_vertices, 0]
        if self._jacobian_built:
            u = self.state.duplicate()
            u.zeroEntries()
            u.getArray().reshape(-1, self.nstates)[:, 0] = self._jacobian_v
            self._assemble_jacobian(u, shift, self.jacobian)
            u.destroy()
            self.jacobian_builds += 1
        self._jacobian_shift = float(shift)
        self._jacobian_dt = None if np.isnan(dt) else float(dt)
        self._jacobian_age = int(age)
        self._jacobian_refresh = bool(refresh)

    def _vertex_values(self, owned_values):
        """A value per local vertex (ghosts from their owners) from one per owned vertex."""
        g = self.vspace.create_global_vec()
        g.getArray()[:] = owned_values
        loc = self.vspace.global_to_local(g)
        out = loc.getArray(readonly=True)[self._vertex_vdof].copy()
        loc.destroy()
        g.destroy()
        return out

    # -- fields -----------------------------------------------------------------------------
    def set_state(self, v=None, n=None, xi=None, *more):
        """Set the states (v, n, xi, ... in the model's order) from arrays over the local
        vertices (ghost values are ignored); None leaves a state as it is."""
        arr = self.state.getArray().reshape(-1, self.nstates)
        for k, vals in enumerate((v, n, xi, *more)[:self.nstates]):
            if vals is not None:
                vals = np.broadcast_to(np.asarray(vals, dtype=float), (self.mesh.num_vertices,))
                arr[:, k] = vals[self.owned_vertices]

    def owned_state(self):
        """(n_owned_vertices x nstates) view of the states at the owned vertices."""
        return self.state.getArray(readonly=True).reshape(-1, self.nstates)

    def local_fields(self):
        """(nverts x nstates) array of the states at all local vertices, ghosts included."""
        loc = self.space.global_to_local(self.state)
        arr = loc.getArray(readonly=True)
        out = arr[self._vertex_base[:, None] + np.arange(self.nstates)[None, :]].copy()
        loc.destroy()
        return out


def _ts_reason(reason):
    names = {v: k for k, v in vars(PETSc.TS.ConvergedReason).items()
             if isinstance(v, int) and not k.startswith("_")}
    return names.get(reason, str(reason))
