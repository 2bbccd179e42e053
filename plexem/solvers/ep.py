"""The thermo-electric monodomain solver: v, n, xi on Q1 nodes, advanced by PETSc TS ARKIMEX.

Semi-discrete system (paper eqs. (3.2d)-(3.2f); MODEL.md "Electrophysiology"):

    M dv/dt + K(v, F) v = M (f(v, n)/tau_v(T) + I_ext)      consistent mass M for v
    dn/dt  = g(v, n)/tau_n(T),   dxi/dt = l(xi, n)/tau_xi(T)   (lumped mass, nodal)

written as TS's F(t, U, Udot) = G(t, U) with
    F = [M vdot + K(v, F) v ; ndot ; xidot]   (I-function: the stiff diffusion, Newton)
    G = nodal reactions and stimulus          (RHS function: explicit)
The reactions are evaluated at the nodes (the "ionic current interpolation" of openCARP /
CARP): with a mass matrix in F, PETSc's ARKIMEX needs G in Udot units, and nodal G makes
M (Udot - G) + K U = 0 the consistent Galerkin scheme with an interpolated reaction.  The
paper integrates f(v_h) at quadrature points instead; the two differ by O(h^2).

The default ARKIMEX type "ars111" is exactly the paper's scheme, one implicit solve per
step: backward Euler for the diffusion at t + dt, forward Euler for the reactions at t.
plexem registers it (plexem.petsc.register_imex_euler).  PETSc's "1bee" is not that scheme:
it takes a full backward Euler step (for its error estimate) and then two IMEX half steps,
three implicit solves per step.  PETSc's ARKIMEX schemes whose explicit first stage slope is
used later (2c, 2d, 3, 4, 5, a2, ...) assume an identity mass (F = Udot + f(U)); they need
``-ep_mass lumped``, which divides the v rows by the lumped mass (F = Udot + M_L^-1 K v).
With the consistent mass only ars111, 1bee, l2 and ars122 are consistent; others are refused.

Options (prefix ep_, plus PETSc's own -ep_ts_*, -ep_snes_*, -ep_ksp_*, -ep_pc_*):
  -ep_mass consistent|lumped       mass of v in the I-function
  -ep_snes_linf_atol 1e-7          Newton stops when |F|_inf < atol (the paper's test); 0
                                   leaves PETSc's default tests
"""

import numpy as np

from plexem import options
from plexem.fem.assembly import Aux, Form
from plexem.fem.space import Field, FunctionSpace
from plexem.fem.standard import mass_first_jacobian, unit_source_first
from plexem.petsc import init, register_imex_euler
from plexem.physics import monodomain
from plexem.physics.activation import ACTIVATION
from plexem.physics.cell_model import cell_rhs_nodes
from plexem.physics.diffusion import DIFFUSION
from plexem.physics.diffusion import constants as diffusion_constants
from plexem.physics.karma import KARMA
from plexem.solvers.nonlinear import SolverDivergedError, _reason_name

PETSc = init()

FIELDS = ("v", "n", "xi")
# PETSc log events (-log_view, scaling/bench_ep.py): where an EP step spends its time.
EVENTS = {name: PETSc.Log.Event(name) for name in ("EPIFunction", "EPIJacobian", "EPReaction")}
# Consistent with a non-identity mass in F (measured: orders 1, 2, 2 on a scalar ODE with
# mass 3; 2c/2d/2e/3/4/a2 lose all accuracy there).
CONSISTENT_MASS_TYPES = ("ars111", "1bee", "l2", "ars122")


def parameter_values(pset):
    """{name: value} of a ParameterSet from its -<prefix><name> options."""
    return {n: options.get_real(pset.prefix + n, pset.defaults[n]) for n in pset.names}


