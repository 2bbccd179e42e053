"""The local (cell) dynamics of the thermo-electric model: the right-hand sides that the
EP solver treats explicitly, one node at a time (paper eqs. (2.4b), (2.7)).

    dv/dt  = f(v, n) / tau_v(T)      (+ I_ext and diffusion, added by the solver)
    dn/dt  = g(v, n) / tau_n(T)
    dxi/dt = l(xi, n) / tau_xi(T)
"""

import numba

from plexem.physics import activation, karma


@numba.njit(cache=True)
def cell_rhs(v, n, xi, temperature, kk, ka, out):
    """out[0:3] = (dv/dt, dn/dt, dxi/dt) without stimulus; kk, ka: Karma and activation
    constants (plexem.physics.karma.KARMA, plexem.physics.activation.ACTIVATION)."""
    out[0] = karma.reaction(v, n, kk) / karma.tau_v(temperature, kk)
    out[1] = karma.recovery(v, n, kk) / karma.tau_n(temperature, kk)
    out[2] = activation.shortening_rate(xi, n, ka) / activation.tau_xi(temperature, ka)


@numba.njit(cache=True)
def cell_rhs_nodes(state, temperature, kk, ka, out):
    """cell_rhs at every node: state and out are (nnodes x 3) arrays of (v, n, xi)."""
    for i in range(state.shape[0]):
        cell_rhs(state[i, 0], state[i, 1], state[i, 2], temperature[i], kk, ka, out[i])
