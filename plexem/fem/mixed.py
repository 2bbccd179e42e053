"""Condensed mixed loops: a displacement u (Q1, 3 components) - pressure p (P0) formulation
whose stress Pi lives in P0 symmetric tensors and is eliminated cell by cell (the loops are
the template plexem.fem.templates.mixed).

The loops integrate, never define, the formulation: its pointwise pieces come from a module
bound to the template's ``formulation`` slot (plexem.physics.incompressible: the equations,
the layout and the signs), with the functions FORMULATION_FUNCTIONS, and the law's stress G
and its derivative dG from the kernels

    residual_kernel(F, a, x, k, G, work)          G (3 x 3) at one point
    jacobian_kernel(F, a, x, k, G, dG, work)      and dG[i, m, k, L] = dG_im/dF_kL

with F the deformation gradient, a the auxiliary fields at the point, x the point, k the
constants and work a scratch array of WORK_SIZE numbers.  With the formulation's
kinematics (F, J), beta_b = spatial_gradient (per quadrature point), total_stress
Pi = Pi(G, p J) and constraint(J) = 0 tested with P0 pressures:

    int_K [Pi - Pi(G(u), p J)] : tau = 0    for all tau in P0 symmetric tensors,
    int Pi : grad(v) F^-T = sum_a (Pi beta_a) . v_a,    r_p = -int constraint(J).

Pi and tau are constant on each cell K, so the first equation gives Pi exactly (static
condensation of a cell-local field, no approximation), and since Pi(G, p J) is affine in
(G, J) with p constant on the cell,

    Pi_K = Pi(mean_K G, p mean_K J),          r_(a,i) = (Pi_K bbar_a)_i,   bbar_b = int_K beta_b.

The Jacobian: d r_(a,i)/d u_(b,k) = sum_m dPi_K[b,k]_im bbar_(a,m) - int_K (Pi_K beta_b)_i
beta_(a,k), with dPi_K[b,k] the cell mean of the formulation's stress_derivative; the
pressure column is -(mean_K J) bbar_a and the pressure row -int_K constraint_derivative.

``PROJECTED = False`` (TEMPLATE_TWO_FIELD) evaluates Pi = Pi(G, p J) at every quadrature
point instead, i.e. the classical Q1/P0 u-p element, whose element matrix sums
formulation.piola_tangent.  Why it exists: with Pi constant per cell, the element
stiffness only sees the cell means of the linearised stress, so at a stress-free state
(Pi_K = 0, where the geometric term vanishes) it has rank at most 6 for 24 displacement
dofs, like one-point integration: the Q1 hourglass modes have no stiffness (a cube at
rest: tests/test_mechanics.py, test_hourglass_modes...).

Augmented Lagrangian (two-field only, ``with_augmented_lagrangian``): the pressure seen by
the stress is p - augmented_shift(gamma, int_K J, |K|), gamma read from the constants at
the index K_AUGMENTED; the element Jacobian gains augmented_shift_derivative times
(int_K J beta_a)(int_K J beta_b).

``cell_quantities`` gives Pi_K, the cell means of J and F, for output (columns OUT_*).
"""

from plexem.fem.codegen import Template
from plexem.fem.templates import mixed as _template

WORK_SIZE = _template.WORK_SIZE
OUT_PI, OUT_J, OUT_F, NOUT = _template.OUT_PI, _template.OUT_J, _template.OUT_F, _template.NOUT
# What the module bound to ``formulation`` provides (plexem.physics.incompressible).
FORMULATION_FUNCTIONS = ("kinematics", "spatial_gradient", "total_stress", "first_piola",
                         "stress_derivative", "piola_tangent", "constraint",
                         "constraint_derivative", "augmented_shift",
                         "augmented_shift_derivative")

# The paper's three-field method (Pi in P0, condensed), and the Q1/P0 two-field u-p method
# with full quadrature (Pi at each point); ``formulation`` and the kernels are bound by the
# caller.
TEMPLATE = Template(_template, PROJECTED=True, K_AUGMENTED=-1)
TEMPLATE_TWO_FIELD = Template(_template, PROJECTED=False, K_AUGMENTED=-1)
TEMPLATES = {"three_field": TEMPLATE, "two_field": TEMPLATE_TWO_FIELD}


def with_formulation(template, module):
    """``template`` with the formulation ``module`` bound, after checking that it has
    FORMULATION_FUNCTIONS."""
    missing = [f for f in FORMULATION_FUNCTIONS if not hasattr(module, f)]
    if missing:
        raise TypeError(f"formulation {module.__name__} lacks {', '.join(missing)}")
    return template.bind(formulation=module)


def with_augmented_lagrangian(template, index):
    """``template`` reading the augmented-Lagrangian coefficient gamma from consts[index]."""
    return template.bind(K_AUGMENTED=int(index))
