"""The segregated thermo-electro-mechanical scheme (docs/model.md, "Coupling"; the paper's
Algorithm 1).

Every EP step advances (v, n, xi) (plexem.solvers.ep, TS ARKIMEX).  After every
``-coupling_mechanics_every`` N-th step (default 5, the paper's) the mechanics
(plexem.solvers.mechanics) takes the nodal xi of that moment, solves for the new
equilibrium from the previous (u, p), and, with ``-coupling_feedback 1`` (the default), the
EP diffusion uses D(v, F) with that F at its own Gauss points until the next mechanics
solve: the EP Jacobian is rebuilt at once, the next Newton iteration sees the new F.
``-coupling_feedback 0`` keeps F = I in the EP (the paper's runs: no mechano-electric
feedback); the EP fields are then those of the EP alone, bit for bit.

Both solvers live on one mesh, each with its own section; the coupling only moves two
arrays (xi at the vertices, F at the Gauss points) and calls the solvers in order.  Or the
EP lives on the mechanics mesh refined (MechanicsOnRefinedMesh, the experiments'
-coupling_ep_refine): the mechanics takes xi at its vertices, which are EP vertices, and the
EP takes F of the coarse displacement at its own Gauss points.  A
mechanics failure stops the run with a CouplingError naming the step, the time, the load
history and the Newton residuals; what was written before stays (checkpoints are written
atomically by plexem.io.checkpoint).

Options (prefix ``coupling_``):
  -coupling_mechanics_every N   EP steps per mechanics solve (positive; default 5)
  -coupling_feedback 1|0        F into the EP diffusion (default 1)
"""

import time

import numpy as np

from plexem import options
from plexem.fem.fields import deformation_gradients_at_points
from plexem.fem.space import Field, FunctionSpace
from plexem.mesh.transfer import RefinementTransfer
from plexem.petsc import init
from plexem.solvers.nonlinear import SolverDivergedError

PETSc = init()

STAGES = {name: PETSc.Log.Stage(name) for name in ("EP", "Mechanics", "Output")}


class CouplingError(SolverDivergedError):
    """The mechanics failed inside the coupled time loop; the message has the step, the
    time, the load history and the residuals."""


class MechanicsOnRefinedMesh:
    """A MechanicsSolver on a coarse mesh seen from the EP's finer one (``fine`` =
    plexem.mesh.refine.refine_mesh(mechanics.mesh, 1)): what CoupledSolver and the
    experiments ask of the mechanics, with fields on the fine mesh.  xi is injected at the
    coarse vertices; F = I + grad u of the coarse Q1 displacement at the fine Gauss points
    (the fine Q1 interpolant of u equals it on each fine cell); u at the fine vertices is
    that interpolant, p, the stress and J the parent cell's.  Checkpoints carry the state on
    the fine mesh (vertex fields interpolated, cell fields the parent's) and restore it by
    injection.  Everything else is the MechanicsSolver's own (``solver``)."""

    def __init__(self, mechanics, fine):
        self.solver = mechanics
        self.mesh = fine
        self.transfer = RefinementTransfer(mechanics.mesh, fine)
        self._space = FunctionSpace(fine, [Field("displacement", "Q1", 3)],
                                    quadrature_order=mechanics.space.quadrature.order)
        # The fine space's local array and where each vertex's u goes in it.
        lvec = self._space.create_local_vec()
        self._local = np.zeros(lvec.getLocalSize())
        lvec.destroy()
        self._u_dofs = self._space.field_offsets(0)[:, None] + np.arange(3)

    def __getattr__(self, name):
        return getattr(self.solver, name)

    def set_activation(self, xi):
        self.solver.set_activation(self.transfer.inject(np.asarray(xi).reshape(-1)))

    def displacement(self):
        return self.transfer.prolong(self.solver.displacement())

    def pressure(self):
        return self.transfer.cell_values(self.solver.pressure())

    def cell_fields(self):
        return {k: self.transfer.cell_values(v) for k, v in self.solver.cell_fields().items()}

    def deformation_gradients(self):
        self._local[self._u_dofs] = self.displacement()
        return deformation_gradients_at_points(self._space, self._local)

    def checkpoint_state(self):
        state = self.solver.checkpoint_state()
        return {"vertex": {k: self.transfer.prolong(v) for k, v in state["vertex"].items()},
                "cell": {k: self.transfer.cell_values(v) for k, v in state["cell"].items()},
                "data": state["data"]}

    def restore_state(self, state):
        self.solver.restore_state({
            "vertex": {k: self.transfer.inject(v) for k, v in state["vertex"].items()},
            "cell": {k: self.transfer.restrict_cells(v) for k, v in state["cell"].items()},
            "data": state["data"]})


