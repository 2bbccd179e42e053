"""A SNES around a Form, configured from the options database under a prefix.

Code defaults are pushed under the prefix before setFromOptions, so an options file or the
command line always wins.  A diverged solve raises SolverDivergedError with the reason and
the residual history, instead of returning a wrong answer.
"""

from plexem import options
from plexem.options import set_default
from plexem.petsc import init

PETSc = init()


class SolverDivergedError(RuntimeError):
    """Newton (or its linear solver) did not converge; the message says how and when."""


class NonlinearSolver:
    """SNES(prefix) solving form.residual(u) = 0 with form's Jacobian.

    ``defaults`` maps option names without the prefix (``ksp_type``) to values.
    """

    def __init__(self, form, prefix, defaults=None):
        if not prefix or not prefix.endswith("_"):
            raise ValueError(f"options prefix must end with '_', got '{prefix}'")
        self.form = form
        self.prefix = prefix
        options.register_prefix(prefix)
        space = form.space
        for key, val in (defaults or {}).items():
            set_default(prefix + key, val)
        self.snes = PETSc.SNES().create(comm=space.dm.comm)
        self.snes.setOptionsPrefix(prefix)
        self.snes.setDM(space.dm)
        self.residual_vec = space.create_global_vec()
        self.matrix = space.create_matrix()
        self.matrix.setOptionsPrefix(prefix)
        self.snes.setFunction(self._residual, self.residual_vec)
        self.snes.setJacobian(self._jacobian, self.matrix, self.matrix)
        # Each solve's own history (reset at every SNESSolve).
        self.snes.setConvergenceHistory(reset=True)
        self.snes.setFromOptions()
        self.history = []

    def _residual(self, snes, x, f):
        self.form.assemble_residual(x, f)

    def _jacobian(self, snes, x, jmat, pmat):
        self.form.assemble_jacobian(x, pmat)
        if jmat != pmat:
            jmat.assemble()

    def solve(self, u, where=""):
        """Solve in place from the initial guess u; raise SolverDivergedError on failure."""
        comm = self.snes.getComm()
        options.check_before_solve(comm)
        self.snes.solve(None, u)
        if self.snes.getIterationNumber() > 0 or self.snes.getLinearSolveIterations() > 0:
            # A Newton iteration set the linear solver up: PETSc has read all its options.
            options.check_after_solve(self.prefix, comm)
        reason = self.snes.getConvergedReason()
        hist = self.snes.getConvergenceHistory()[0]
        self.history = list(hist)
        if reason <= 0:
            name = snes_reason_name(reason)
            raise SolverDivergedError(
                f"{self.prefix}snes diverged{' ' + where if where else ''}: {name} after "
                f"{self.snes.getIterationNumber()} Newton iterations; residual norms "
                + _history_text(hist))
        return self.snes.getIterationNumber()


def _history_text(hist, head=3, tail=8):
    """Residual norms, the middle of a long history elided."""
    norms = [f"{r:.3e}" for r in hist]
    if len(norms) > head + tail + 1:
        norms = norms[:head] + [f"... ({len(norms) - head - tail} more)"] + norms[-tail:]
    return ", ".join(norms)


def snes_reason_name(reason):
    """The name of a SNESConvergedReason value (``DIVERGED_LINE_SEARCH``), or the number."""
    names = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items()
             if isinstance(v, int) and not k.startswith("_")}
    return names.get(reason, str(reason))
