"""Incompressible orthotropic active-strain mechanics: the paper's three-field method
(Kirchhoff stress Pi in P0, displacement u in Q1, pressure p in P0; Pi eliminated cell by
cell, plexem.fem.mixed) solved by SNES Newton under the options prefix (default ``mech_``).

Options (under the prefix; PETSc's SNES/KSP/PC options work as usual, e.g.
``-mech_fieldsplit_displacement_pc_type gamg``):
  -mech_snes_linf_atol 1e-7     Newton stops when |F|_inf < atol (the paper's test)
  -mech_snes_linf_rtol 0        ... or when |F|_inf < rtol |F_0|_inf (F_0: the residual at the
                                start of the load step), for loads so large (stresses of 1e8
                                kPa in the ring MMS with Holzapfel-Ogden) that an absolute
                                1e-7 is below round-off
  -mech_load_steps 1            load steps (continuation: every load, the active strain and
                                the Dirichlet values ramp linearly to their full value)
  -mech_max_step_cuts 6         times a failed load step is halved before giving up (after a
                                success the step grows back by 2 at a time)
  -mech_predictor_order 2       advance (time loops): Newton starts from the polynomial of
                                this degree through the last equilibria, extrapolated in
                                time (0: from the last equilibrium)
  -mech_snes_lag_preconditioner k  reuse the preconditioner, e.g. an LU factorisation,
                                over k Newton iterations (run/mech_lagged_lu.opts); a linear
                                solve that fails with a reused one makes Newton go on from
                                its last iterate with a fresh one, before the step is halved
  -mech_snes_lag_preconditioner_persists  count the lag across solves
  -mech_material holzapfel_ogden  or neo_hookean, guccione; parameters -ho_a, -ho_bf, ...,
                                -neohookean_mu, -guccione_C, -guccione_bf, ...
  -mech_active_model strain     the paper's active strain from xi; stress: an active stress
                                T_a = -(-mech_active_stress_scale) xi along f0; none
  -mech_formulation two_field    two_field (default): the Q1/P0 u-p method with
                                Pi = G - p J I at every quadrature point; three_field: the
                                paper's method (Pi in P0 symmetric tensors, condensed), whose
                                Jacobian is singular at a stress-free state (hourglass modes,
                                see plexem.fem.mixed), so Newton from rest needs luck

  -mech_augmented_lagrangian 0  gamma (kPa, two_field only): the stress sees the pressure
                                p - gamma (int_K (J - 1))/|K| in each cell K.  The shift is
                                zero at every discrete solution (the P0 constraint makes each
                                cell's mean J - 1 vanish), so (u, p) are unchanged; the
                                displacement block gains gamma B^T W^-1 B (W the P0 mass, the
                                cell volumes), a positive bulk stiffness.  Laws with a
                                spherical rest stress (neo-Hookean, Holzapfel-Ogden's a) have
                                a negative bulk stiffness -p_ref there without it, and an
                                indefinite displacement block that CG and AMG smoothers break
                                down on; gamma > p_ref makes it positive definite.
  -mech_schur_pressure_mass 0   s (kPa): precondition the Schur complement by -W/s (W the P0
                                pressure mass), the augmented-Lagrangian choice
                                s = gamma + shear modulus; 0: PETSc's
                                -mech_pc_fieldsplit_schur_precondition decides

Reuse.  The solver, not PETSc, counts the preconditioner's lag (PETSc's stays -1, and -2
once when a rebuild is due), so that when it is rebuilt is part of the solver's state: a
checkpoint (checkpoint_state) forces a rebuild at the next Newton iteration, here and
after a restart, and the restarted run continues as the uninterrupted one (to about 1e-11
relative on the coupled runs: tests/test_refined_ep.py).

Linear solves: when the PC is fieldsplit, the splits are named ``displacement`` and
``pressure``, and the displacement split carries the rigid-body near-null space (from the
coordinates of its dofs), which GAMG uses.  run/mech.opts has the documented default.
When the PC is bddc, the Jacobian is a MATIS and PCBDDC gets the fields and the near-null
space (plexem.solvers.mechanics_bddc; run/mech_scalable.opts).

Boundary conditions (``BoundaryCondition``): ``dirichlet`` (all or some components),
``normal`` (u.n = g on any labelled boundary part, exactly: a component constraint on faces
normal to a coordinate axis, a nodal change of basis elsewhere, plexem.fem.frames),
``traction`` (dead load, reference configuration), ``pressure`` (follower; its sign as in
docs/model.md, "Mechanics") and ``robin`` (springs); any number, on labelled boundary
parts.
"""

import numpy as np
from mpi4py import MPI

from plexem import options
from plexem.fem import mixed
from plexem.fem.assembly import Aux, Form
from plexem.fem.codegen import specialise
from plexem.fem.fields import deformation_gradients_at_points
from plexem.fem.space import ORDERINGS, DirichletBC, Field, FunctionSpace, NormalBC
from plexem.petsc import (
    init,
    snes_get_lag_preconditioner,
    snes_set_function_domain_error,
    snes_set_lag_preconditioner,
)
from plexem.physics import hyperelasticity as he
from plexem.physics import incompressible
from plexem.physics import materials as material_registry
from plexem.physics import mechanics_boundary as mb
from plexem.physics.activation import ACTIVATION, I_GAMMA0, I_K0
from plexem.physics.templates import stress_kernels
from plexem.solvers import mechanics_bddc
from plexem.solvers.nonlinear import NonlinearSolver, SolverDivergedError

PETSc = init()

BC_KINDS = ("dirichlet", "normal", "traction", "pressure", "robin")


class MechanicsError(RuntimeError):
    """Bad mechanics input (material, boundary condition), with a message naming it."""


