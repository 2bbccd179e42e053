"""Taylor test of a residual/Jacobian pair.

For a consistent Jacobian, e(h) = |F(u + h du) - F(u) - h J(u) du| falls like h^2; with a
wrong one it falls like h.  Used by every solver's tests (see PETSc's -snes_test_jacobian
for the matrix-level check; this one checks the full pair along a direction).
"""

import numpy as np


def taylor_test(residual, jacobian, u, du, steps=(1e-2, 5e-3, 2.5e-3, 1.25e-3, 6.25e-4)):
    """Return (h, errors, slopes, first-order errors) for F(u + h du) around u.

    ``residual(x, r)`` fills global Vec r; ``jacobian(x, mat)`` assembles mat at x and
    returns it.  ``u``, ``du`` are global Vecs (not modified).  Slopes are the log-log slopes
    between successive h (2 for a correct Jacobian, until round-off dominates).
    """
    r0 = u.duplicate()
    residual(u, r0)
    mat = jacobian(u, None)
    jdu = u.duplicate()
    mat.mult(du, jdu)
    x = u.duplicate()
    rh = u.duplicate()
    errors, first = [], []
    for h in steps:
        u.copy(x)
        x.axpy(h, du)
        residual(x, rh)
        rh.axpy(-1.0, r0)
        first.append(rh.norm())
        rh.axpy(-h, jdu)
        errors.append(rh.norm())
    h = np.asarray(steps)
    errors = np.asarray(errors)
    slopes = np.diff(np.log(errors)) / np.diff(np.log(h))
    for v in (r0, jdu, x, rh):
        v.destroy()
    return h, errors, slopes, np.asarray(first)
