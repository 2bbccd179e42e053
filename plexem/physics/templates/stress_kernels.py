"""The mechanics stress kernels of a strain-energy law (plexem.physics.hyperelasticity):
``stress_residual`` (G) and ``stress_jacobian`` (G and dG/dF), the kernels of the
condensed mixed loops (plexem.fem.mixed).  A template: ``material_energy`` is a law's
``energy`` (plexem.physics.materials), bound by plexem.fem.codegen.specialise.
"""

import numba

from plexem.physics.hyperelasticity import (
    A_FRAME,
    A_XI,
    K_ACTIVE_STRESS,
    K_MATERIAL,
    K_P_REF,
    WORK_SIZE,
    active_strain_factors,
    add_active_stress,
    add_active_tangent,
    add_spherical,
    add_spherical_tangent,
    elastic_components,
    kirchhoff_stress,
    kirchhoff_tangent,
    material_frame,
    push_forward,
    scaled_frame,
)
from plexem.slots import material_energy
from plexem.views import scratch_view

# Layout of the work array: frame 0, E 9, W 18, T 27, FS 36, P 45, g 54, c 57, dpsi 63,
# d2psi 69 (6 x 6), cof 105, M 114, U 123, DB 132; 141 used.


@numba.njit(cache=True, inline="always")
def _stress(F, a, k, G, work):
    """G at one point (the work array keeps the frame, W, FS and d2psi for the tangent);
    returns the active stress T_a."""
    if work.shape[0] < WORK_SIZE:  # the scratch views below are unchecked
        raise ValueError("work: an array of WORK_SIZE numbers expected")
    frame = scratch_view(work, 0, (3, 3))
    E = scratch_view(work, 9, (3, 3))
    W = scratch_view(work, 18, (3, 3))
    g = scratch_view(work, 54, (3,))
    c = scratch_view(work, 57, (6,))
    dpsi = scratch_view(work, 63, (6,))
    d2psi = scratch_view(work, 69, (6, 6))
    material_frame(a, A_FRAME, frame)
    xi = a[A_XI]
    active_strain_factors(xi, k, g)
    scaled_frame(frame, g, E)
    push_forward(F, E, W)
    elastic_components(W, c)
    material_energy(c, k[K_MATERIAL:], dpsi, d2psi)
    kirchhoff_stress(W, E, dpsi, scratch_view(work, 45, (3, 3)), scratch_view(work, 27, (3, 3)),
                     G, scratch_view(work, 36, (3, 3)))
    # Active stress T_a = -scale * xi (xi < 0 in contraction), along the reference fibre.
    ta = -k[K_ACTIVE_STRESS] * xi
    if ta != 0.0:
        add_active_stress(F, frame[0], ta, G)
    if k[K_P_REF] != 0.0:
        add_spherical(F, k[K_P_REF], G, scratch_view(work, 105, (3, 3)))
    return ta


# Not inlined: each law's kernels compile once and every loop calls them (inlined, the law
# was compiled again into the residual, Jacobian and cell-quantities loops, most of a first
# run's start-up; the call per point costs the residual loop about 5 %, the Jacobian loop
# nothing measurable: docs/benchmarks.md).
@numba.njit(cache=True)
def stress_residual(F, a, x, k, G, work):
    """G(u) = dPsi/dF F^T at one point (a: xi and the frame, hyperelasticity.A_*; k: the
    constants, hyperelasticity.K_*; work: WORK_SIZE numbers of scratch)."""
    _stress(F, a, k, G, work)


@numba.njit(cache=True)
def stress_jacobian(F, a, x, k, G, dG, work):
    """G(u) and dG[i, m, k, L] = dG_im/dF_kL at one point (arguments as stress_residual)."""
    ta = _stress(F, a, k, G, work)
    frame = scratch_view(work, 0, (3, 3))
    d2psi = scratch_view(work, 69, (6, 6))
    kirchhoff_tangent(scratch_view(work, 18, (3, 3)), scratch_view(work, 9, (3, 3)),
                      scratch_view(work, 36, (3, 3)), d2psi, scratch_view(work, 114, (3, 3)),
                      scratch_view(work, 123, (3, 3)), scratch_view(work, 132, (3, 3)), dG)
    if ta != 0.0:
        add_active_tangent(F, frame[0], ta, dG)
    if k[K_P_REF] != 0.0:
        add_spherical_tangent(F, k[K_P_REF], dG, scratch_view(work, 105, (3, 3)))
