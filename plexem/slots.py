"""Placeholders of the code templates: the names ``plexem.fem.codegen.specialise`` binds.

A template (plexem/fem/templates/, plexem/physics/templates/) is an ordinary module whose
kernels and compile-time constants come from one import of this module, e.g.

    from plexem.slots import jacobian_kernel, jacobian_kernel_reads

``specialise`` writes a copy of the template in which only that import is replaced by the
bound names (a kernel imported by module and name, a module imported, a constant as a
literal) and loads the copy; names left unbound stay imported from here.  So a template
reads, lints and imports like any module, and compiling one of its functions without
specialising it fails with a numba typing error naming the placeholder (calling one from
Python raises SlotError).
"""

__all__ = ["Slot", "SlotError"]


class SlotError(RuntimeError):
    """A placeholder of plexem.slots was used without being bound by specialise."""


class Slot:
    """A name a template leaves to ``plexem.fem.codegen.specialise``; ``doc`` says what is
    bound to it."""

    def __init__(self, name, doc):
        self.name = name
        self.__doc__ = doc

    def _error(self):
        return SlotError(f"'{self.name}' is a placeholder of plexem.slots ({self.__doc__}): "
                         "specialise the template (plexem.fem.codegen.specialise) that "
                         "uses it")

    def __call__(self, *args, **kwargs):
        raise self._error()

    def __repr__(self):
        return f"<plexem.slots.{self.name}>"


def _register_with_numba():
    """numba's typing of a placeholder fails with the SlotError message."""
    try:
        from numba.core.errors import TypingError
        from numba.extending import typeof_impl
    except ImportError:  # pragma: no cover  (numba moved its internals: a plainer error)
        return

    @typeof_impl.register(Slot)
    def _typeof_slot(val, c):
        raise TypingError(str(val._error()))


_register_with_numba()


def _slot(name, doc):
    __all__.append(name)
    return Slot(name, doc)


# Pointwise kernels of the generic loops (signatures in plexem.fem.loops) and, for the
# Jacobian kernels, which of their parameters they read (plexem.fem.codegen.kernel_reads).
residual_kernel = _slot("residual_kernel", "a cell residual kernel")
jacobian_kernel = _slot("jacobian_kernel", "a cell Jacobian kernel")
jacobian_kernel_reads = _slot("jacobian_kernel_reads", "the parameters jacobian_kernel reads")
boundary_residual_kernel = _slot("boundary_residual_kernel", "a boundary-face residual kernel")
boundary_jacobian_kernel = _slot("boundary_jacobian_kernel", "a boundary-face Jacobian kernel")
boundary_jacobian_kernel_reads = _slot("boundary_jacobian_kernel_reads",
                                       "the parameters boundary_jacobian_kernel reads")
functional_kernel = _slot("functional_kernel", "a cell functional kernel")
boundary_functional_kernel = _slot("boundary_functional_kernel",
                                   "a boundary-face functional kernel")
# The condensed mixed loops (plexem.fem.templates.mixed).
formulation = _slot("formulation", "the module of the formulation's pointwise functions, "
                                   "e.g. plexem.physics.incompressible")
PROJECTED = _slot("PROJECTED", "True: the stress is projected on P0 per cell (three-field); "
                               "False: it is evaluated at each point (two-field)")
K_AUGMENTED = _slot("K_AUGMENTED", "the index of the augmented-Lagrangian coefficient in the "
                                   "constants, or -1 for none")
# Physics kernel templates (plexem.physics.templates).
material_energy = _slot("material_energy", "a strain-energy law's energy(c, prm, dpsi, d2psi)")
stress_kernel = _slot("stress_kernel", "a stress kernel stress_residual(F, a, x, k, G, work)")