class EPSolver:
    """TS ARKIMEX for (v, n, xi) on a mesh; fields exposed as arrays for the coupling.

    ``temperature``: nodal array (local vertices) in degC.  ``pulses``: stimulus Pulses.
    ``fibres``: f0 per cell (ncells x 3) or per vertex (nverts x 3), default x.
    ``deformation``: F per cell (ncells x 9) or per quadrature point (ncells x nq x 9),
    default identity; ``set_deformation`` updates it between steps.
    """

    def __init__(self, mesh, temperature, pulses=(), karma=None, activation=None,
                 diffusion=None, fibres=None, deformation=None, prefix="ep_", reactions=True):
        self.mesh = mesh
        self.reactions = bool(reactions)
        self.prefix = prefix
        self.space = FunctionSpace(mesh, [Field(f, "Q1", 1) for f in FIELDS], name="ep")
        self.karma = KARMA.array(karma or KARMA.defaults)
        self.activation = ACTIVATION.array(activation or ACTIVATION.defaults)
        kd = diffusion_constants(diffusion or DIFFUSION.defaults)
        self.constants = np.concatenate([kd, [0.0, 1.0]])  # SHIFT, MASS (monodomain.py)
        self.mass_mode = options.get_string(prefix + "mass", "consistent",
                                            choices=("consistent", "lumped"))
        self.linf_atol = options.get_real(prefix + "snes_linf_atol", 1e-7, nonnegative=True)
        self._build_aux(fibres, deformation)
        self.form = Form(self.space, monodomain.residual, monodomain.jacobian,
                         constants=self.constants, aux=self.aux)
        self._owned_layout()
        temperature = np.asarray(temperature, dtype=float)
        if temperature.shape != (mesh.num_vertices,) or not np.all(np.isfinite(temperature)):
            raise ValueError("temperature must be a finite value per local vertex")
        self.temperature = temperature
        self.temperature_owned = np.ascontiguousarray(temperature[self.owned_vertices])
        self.pulses = list(pulses)
        self.pulse_masks = [np.ascontiguousarray(p.mask(mesh)[self.owned_vertices])
                            for p in self.pulses]
        self._build_mass()
        self._build_ts()
        self.state = self.space.create_global_vec()
        self.state.zeroEntries()  # resting state v = n = xi = 0
        self.newton_its = []
        self.ksp_its = []

    # -- set-up -----------------------------------------------------------------------------
    def _build_aux(self, fibres, deformation):
        mesh = self.mesh
        nq = self.space.quadrature.points.shape[0]
        if fibres is None:
            fibres = np.tile([1.0, 0.0, 0.0], (mesh.num_cells, 1))
        fibres = np.asarray(fibres, dtype=float)
        if deformation is None:
            deformation = np.tile(np.eye(3).ravel(), (mesh.num_cells, 1))
        deformation = np.asarray(deformation, dtype=float)
        nodal = fibres if fibres.shape == (mesh.num_vertices, 3) else None
        cell = []
        if nodal is None:
            if fibres.shape != (mesh.num_cells, 3):
                raise ValueError(f"fibres must be (ncells, 3) or (nverts, 3), got "
                                 f"{fibres.shape}")
            cell.append(fibres)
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

    def set_deformation(self, F):
        """Use deformation gradients F (same shape as at construction) from now on."""
        F = np.asarray(F, dtype=float)
        if self._deformation_per_point:
            self.aux.point[...] = F
        else:
            self.aux.cell[:, -9:] = F.reshape(-1, 9)

    def _owned_layout(self):
        """Owned vertices in the order of the global Vec's (v, n, xi) triples."""
        mesh = self.mesh
        gsec = self.space.global_section
        rstart = self.space.create_global_vec().getOwnershipRange()[0]
        offs = np.array([gsec.getOffset(v) for v in range(mesh.vstart, mesh.vend)])
        owned = np.flatnonzero(offs >= 0)
        order = np.argsort(offs[owned])
        self.owned_vertices = owned[order]
        pos = (offs[self.owned_vertices] - rstart) // 3
        assert np.array_equal(pos, np.arange(len(pos))), "unexpected global dof layout"
        # Local (ghosted) dof indices of n and xi at owned vertices, and of v.
        sec = self.space.section
        base = np.array([sec.getOffset(v + mesh.vstart) for v in self.owned_vertices])
        self._local_v = base
        self._local_nxi = np.concatenate([base + 1, base + 2])

    def _build_mass(self):
        space = self.space
        ml = space.create_global_vec()
        lumped = Form(space, unit_source_first, None)
        zero = space.create_global_vec()
        zero.zeroEntries()
        lumped.assemble_residual(zero, ml)
        arr = ml.getArray().reshape(-1, 3)
        arr[:, 1:] = 1.0  # n and xi rows carry an identity "mass"
        self.lumped_mass = ml
        self.inv_lumped_mass = ml.copy()
        self.inv_lumped_mass.reciprocal()
        if self.mass_mode == "consistent":
            self.mass = space.create_matrix()
            Form(space, None, mass_first_jacobian).assemble_jacobian(
                zero, self.mass, diagonal=(self._local_nxi, np.ones(len(self._local_nxi))))
        zero.destroy()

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
        space = self.space
        ts = PETSc.TS().create(comm=space.dm.comm)
        ts.setOptionsPrefix(p)
        ts.setDM(space.dm)
        self._f = space.create_global_vec()
        self._g = space.create_global_vec()
        self._k = space.create_global_vec()
        self.jacobian = space.create_matrix()
        ts.setIFunction(self._ifunction, self._f)
        ts.setIJacobian(self._ijacobian, self.jacobian, self.jacobian)
        ts.setRHSFunction(self._rhs, self._g)
        ts.setFromOptions()
        snes = ts.getSNES()
        if self.linf_atol > 0:
            snes.setConvergenceTest(self._converged)
        self.ts = ts

    # -- TS callbacks -----------------------------------------------------------------------
    def _ifunction(self, ts, t, u, udot, f):
        EVENTS["EPIFunction"].begin()
        if self.mass_mode == "consistent":
            self.form.assemble_residual(u, self._k)
            self.mass.multAdd(udot, self._k, f)
        else:
            self.form.assemble_residual(u, f)
            f.pointwiseMult(f, self.inv_lumped_mass)
            f.axpy(1.0, udot)
        EVENTS["EPIFunction"].end()

    def _ijacobian(self, ts, t, u, udot, shift, jmat, pmat):
        EVENTS["EPIJacobian"].begin()
        k = self.form.constants
        k[monodomain.SHIFT] = shift
        if self.mass_mode == "consistent":
            k[monodomain.MASS] = 1.0
            diag = (self._local_nxi, np.full(len(self._local_nxi), shift))
            self.form.assemble_jacobian(u, pmat, diagonal=diag)
        else:
            k[monodomain.MASS] = 0.0
            ml = self.lumped_mass.getArray(readonly=True).reshape(-1, 3)
            rows = np.concatenate([self._local_v, self._local_nxi])
            vals = shift * np.concatenate([ml[:, 0], np.ones(len(self._local_nxi))])
            self.form.assemble_jacobian(u, pmat, diagonal=(rows, vals))
            pmat.diagonalScale(L=self.inv_lumped_mass)
        if jmat != pmat:
            jmat.assemble()
        EVENTS["EPIJacobian"].end()

    def _rhs(self, ts, t, u, g):
        EVENTS["EPReaction"].begin()
        state = u.getArray(readonly=True).reshape(-1, 3)
        out = g.getArray().reshape(-1, 3)
        if self.reactions:
            cell_rhs_nodes(state, self.temperature_owned, self.karma, self.activation, out)
        else:
            out[...] = 0.0
        for pulse, mask in zip(self.pulses, self.pulse_masks):
            if pulse.active(t):
                out[mask, 0] += pulse.amplitude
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
        after every step (return True from it to stop early).  Returns the final time."""
        if not dt > 0:
            raise options.OptionError(f"the EP time step must be positive, got dt = {dt}")
        if not t_end > t0:
            raise options.OptionError(f"the end time {t_end} must exceed the start time {t0}")
        ts = self.ts
        ts.setTime(t0)
        ts.setTimeStep(dt)
        ts.setMaxTime(t_end)
        ts.setMaxSteps(10 ** 9)
        ts.setStepNumber(0)
        self._observe = observe
        ts.setPostStep(self._post_step)
        ts.setErrorIfStepFails(False)
        ts.solve(self.state)
        reason = ts.getConvergedReason()
        if reason < 0:
            snes = ts.getSNES()
            hist = snes.getConvergenceHistory()[0] if snes.getConvergenceHistory() else []
            raise SolverDivergedError(
                f"{self.prefix}ts failed at step {ts.getStepNumber()}, t = {ts.getTime():.6g} ms"
                f" ({_ts_reason(reason)}); Newton: {_reason_name(snes.getConvergedReason())}"
                + (", residual norms " + ", ".join(f"{r:.3e}" for r in hist) if len(hist)
                   else ""))
        return ts.getTime()

    def _post_step(self, ts):
        snes = ts.getSNES()
        self.newton_its.append(snes.getIterationNumber())
        self.ksp_its.append(snes.getLinearSolveIterations())
        state = self.state.getArray(readonly=True)
        if not np.all(np.isfinite(state)):
            bad = self.mesh.comm.allreduce(1)
        else:
            bad = self.mesh.comm.allreduce(0)
        if bad:
            raise SolverDivergedError(f"{self.prefix}ts: NaN or Inf in (v, n, xi) after step "
                                      f"{ts.getStepNumber()}, t = {ts.getTime():.6g} ms")
        if self._observe is not None and self._observe(self, ts.getTime()):
            ts.setConvergedReason(PETSc.TS.ConvergedReason.CONVERGED_USER)

    # -- fields -----------------------------------------------------------------------------
    def set_state(self, v=None, n=None, xi=None):
        """Set (v, n, xi) from arrays over the local vertices (ghost values are ignored)."""
        arr = self.state.getArray().reshape(-1, 3)
        for k, vals in enumerate((v, n, xi)):
            if vals is not None:
                vals = np.broadcast_to(np.asarray(vals, dtype=float), (self.mesh.num_vertices,))
                arr[:, k] = vals[self.owned_vertices]

    def owned_state(self):
        """(n_owned_vertices x 3) view of (v, n, xi) at the owned vertices."""
        return self.state.getArray(readonly=True).reshape(-1, 3)

    def local_fields(self):
        """(nverts x 3) array of (v, n, xi) at all local vertices, ghosts included."""
        loc = self.space.global_to_local(self.state)
        arr = loc.getArray(readonly=True)
        if getattr(self, "_vertex_base", None) is None:
            sec = self.space.section
            self._vertex_base = np.array([sec.getOffset(v)
                                          for v in range(self.mesh.vstart, self.mesh.vend)])
        out = arr[self._vertex_base[:, None] + np.arange(3)[None, :]].copy()
        loc.destroy()
        return out


def _ts_reason(reason):
    names = {v: k for k, v in vars(PETSc.TS.ConvergedReason).items()
             if isinstance(v, int) and not k.startswith("_")}
    return names.get(reason, str(reason))