class BoundaryCondition:
    """One boundary condition on the faces of ``label``.

    kind       one of BC_KINDS
    value      dirichlet: a 3-vector, or a function of (n x 3) coordinates -> (n x 3);
               normal: the normal displacement g (u.n, n the outward vertex normal), a
               number or a function of (coordinates, unit normals), both (n x 3) -> (n,);
               traction: the traction 3-vector t (kPa; P N = t);
               pressure: p_N (kPa), a number or a function of the time / load factor;
               robin: eta (kPa/cm) for a constant spring
    components dirichlet only: the constrained components (default all)
    eta_linear robin only: (eta_a, eta_b, axis, x_a, x_b) for eta linear in x_axis
    """

    def __init__(self, kind, label, value=0.0, components=None, eta_linear=None, name=None):
        if kind not in BC_KINDS:
            raise MechanicsError(f"boundary condition '{name or label}': unknown type '{kind}' "
                                 f"(known: {', '.join(BC_KINDS)})")
        self.kind, self.label, self.value = kind, label, value
        self.components = components
        self.eta_linear = eta_linear
        self.name = name or f"{kind}@{label}"


class _Reuse:
    """When a reused preconditioner is rebuilt: at the first
    iteration, every ``lag``-th Newton iteration after that (counted across solves with
    ``persists``, else from the first iteration of each solve; lag -1: never), and when
    ``refresh`` is set."""

    def __init__(self, lag, persists):
        self.lag, self.persists = lag, persists
        self.built = False
        self.age = 0
        self.refresh = False
        self.builds = 0

    def due(self, it):
        due = (not self.built or self.refresh or (it == 0 and not self.persists)
               or (self.lag > 0 and self.age >= self.lag))
        if due:
            self.built, self.refresh, self.age = True, False, 0
            self.builds += 1
        self.age += 1
        return due