class CoupledSolver:
    """EP and mechanics on one mesh, advanced by the segregated scheme (module doc).

    ``ep``: an EPSolver built with a per-point deformation (ncells x nq x 9) at the
    mechanics' quadrature points; ``mechanics``: a MechanicsSolver on the same mesh.
    Statistics per mechanics solve: ``mechanics_log`` (step, time, Newton and Krylov
    iterations, preconditioner rebuilds, seconds).
    """

    def __init__(self, ep, mechanics, prefix="coupling_"):
        if ep.mesh is not mechanics.mesh:
            raise ValueError("the EP and the mechanics must share one mesh")
        self.ep, self.mechanics, self.prefix = ep, mechanics, prefix
        if ep.model.active_strain_state is None:
            raise ValueError(f"the cell model '{ep.model.name}' has no state that drives "
                             f"the active strain")
        self._xi = ep.model.index(ep.model.active_strain_state)
        self.every = options.get_int(prefix + "mechanics_every", 5, minimum=1)
        self.feedback = options.get_bool(prefix + "feedback", True)
        nq = ep.vspace.quadrature.points.shape[0]
        if mechanics.space.quadrature.points.shape[0] != nq:
            raise ValueError("the EP and the mechanics must use the same Gauss rule")
        self.step = 0
        self.time = 0.0
        self.mechanics_log = []
        self.seconds = {"ep": 0.0, "mechanics": 0.0, "output": 0.0}
        self._observe = None

    # -- the time loop ----------------------------------------------------------------------
    def run(self, t_end, dt, observe=None, t0=0.0, step0=0):
        """Advance from (t0, step0) to t_end with steps dt; ``observe(coupled, t)`` after
        every EP step (and after the mechanics solve of that step); True stops the run.
        Returns the final time."""
        self.step, self.time = int(step0), float(t0)
        self._observe = observe
        self._last = time.perf_counter()
        STAGES["EP"].push()
        try:
            t = self.ep.run(t_end, dt, self._after_step, t0=t0)
        finally:
            STAGES["EP"].pop()
            self.seconds["ep"] += time.perf_counter() - self._last
        return t

    def _after_step(self, ep, t):
        now = time.perf_counter()
        self.seconds["ep"] += now - self._last
        self.step += 1
        self.time = t
        if self.step % self.every == 0:
            self.update_mechanics(t)
        stop = False
        if self._observe is not None:
            start = time.perf_counter()
            STAGES["Output"].push()
            try:
                stop = bool(self._observe(self, t))
            finally:
                STAGES["Output"].pop()
                self.seconds["output"] += time.perf_counter() - start
        self._last = time.perf_counter()
        return stop

    def update_mechanics(self, t):
        """The mechanics for the current xi, then F into the EP (with feedback)."""
        start = time.perf_counter()
        STAGES["Mechanics"].push()
        ms = self.mechanics
        builds = ms.preconditioner_builds
        try:
            ms.set_activation(self.ep.local_fields()[:, self._xi])
            try:
                newton = ms.advance(t)
            except SolverDivergedError as err:
                raise CouplingError(
                    f"mechanics failed after EP step {self.step}, t = {t:.6g} ms: {err}; "
                    f"mechanics solves before it: {self._history_text()}") from None
            if self.feedback:
                # set_deformation makes the EP rebuild its Jacobian at the next iteration.
                self.ep.set_deformation(ms.deformation_gradients())
        finally:
            STAGES["Mechanics"].pop()
        seconds = time.perf_counter() - start
        self.seconds["mechanics"] += seconds
        self.mechanics_log.append({
            "step": self.step, "time": t, "newton": int(newton),
            "ksp": int(sum(ms.ksp_iterations)),
            "load_steps": len(ms.newton_iterations),
            "preconditioner_builds": int(ms.preconditioner_builds - builds),
            "seconds": seconds})

    def _history_text(self, last=5):
        log = self.mechanics_log[-last:]
        if not log:
            return "none"
        return "; ".join(f"step {e['step']} (t = {e['time']:.6g} ms): {e['newton']} Newton, "
                         f"{e['ksp']} Krylov" for e in log)

    def restore_state(self, ep_state, mechanics_state):
        """Continue from the solvers' checkpoint_state dicts: the mechanics first, then (with
        feedback) its F into the EP, which has used it since that solve and rebuilds its saved
        Jacobian with the F it holds, then the EP."""
        self.mechanics.restore_state(mechanics_state)
        if self.feedback:
            self.ep.set_deformation(self.mechanics.deformation_gradients())
        self.ep.restore_state(ep_state)

    # -- statistics -------------------------------------------------------------------------
    def statistics(self):
        """Newton and Krylov counts per mechanics solve and the time per phase."""
        log = self.mechanics_log
        newton = [e["newton"] for e in log]
        ksp = [e["ksp"] for e in log]
        return {
            "mechanics_solves": len(log),
            "newton_per_mechanics_solve": float(np.mean(newton)) if log else 0.0,
            "ksp_per_newton": float(sum(ksp) / max(1, sum(newton))),
            "newton_max": int(max(newton)) if log else 0,
            "ep_newton_per_step": float(np.mean(self.ep.newton_its)) if self.ep.newton_its
            else 0.0,
            "ep_ksp_per_step": float(np.mean(self.ep.ksp_its)) if self.ep.ksp_its else 0.0,
            "ep_seconds": self.seconds["ep"], "mechanics_seconds": self.seconds["mechanics"],
            "output_seconds": self.seconds["output"],
        }