class MechanicsSolver(NonlinearSolver):
    """Quasi-static incompressible hyperelasticity on ``mesh``.

    fibres     (ncells x 9) or (nverts x 9) local array of f0, s0, n0 (only f0, s0 are read;
               n0 = f0 x s0), per cell or per vertex (interpolated, re-orthonormalised)
    material   a name of plexem.physics.materials, ``material_values`` overriding defaults
    active     'strain' (paper), 'stress' (T_a = -active_stress_scale * xi along f0), 'none'
    activation_values  overrides of plexem.physics.activation.ACTIVATION (gamma0, K0)
    Body loads (manufactured solutions): ``set_body_load(vec)``, a global Vec subtracted
    from the residual times the load factor; ``set_load_path(path)`` for loads that are
    not linear in it.
    """

    def __init__(self, mesh, fibres, bcs=(), material=None, material_values=None,
                 active=None, active_stress_scale=None, activation_values=None,
                 prefix="mech_", quadrature_order=2, defaults=None, formulation=None):
        self.mesh = mesh
        self.formulation = formulation or options.get_string(
            prefix + "formulation", "two_field", choices=tuple(mixed.TEMPLATES))
        if self.formulation not in mixed.TEMPLATES:
            raise MechanicsError(f"-{prefix}formulation: unknown '{self.formulation}' "
                                 f"(known: {', '.join(mixed.TEMPLATES)})")
        # The condensed mixed loops of the formulation (plexem.fem.mixed), integrating the
        # incompressible u-p formulation of plexem.physics.incompressible.
        template = mixed.with_formulation(mixed.TEMPLATES[self.formulation], incompressible)
        self.augmented_lagrangian = options.get_real(prefix + "augmented_lagrangian", 0.0,
                                                     nonnegative=True)
        if self.augmented_lagrangian > 0.0:
            if self.formulation != "two_field":
                raise MechanicsError(f"-{prefix}augmented_lagrangian needs -{prefix}formulation "
                                     f"two_field (got {self.formulation})")
            template = mixed.with_augmented_lagrangian(template, he.K_AUGMENTED)
        # Arguments win over options; options over the laws' defaults.
        material = material or options.get_string(prefix + "material", "holzapfel_ogden")
        active = active or options.get_string(prefix + "active_model", "strain")
        if active_stress_scale is None:
            active_stress_scale = options.get_real(prefix + "active_stress_scale", 0.0)
        if active not in ("strain", "stress", "none"):
            raise MechanicsError(f"-{prefix}active_model: unknown '{active}' "
                                 "(known: strain, stress, none)")
        try:
            self.material = material_registry.get(material)
            pset = self.material.PARAMETERS
            values = {n: options.get_real(pset.prefix + n, pset.defaults[n])
                      for n in pset.names}
            values.update(material_values or {})
            prm = material_registry.parameter_array(self.material, values)
        except (KeyError, ValueError) as err:
            raise MechanicsError(f"-{prefix}material: {err.args[0]}") from None
        act = ACTIVATION.array(ACTIVATION.values(activation_values))
        consts = np.zeros(he.K_MATERIAL + len(prm))
        consts[he.K_ACTIVE_STRAIN] = 1.0 if active == "strain" else 0.0
        consts[he.K_GAMMA0] = act[I_GAMMA0]
        consts[he.K_K0] = act[I_K0]
        consts[he.K_ACTIVE_STRESS] = active_stress_scale if active == "stress" else 0.0
        consts[he.K_AUGMENTED] = self.augmented_lagrangian
        consts[he.K_MATERIAL:] = prm
        self.stress_residual, self.stress_jacobian = specialise(
            stress_kernels, {"material_energy": self.material.energy},
            ["stress_residual", "stress_jacobian"])
        consts[he.K_P_REF] = self._reference_pressure(consts)
        self.constants = consts
        self.bcs = list(bcs)
        self.load_factor = 1.0
        self.body_load = None
        self.load_path = None
        self._activation_start = None  # set by advance while it solves
        self._check_fibres(fibres)
        self._xi_full = np.zeros(mesh.num_vertices)
        dirichlet = self._dirichlet_conditions()
        # The dof numbering: a nested-dissection one (plexem.fem.ordering) is the elimination
        # order of a serial MUMPS factorisation (run/mech_lagged_lu.opts).  On several ranks
        # MUMPS orders the distributed matrix itself, so the numbering stays natural.
        ordering = options.get_string(prefix + "dof_ordering", "natural", choices=ORDERINGS)
        if mesh.comm.size > 1:
            ordering = "natural"
        self.space = FunctionSpace(mesh, [Field("displacement", "Q1", 3),
                                          Field("pressure", "P0", 1)], bcs=dirichlet,
                                   quadrature_order=quadrature_order, name="mechanics",
                                   ordering=ordering)
        nq = self.space.quadrature.points.shape[0]
        self._xi_aux = np.zeros((mesh.num_vertices, 1))
        if self._fibres_nodal:
            self.aux = Aux(mesh, nq, nodal=np.hstack([self._xi_aux, self.fibres]))
        else:
            self.aux = Aux(mesh, nq, nodal=self._xi_aux, cell=self.fibres)
        self._boundary_constants = []
        boundary = self._boundary_forms()
        form = Form(self.space, self.stress_residual, self.stress_jacobian, boundary=boundary,
                    constants=self.constants, aux=self.aux, template=template)
        self.linf_atol = options.get_real(prefix + "snes_linf_atol", 1e-7, nonnegative=True)
        self.linf_rtol = options.get_real(prefix + "snes_linf_rtol", 0.0, nonnegative=True)
        self.load_steps = options.get_int(prefix + "load_steps", 1, minimum=1)
        self.max_step_cuts = options.get_int(prefix + "max_step_cuts", 6, minimum=0)
        self.predictor_order = options.get_int(prefix + "predictor_order", 2, minimum=0)
        base = {"snes_type": "newtonls", "snes_linesearch_type": "bt", "snes_max_it": 50,
                "ksp_type": "preonly", "pc_type": "lu"}
        base.update(defaults or {})
        super().__init__(form, prefix, base)
        pc = self.snes.getKSP().getPC()
        # The Jacobian is symmetric for the two-field u-p method of a hyperelastic law with
        # conservative loads; a follower pressure, the Robin springs (their traction
        # -eta cof(F) u is not the gradient of an energy) and the three-field method (whose
        # pressure rows and columns differ) make it non-symmetric.
        self.symmetric_jacobian = self.formulation == "two_field" and \
            not any(bc.kind in ("pressure", "robin") for bc in self.bcs)
        if pc.getType() == "cholesky" and not self.symmetric_jacobian:
            raise MechanicsError(
                f"-{prefix}pc_type cholesky needs a symmetric Jacobian, and this one is not "
                f"({self._why_not_symmetric()}): use -{prefix}pc_type lu "
                f"(run/mech_direct.opts)")
        if pc.getType() in ("lu", "cholesky") and \
                not PETSc.Options().hasName(prefix + "pc_factor_mat_solver_type"):
            # PETSc's own LU has no pivoting for the zero pressure block: MUMPS by default.
            pc.setFactorSolverType("mumps")
        if pc.getType() in ("lu", "cholesky") and pc.getFactorSolverType() == "mumps" and \
                not PETSc.Options().hasName(prefix + "pc_factor_mat_ordering_type"):
            # Dofs numbered in elimination order: PETSc hands that order ("natural") to MUMPS
            # (ICNTL(7) = 1).  Otherwise MUMPS orders ("external"); without this, a solver
            # type set here rather than by options keeps PCFactor's default for PETSc's own
            # LU, SPARSPAK nested dissection, which PETSc would hand to MUMPS too (8^3 active
            # cube: 2.4 M factor entries, 3.2 times MUMPS' own).
            pc.setFactorOrdering("natural" if self.space.ordering != "natural" else "external")
        self._inverted = False
        if self.linf_atol > 0 or self.linf_rtol > 0:
            self.snes.setConvergenceTest(self._converged)
        self._setup_fieldsplit()
        if mechanics_bddc.is_bddc(pc):
            # PCBDDC needs the Jacobian unassembled across ranks: a MATIS of the same
            # element matrices (plexem.solvers.mechanics_bddc).
            aij = self.matrix
            self.matrix = mechanics_bddc.configure(
                self.snes, self.space, self._jacobian, (self.is_displacement, self.is_pressure),
                [v.getArray(readonly=True) for v in self._nullspace_vecs], prefix,
                self._owned_dof_coordinates())
            aij.destroy()
        # Reuse of the preconditioner over Newton iterations (-mech_snes_lag_preconditioner
        # k, with ..._persists across solves): decided here, not by PETSc's counter, so that
        # the decision is part of the solver's state (module doc, "Reuse").
        self.lag_preconditioner = snes_get_lag_preconditioner(self.snes)
        if self.lag_preconditioner == -2:  # built once, then never
            self.lag_preconditioner = -1
        self._reuse = _Reuse(self.lag_preconditioner, options.get_bool(
            prefix + "snes_lag_preconditioner_persists", False))
        self._keep_fnorm0 = False
        self.preconditioner_rebuilds = 0
        if self.lag_preconditioner != 1:
            snes_set_lag_preconditioner(self.snes, -1)
            self.snes.setUpdate(self._newton_update)
        # The time loop's state (advance): the last equilibria (time, solution), oldest
        # first, as many as the predictor needs, and the activation of the last one.
        self._xi_solved = np.zeros(mesh.num_vertices)
        self._equilibria = []
        self.solution = self.space.create_global_vec()
        self.solution.zeroEntries()
        self._last_good_factor = 0.0
        self.newton_iterations = []
        self.ksp_iterations = []
        self._cellq = specialise(template, {"residual_kernel": self.stress_residual},
                                 ["cell_quantities"])[0]

    # -- set-up ---------------------------------------------------------------------------
    def _reference_pressure(self, consts):
        """p_ref with G(I) = p_ref I at rest (xi = 0), from the law itself."""
        k = consts.copy()
        k[he.K_P_REF] = 0.0
        a = np.zeros(he.NAUX)
        a[he.A_FRAME:he.A_FRAME + 9] = np.eye(3).ravel()
        G = np.zeros((3, 3))
        self.stress_residual(np.eye(3), a, np.zeros(3), k, G, np.zeros(mixed.WORK_SIZE))
        if abs(G[0, 1]) + abs(G[0, 2]) + abs(G[1, 2]) > 1e-12 or np.ptp(np.diag(G)) > 1e-12:
            raise MechanicsError(f"material '{self.material.NAME}': the rest state's stress is "
                                 f"not spherical ({G.tolist()})")
        return float(G[0, 0])

    def _check_fibres(self, fibres):
        mesh = self.mesh
        fibres = np.ascontiguousarray(fibres, dtype=np.float64)
        if fibres.ndim != 2 or fibres.shape[1] != 9 or \
                fibres.shape[0] not in (mesh.num_cells, mesh.num_vertices):
            raise MechanicsError(f"fibres must be (ncells x 9) = ({mesh.num_cells}, 9) or "
                                 f"(nverts x 9) = ({mesh.num_vertices}, 9), got {fibres.shape}")
        f, s = fibres[:, 0:3], fibres[:, 3:6]
        nf, ns = np.linalg.norm(f, axis=1), np.linalg.norm(s, axis=1)
        if (nf < 1e-12).any() or (ns < 1e-12).any() or \
                (np.abs(np.einsum("ij,ij->i", f, s)) > 1e-6 * nf * ns).any():
            raise MechanicsError("fibres: f0 and s0 must be nonzero and orthogonal everywhere")
        self._fibres_nodal = fibres.shape[0] == mesh.num_vertices and \
            mesh.num_vertices != mesh.num_cells
        self.fibres = fibres

    def _dirichlet_conditions(self):
        out = []
        self._dirichlet_base = []
        for bc in self.bcs:
            if bc.kind == "dirichlet":
                comps = bc.components if bc.components is not None else (0, 1, 2)
                base = bc.value
                out.append(DirichletBC("displacement", bc.label, components=list(comps),
                                       value=self._scaled(base, comps)))
            elif bc.kind == "normal":
                out.append(NormalBC("displacement", bc.label, value=self._scaled_normal(bc.value)))
        return out

    def _scaled_normal(self, base):
        """A u.n value function (x, n) -> (n,) that follows the load factor."""
        def value(x, n):
            g = np.asarray(base(x, n), dtype=float).reshape(len(x)) if callable(base) else \
                np.full(len(x), float(base))
            return self._value_factor() * g
        return value

    def _scaled(self, base, comps):
        """A Dirichlet value function that follows the load factor."""
        def value(x):
            if callable(base):
                v = np.asarray(base(x), dtype=float).reshape(len(x), -1)
                if v.shape[1] == 3 and comps is not None:
                    v = v[:, list(comps)]
                return self._value_factor() * v
            v = np.broadcast_to(np.asarray(base, dtype=float), (3,)) if np.ndim(base) else \
                np.full(3, float(base))
            if comps is not None:
                v = v[list(comps)]
            return self._value_factor() * np.tile(v[:len(v)], (len(x), 1))
        return value

    def _value_factor(self):
        """What the body load and the Dirichlet / normal-displacement values are scaled by:
        the load factor, or 1 along a load path (set_load_path), which sets them itself,
        and in ``advance``, where the factor moves the activation only."""
        if self.load_path is not None or self._activation_start is not None:
            return 1.0
        return self.load_factor

    def _boundary_forms(self):
        forms = []
        for bc in self.bcs:
            if bc.kind in ("dirichlet", "normal"):
                continue
            self.mesh.boundary_faces(bc.label)  # fails clearly on a missing/interior label
            if bc.kind == "pressure":
                k = np.zeros(1)
                forms.append((bc.label, mb.follower_pressure_residual,
                              mb.follower_pressure_jacobian, k))
            elif bc.kind == "traction":
                k = np.zeros(3)
                forms.append((bc.label, mb.traction_residual, None, k))
            else:
                if bc.eta_linear is not None:
                    k = np.array(bc.eta_linear, dtype=float)
                    if k.shape != (5,) or k[4] == k[3]:
                        raise MechanicsError(f"robin condition '{bc.name}': eta_linear must be "
                                             "(eta_a, eta_b, axis, x_a, x_b) with x_a != x_b")
                else:
                    k = np.array([float(bc.value), 0.0, -1.0, 0.0, 1.0])
                if min(k[0], k[1] if k[2] >= 0 else k[0]) < 0:
                    raise MechanicsError(f"robin condition '{bc.name}': eta must be >= 0")
                forms.append((bc.label, mb.robin_residual, mb.robin_jacobian, k))
            self._boundary_constants.append((bc, k))
        return forms

    def _update_loads(self, t=None):
        lam = self.load_factor
        if self.load_path is not None:
            self.load_path(lam)
        loads = 1.0 if self._activation_start is not None else lam
        for bc, k in self._boundary_constants:
            if bc.kind == "pressure":
                v = bc.value(t if t is not None else lam) if callable(bc.value) else bc.value
                k[0] = (1.0 if callable(bc.value) else loads) * float(v)
            elif bc.kind == "traction":
                k[:] = loads * np.broadcast_to(np.asarray(bc.value, dtype=float), (3,))
        if self._activation_start is not None:
            # advance: from the last equilibrium's activation to the new one.
            start = self._activation_start
            self._xi_aux[:, 0] = start + lam * (self._xi_full - start)
        else:
            self._xi_aux[:, 0] = lam * self._xi_full
        if self._fibres_nodal:
            self.aux.nodal[:, 0] = self._xi_aux[:, 0]
        self.space.update_dirichlet()

    def _owned_values(self, displacement, pressure):
        """The owned global entries of a local Vec holding ``displacement`` (per vertex, 3
        components, or anything that broadcasts to that) and ``pressure`` (per cell), as
        the dofs carry them (no change of frame)."""
        s = self.space
        lvec = s.create_local_vec()
        gvec = s.create_global_vec()
        arr = lvec.getArray()
        arr[s.field_offsets(0)[:, None] + np.arange(3)] = displacement
        arr[s.field_offsets(1)] = pressure
        s.dm.localToGlobal(lvec, gvec, addv=PETSc.InsertMode.INSERT_VALUES)
        return gvec.getArray(readonly=True).copy()

    def _owned_field_marks(self):
        """The component index of each owned global dof (0..2 displacement, in the frame
        of a rotated vertex; 3 pressure)."""
        return self._owned_values(np.arange(3)[None, :], 3).round().astype(int)

    def _owned_dof_coordinates(self):
        """(owned dofs x 3) positions of the owned global dofs: a displacement dof's vertex,
        a pressure dof's cell centroid."""
        x = self.mesh.coordinates
        centroids = x[self.mesh.cell_vertices].mean(axis=1)
        return np.stack([self._owned_values(x[:, d:d + 1], centroids[:, d])
                         for d in range(3)], axis=1)

    def _rigid_body_modes(self, comp):
        """The owned displacement entries (comp < 3) of the 3 translations and 3 rotations,
        as global Vecs hold them (frame components at rotated vertices)."""
        s = self.space
        x = self.mesh.coordinates
        off = s.field_offsets(0)[:, None] + np.arange(3)
        lvec = s.create_local_vec()
        gvec = s.create_global_vec()
        fields = [np.broadcast_to(np.eye(3)[d], x.shape) for d in range(3)]
        for (i, j) in ((0, 1), (1, 2), (2, 0)):  # rotation in the (i, j) plane
            w = np.zeros_like(x)
            w[:, i], w[:, j] = -x[:, j], x[:, i]
            fields.append(w)
        modes = []
        for w in fields:
            lvec.zeroEntries()
            lvec.getArray()[off] = w
            s.local_to_global(lvec, gvec, add=False)
            modes.append(gvec.getArray(readonly=True)[comp < 3].copy())
        return modes

    def _setup_fieldsplit(self):
        pc = self.snes.getKSP().getPC()
        comp = self._owned_field_marks()
        rstart = self.residual_vec.getOwnershipRange()[0]
        comm = self.space.dm.comm
        iu = np.flatnonzero(comp < 3).astype(PETSc.IntType) + rstart
        ip = np.flatnonzero(comp == 3).astype(PETSc.IntType) + rstart
        self.is_displacement = PETSc.IS().createGeneral(iu, comm=comm)
        self.is_pressure = PETSc.IS().createGeneral(ip, comm=comm)
        # Rigid-body modes of the displacement dofs: 3 translations, 3 rotations.
        modes = self._rigid_body_modes(comp)
        vecs = []
        for m in modes:  # Gram-Schmidt, globally
            for v in vecs:
                m = m - comm.tompi4py().allreduce(float(m @ v)) * v
            m = m / np.sqrt(comm.tompi4py().allreduce(float(m @ m)))
            vecs.append(m)
        self._nullspace_vecs = []
        for m in vecs:
            v = PETSc.Vec().createMPI((len(m), PETSc.DECIDE), comm=comm)
            v.getArray()[:] = m
            self._nullspace_vecs.append(v)
        self.near_nullspace = PETSc.NullSpace().create(vectors=self._nullspace_vecs, comm=comm)
        self.is_displacement.compose("nearnullspace", self.near_nullspace)
        if pc.getType() == PETSc.PC.Type.FIELDSPLIT:
            pc.setFieldSplitIS(("displacement", self.is_displacement),
                               ("pressure", self.is_pressure))
            scale = options.get_real(self.prefix + "schur_pressure_mass", 0.0, nonnegative=True)
            if scale > 0.0:
                self.schur_preconditioner = self._pressure_mass(-1.0 / scale)
                pc.setFieldSplitSchurPreType(PETSc.PC.SchurPreType.USER,
                                             self.schur_preconditioner)

    def _pressure_mass(self, factor):
        """factor times the P0 pressure mass matrix (the cell volumes, diagonal) on the
        owned pressure dofs."""
        s = self.space
        lvec = s.create_local_vec()
        gvec = s.create_global_vec()
        lvec.zeroEntries()
        lvec.getArray()[s.field_offsets(1)] = factor * self.form.geometry.wdet.sum(axis=1)
        s.dm.localToGlobal(lvec, gvec, addv=PETSc.InsertMode.INSERT_VALUES)
        sub = gvec.getSubVector(self.is_pressure)
        diag = sub.copy()
        gvec.restoreSubVector(self.is_pressure, sub)
        n = diag.getLocalSize()
        mat = PETSc.Mat().createAIJ(((n, PETSc.DECIDE), (n, PETSc.DECIDE)), nnz=(1, 0),
                                    comm=s.dm.comm)
        mat.setUp()
        mat.setDiagonal(diag)
        mat.assemble()
        return mat

    # -- callbacks ------------------------------------------------------------------------
    def _residual(self, snes, x, f):
        self.form.assemble_residual(x, f)
        jmin = self.mesh.comm.allreduce(float(self.form.cell_status), op=MPI.MIN)
        self._jmin = jmin
        if not jmin > 0.0:
            # An inverted element: tell SNES the state is outside the domain (the line
            # search backtracks, or the step is cut).
            self._inverted = True
            snes_set_function_domain_error(snes)
            return
        if self.body_load is not None:
            f.axpy(-self._value_factor(), self.body_load)

    def _converged(self, snes, it, norms):
        fnorm = snes.getFunction()[0].norm(PETSc.NormType.NORM_INFINITY)
        if not np.isfinite(fnorm):
            return PETSc.SNES.ConvergedReason.DIVERGED_FNORM_NAN
        if it == 0 and not self._keep_fnorm0:
            self._fnorm0 = fnorm
        if fnorm < self.linf_atol:
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
        if fnorm < self.linf_rtol * self._fnorm0:
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_RELATIVE
        if it >= snes.getTolerances()[3]:
            return PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
        return PETSc.SNES.ConvergedReason.ITERATING

    # -- state ----------------------------------------------------------------------------
    def set_body_load(self, vec):
        """A fixed right-hand side (a global Vec of this space, e.g. the assembled body load
        of a manufactured solution), subtracted from the residual times the load factor;
        None removes it."""
        if vec is not None and vec.getSizes() != self.residual_vec.getSizes():
            raise MechanicsError(f"body load: a global Vec of sizes "
                                 f"{self.residual_vec.getSizes()} expected, got {vec.getSizes()}")
        self.body_load = vec

    def set_load_path(self, path):
        """Loads that do not scale linearly with the load factor: ``path(lam)`` is called
        before each load step (and each cut one) with its factor lam, and after a failure
        with the last converged one (possibly 0); it sets the body load (set_body_load's
        Vec, changed in place) and the values the Dirichlet and normal-displacement
        functions return for lam, which are then used as they stand, not times lam.
        Tractions, follower pressures and xi still scale with lam.  A manufactured
        solution needs it: its loads for the amplitude lam s are not lam times those for s
        (with Holzapfel-Ogden they grow exponentially in s), so scaling them linearly makes
        the early steps far harder than the last (the ring MMS at the paper's amplitude:
        an element inverted at factor 1/128 on 80 cells).  None removes the path."""
        if path is not None and not callable(path):
            raise MechanicsError(f"load path: a callable of the load factor expected, got "
                                 f"{path!r}")
        self.load_path = path

    def set_activation(self, xi):
        """Nodal xi (local vertex array) driving the active strain / stress."""
        xi = np.asarray(xi, dtype=float).reshape(-1)
        if xi.shape != (self.mesh.num_vertices,):
            raise MechanicsError(f"xi must have one value per local vertex "
                                 f"({self.mesh.num_vertices}), got {xi.shape}")
        self._xi_full[:] = xi

    def solve(self, t=None, where="", predictor=None):
        """Solve for the full loads, in ``-mech_load_steps`` steps from the last solution,
        halving a step that fails (Newton divergence or an inverted element) up to
        ``-mech_max_step_cuts`` times in a row, and doubling it again after each converged
        one up to the next load step (a linear solve that failed with a lagged, stale
        preconditioner first resumes Newton with a fresh one: ``preconditioner_rebuilds``);
        raises SolverDivergedError naming step, factor and residual history.  Returns the
        total Newton iterations, those of failed attempts included (``newton_iterations``:
        per converged step, a resumed attempt's included; ``failed_newton_iterations``: per
        failed attempt).  ``predictor``: a Vec to start the first attempt from (instead of
        the last solution, which a failed attempt goes back to)."""
        steps = 1 if self._activation_start is not None else self.load_steps
        start = self._last_good_factor if self._last_good_factor < 1.0 else 0.0
        if start == 0.0 and steps == 1:
            targets = [1.0]
        else:
            targets = list(np.linspace(start, 1.0, steps + 1)[1:]) if start < 1.0 else [1.0]
        total = 0
        lam_prev = start if start < 1.0 else 0.0
        good = self.solution.copy()
        # The last two converged (factor, state): the next step starts from their linear
        # extrapolation (a secant predictor), which saves most of the Newton iterations of
        # a continuation; a step that failed restarts from the last converged state.
        converged = [(lam_prev, good)]
        if predictor is not None:
            predictor.copy(self.solution)
        self.newton_iterations = []
        self.failed_newton_iterations = []
        self.ksp_iterations = []
        queue = list(targets)
        # No step shorter than max_step_cuts halvings of the first: a load the state cannot
        # pass (a limit point, an element about to invert) would otherwise be approached in
        # ever shorter converged steps, each resetting the count of cuts.
        min_step = (targets[0] - start) * 0.5 ** self.max_step_cuts
        cuts = 0
        resume = False  # go on from the current iterate (no predictor)
        carried = 0  # Newton iterations of this step before a resume
        while queue:
            lam = queue[0]
            self.load_factor = lam
            self._update_loads(t)
            self._inverted = False
            if cuts == 0 and len(converged) == 2 and not resume:
                (l0, u0), (l1, u1) = converged
                u1.copy(self.solution)
                self.solution.axpy((lam - l1) / (l1 - l0), u1 - u0)
            # A resumed attempt keeps the step's first residual for -mech_snes_linf_rtol.
            self._keep_fnorm0 = resumed = resume
            resume = False
            try:
                try:
                    its = super().solve(self.solution, where)
                finally:
                    self._restore_lag_preconditioner()
                self.newton_iterations.append(its + carried)
                self.ksp_iterations.append(self.snes.getLinearSolveIterations())
                total += its
                carried = 0
                queue.pop(0)
                good = self.solution.copy()
                converged = [converged[-1], (lam, good)]
                # After a cut the step grows back by 2 at a time: a jump to the next target
                # from a step that needed cutting mostly fails again, at full Newton cost.
                increment = lam - lam_prev
                if queue and queue[0] - lam > 2.0 * increment * (1.0 + 1e-12):
                    queue.insert(0, lam + 2.0 * increment)
                lam_prev = lam
                cuts = 0
            except SolverDivergedError as err:
                # The iterations of a failed attempt are spent too: they count.
                failed = self.snes.getIterationNumber()
                self.ksp_iterations.append(self.snes.getLinearSolveIterations())
                total += failed
                if self._stale_preconditioner_failed(carried, resumed):
                    # A lagged preconditioner (-mech_snes_lag_preconditioner: a factorisation
                    # reused over Newton iterations) went stale: Newton goes on from its
                    # last iterate (accepted, so admissible) with a fresh one before the
                    # step is halved.
                    self.refresh_preconditioner()
                    self.preconditioner_rebuilds += 1
                    resume = True
                    carried += failed  # part of this step's Newton iterations
                    continue
                self.failed_newton_iterations.append(failed + carried)
                carried = 0
                good.copy(self.solution)
                self.refresh_preconditioner()
                cuts += 1
                short = 0.5 * (lam - lam_prev) < min_step * (1.0 - 1e-12)
                if cuts > self.max_step_cuts or short:
                    why = " (an element inverted)" if self._inverted else ""
                    how = (f"a step of {lam - lam_prev:.3g}, the shortest allowed (the first "
                           f"halved {self.max_step_cuts} times)" if short and
                           cuts <= self.max_step_cuts else f"{self.max_step_cuts} step cuts")
                    self.load_factor = lam_prev
                    self._update_loads(t)
                    raise SolverDivergedError(
                        f"{self.prefix}: load step to factor {lam:.6g} failed{why} after "
                        f"{how} (last converged factor "
                        f"{lam_prev:.6g}; that state is kept): {err}") from None
                queue.insert(0, 0.5 * (lam_prev + lam))
        self._last_good_factor = 1.0
        return total

    # -- the time loop --------------------------------------------------------------------
    def advance(self, t, where=""):
        """The equilibrium for the activation set now (set_activation), at time t, from the
        last one: Newton starts from the polynomial through the last equilibria
        extrapolated to t (degree -mech_predictor_order, lower while fewer are known; from
        the last one at the first two calls), in one step; a step that fails is cut by
        moving the activation from the last equilibrium's to the new one in halved steps
        (-mech_max_step_cuts), the loads staying at their full value.  The preconditioner
        is reused across calls as -mech_snes_lag_preconditioner[_persists] says.  Returns
        the Newton iterations (``solve``)."""
        t = float(t)
        known = self._equilibria
        if known and not t > known[-1][0]:
            raise MechanicsError(f"{self.prefix}: advance to t = {t:g} after t = "
                                 f"{known[-1][0]:g}: the times must increase")
        predictor = self._extrapolate(t)
        self._activation_start = self._xi_solved
        self._last_good_factor = 1.0
        try:
            its = self.solve(t=t, where=where, predictor=predictor)
        finally:
            self._activation_start = None
            if predictor is not None:
                predictor.destroy()
        self._xi_solved = self._xi_full.copy()
        known.append((t, self.solution.copy()))
        while len(known) > self.predictor_order + 1:
            known.pop(0)[1].destroy()
        return its

    def _extrapolate(self, t):
        """The Lagrange polynomial through the last equilibria at t (None: start from the
        last solution)."""
        degree = min(self.predictor_order, len(self._equilibria) - 1)
        if degree < 1:
            return None
        points = self._equilibria[-(degree + 1):]
        times = [tj for tj, _ in points]
        predictor = self.solution.duplicate()
        predictor.zeroEntries()
        for j, (tj, uj) in enumerate(points):
            weight = np.prod([(t - ti) / (tj - ti) for i, ti in enumerate(times) if i != j])
            predictor.axpy(weight, uj)
        return predictor

    def deformation_gradients(self):
        """F = I + grad u at the quadrature points of every local cell, (ncells x nq x 9)
        (row-major 3 x 3), of the current solution."""
        return deformation_gradients_at_points(self.space, self.local_solution())

    # -- checkpoints ----------------------------------------------------------------------
    def checkpoint_state(self):
        """What the time loop's results depend on: {"vertex": {name: (nverts x k)},
        "cell": {name: (ncells x k)}, "data": {name: array}}: the solution (displacement at
        the vertices, pressure per cell), the last equilibria and their times, and the
        activation of the last one.  The preconditioner is rebuilt at the next Newton
        iteration (refresh_preconditioner), here and after restore_state, so that a
        restarted run continues as the uninterrupted one."""
        self.refresh_preconditioner()
        state = {"vertex": {"xi_solved": self._xi_solved[:, None].copy()}, "cell": {},
                 "data": {"equilibrium_times": np.array([tj for tj, _ in self._equilibria])}}
        vecs = [("solution", self.solution)]
        vecs += [(f"equilibrium{j}", u) for j, (_, u) in enumerate(self._equilibria)]
        for name, vec in vecs:
            lvec = self.space.global_to_local(vec)
            state["vertex"][name + "_displacement"] = \
                self.space.field_array(lvec, "displacement").copy()
            state["cell"][name + "_pressure"] = self.space.field_array(lvec, "pressure").copy()
            lvec.destroy()
        return state

    def restore_state(self, state):
        """Continue from ``checkpoint_state``'s dict (fields matched to this mesh)."""
        vertex, cell, data = state["vertex"], state["cell"], state["data"]
        times = [float(x) for x in np.asarray(data["equilibrium_times"]).ravel()]
        if len(times) > self.predictor_order + 1:
            times = times[-(self.predictor_order + 1):]
        first = len(np.asarray(data["equilibrium_times"]).ravel()) - len(times)
        names = ["solution"] + [f"equilibrium{first + j}" for j in range(len(times))]
        vecs = {}
        for name in names:
            if name + "_displacement" not in vertex:
                raise MechanicsError(f"{self.prefix}: restore_state: the checkpoint has no "
                                     f"'{name}' fields")
            u = np.asarray(vertex[name + "_displacement"], dtype=float)
            p = np.asarray(cell[name + "_pressure"], dtype=float).reshape(-1, 1)
            if u.shape != (self.mesh.num_vertices, 3) or p.shape[0] != self.mesh.num_cells:
                raise MechanicsError(f"{self.prefix}: restore_state: the checkpoint's fields "
                                     f"do not fit this mesh ({u.shape}, {p.shape})")
            lvec = self.space.create_local_vec()
            arr = lvec.getArray()
            arr[self.space.field_offsets(0)[:, None] + np.arange(3)] = u
            arr[self.space.field_offsets(1)] = p[:, 0]
            vec = self.solution if name == "solution" else self.space.create_global_vec()
            self.space.local_to_global(lvec, vec, add=False)
            lvec.destroy()
            vecs[name] = vec
        for _, u in self._equilibria:
            u.destroy()
        self._equilibria = [(tj, vecs[name]) for tj, name in zip(times, names[1:])]
        self._xi_solved = np.asarray(vertex["xi_solved"], dtype=float).reshape(-1).copy()
        self._xi_full[:] = self._xi_solved
        self.load_factor = 1.0
        self._last_good_factor = 1.0
        self._update_loads()
        self.refresh_preconditioner()

    def _newton_update(self, snes, it):
        """SNESSetUpdate hook, at the start of every Newton iteration: whether this
        iteration's Jacobian rebuilds the preconditioner (PETSc's lag -2: once, then -1)."""
        if self._reuse.due(it):
            snes_set_lag_preconditioner(self.snes, -2)

    @property
    def preconditioner_builds(self):
        """How many times the reused preconditioner was built."""
        return self._reuse.builds

    def refresh_preconditioner(self):
        """Rebuild the preconditioner (e.g. the LU factorisation) at the next Newton
        iteration, whatever the lag."""
        self._reuse.refresh = True

    def _restore_lag_preconditioner(self):
        # Newton may stop between a forced rebuild's request and its Jacobian.
        if self.lag_preconditioner != 1 and snes_get_lag_preconditioner(self.snes) != -1:
            snes_set_lag_preconditioner(self.snes, -1)
            self._reuse.refresh = True

    def _stale_preconditioner_failed(self, carried, resumed):
        """Whether the last attempt failed in a linear solve with a lagged preconditioner
        (built at an earlier Newton iterate), so that a fresh one may succeed: not when a
        fresh one failed at once (the first iteration of an attempt ``resumed`` after a
        rebuild), nor once the step has spent -mech_snes_max_it Newton iterations
        (``carried`` before this attempt)."""
        if self.lag_preconditioner == 1:
            return False
        if self.snes.getConvergedReason() != PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE:
            return False
        its = self.snes.getIterationNumber()
        if resumed and its == 0:
            return False
        return carried + its < self.snes.getTolerances()[3]

    def _why_not_symmetric(self):
        """Why ``symmetric_jacobian`` is False, for error messages."""
        why = ", follower pressure or Robin springs" if self.formulation == "two_field" else ""
        return f"formulation {self.formulation}{why}"

    # -- stability ------------------------------------------------------------------------
    def unstable_directions(self):
        """How many independent directions lower the energy of the current state on the
        incompressibility constraint: 0 for a stable equilibrium (a local minimum), k > 0
        for a saddle.

        The Jacobian K = [A C; C^T 0] (two-field u-p, the mass rows negated so K is
        symmetric) with C of full rank m = the number of pressure dofs has, by Sylvester's
        law of inertia, m + k negative eigenvalues, k being the number of negative
        eigenvalues of A on the kernel of C^T (the constrained Hessian of the energy).
        MUMPS' LDL^T of K counts them (INFOG(12), on any number of ranks).  Needs a
        symmetric Jacobian (``symmetric_jacobian``: two-field, conservative loads)."""
        if not self.symmetric_jacobian:
            raise MechanicsError(
                f"{self.prefix}: unstable_directions needs a symmetric Jacobian, and this "
                f"one is not ({self._why_not_symmetric()})")
        if not PETSc.Sys.hasExternalPackage("mumps"):
            raise MechanicsError(f"{self.prefix}: unstable_directions needs PETSc built "
                                 f"with MUMPS (its LDL^T counts the negative pivots)")
        jac = self.space.create_matrix()  # (the solver's own keeps its factorisation)
        self.form.assemble_jacobian(self.solution, jac)
        jac.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        ksp = PETSc.KSP().create(comm=jac.comm)
        try:
            ksp.setOperators(jac)
            ksp.setType("preonly")
            pc = ksp.getPC()
            pc.setType("cholesky")
            pc.setFactorSolverType("mumps")
            pc.setUp()
            factor = pc.getFactorMatrix()
            if factor.getMumpsInfog(28) > 0:  # null pivots: K singular, no inertia
                raise MechanicsError(f"{self.prefix}: the Jacobian is singular at this "
                                     f"state ({factor.getMumpsInfog(28)} null pivots)")
            negative = factor.getMumpsInfog(12)
        finally:
            ksp.destroy()
            jac.destroy()
        return negative - self.is_pressure.getSize()

    # -- outputs --------------------------------------------------------------------------
    def local_solution(self):
        return self.form.local_solution(self.solution)

    def cell_fields(self):
        """Per local cell: Kirchhoff stress Pi (ncells x 9), mean J, mean F (x 9), the fibre
        stretch sqrt(I4f) = |F f0| (with the cell's mean F and f0)."""
        uarr = self.local_solution()
        out = np.zeros((self.mesh.num_cells, mixed.NOUT))
        self._cellq(*self.form._cell_args(uarr), out)
        F = out[:, mixed.OUT_F:mixed.OUT_F + 9].reshape(-1, 3, 3)
        if self._fibres_nodal:
            f0 = self.fibres[self.mesh.cell_vertices][:, :, 0:3].mean(axis=1)
        else:
            f0 = self.fibres[:, 0:3]
        f0 = f0 / np.linalg.norm(f0, axis=1)[:, None]
        stretch = np.linalg.norm(np.einsum("cij,cj->ci", F, f0), axis=1)
        return {"stress": out[:, mixed.OUT_PI:mixed.OUT_PI + 9], "J": out[:, mixed.OUT_J],
                "F": out[:, mixed.OUT_F:mixed.OUT_F + 9], "fibre_stretch": stretch}

    def displacement(self):
        """Nodal displacement (nverts x 3, local) of the current solution."""
        lvec = self.space.create_local_vec()
        self.space.global_to_local(self.solution, lvec)
        return self.space.field_array(lvec, "displacement")

    def pressure(self):
        lvec = self.space.create_local_vec()
        self.space.global_to_local(self.solution, lvec)
        return self.space.field_array(lvec, "pressure")[:, 0]


__all__ = ["BoundaryCondition", "MechanicsSolver", "MechanicsError", "SolverDivergedError"]
