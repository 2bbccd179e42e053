"""The ionic model interface: what a solver needs to know of the local (cell) dynamics.

An ``IonicModel`` names its state variables (the first is the membrane potential v, the
one variable that diffuses and that stimuli drive), its parameter sets (whose constants
arrays its compiled functions take, in order), its resting state, which state variable
drives the active strain of the mechanics, and two compiled functions over nodes:

    thermal_rates(temperature (n), *constants, out (n x nstates))
        out[i, s] = 1 / tau_s(T_i), the thermal factor of state s (fixed in time);
    reactions(state (n x nstates), rates (n x nstates), *constants, out (n x nstates))
        out[i, s] = (reaction law of s at node i) * rates[i, s], d(state)/dt without
        stimulus and diffusion.

The EP tissue solver (plexem.solvers.ep) and the single cell (plexem.solvers.single_cell)
both evaluate a model through ``rates`` and ``rhs``; ``MODELS`` lists the models, so that a
solver or a test can loop over them.  The style is that of the cell models of cardiac
packages such as fenics-beat and simcardems: initial state, parameters, right-hand side.

KARMA_ACTIVATION, the paper's thermo-electric model (eqs. (2.5b), (2.6), (2.9), (2.10)):

    dv/dt  = f(v, n) / tau_v(T)      (+ I_ext and diffusion, added by the solver)
    dn/dt  = g(v, n) / tau_n(T)
    dxi/dt = l(xi, n) / tau_xi(T)
with f, g, tau_v, tau_n of plexem.physics.karma and l, tau_xi of plexem.physics.activation;
xi drives the active strain (plexem.physics.activation.active_strains).
"""

import numba
import numpy as np

from plexem.physics import activation, karma


class IonicModel:
    """A cell model (module docstring): ``name``, ``states``, ``parameter_sets``,
    ``active_strain_state``, ``rest`` (the resting state) and the compiled
    ``thermal_rates`` and ``reactions``."""

    def __init__(self, name, states, parameter_sets, active_strain_state, thermal_rates,
                 reactions, rest=None):
        self.name = name
        self.states = tuple(states)
        self.parameter_sets = tuple(parameter_sets)
        if active_strain_state is not None and active_strain_state not in self.states:
            raise ValueError(f"{name}: the active strain state {active_strain_state!r} is "
                             f"not one of {self.states}")
        self.active_strain_state = active_strain_state
        self.thermal_rates = thermal_rates
        self.reactions = reactions
        self.rest = np.zeros(len(self.states)) if rest is None else \
            np.asarray(rest, dtype=float).reshape(len(self.states))

    @property
    def nstates(self):
        return len(self.states)

    def index(self, state):
        """Position of a state variable in the state layout."""
        return self.states.index(state)

    def initial_state(self):
        """The resting state (a new array of nstates values)."""
        return self.rest.copy()

    def constants(self, values=None):
        """The constants arrays, one per parameter set, from ``values``: None (the
        defaults), or a sequence with one {name: value} (or None) per parameter set."""
        values = values or [None] * len(self.parameter_sets)
        if len(values) != len(self.parameter_sets):
            raise ValueError(f"{self.name}: {len(values)} parameter dicts for "
                             f"{len(self.parameter_sets)} parameter sets")
        return tuple(p.array(p.values(v)) for p, v in zip(self.parameter_sets, values))

    def rates(self, temperature, constants):
        """(n x nstates) thermal factors 1/tau at the temperatures (an array of n)."""
        temperature = np.ascontiguousarray(temperature, dtype=np.float64).reshape(-1)
        out = np.empty((len(temperature), self.nstates))
        self.thermal_rates(temperature, *constants, out)
        return out

    def rhs(self, state, rates, constants, out):
        """out = d(state)/dt of the cell dynamics at every node (no stimulus, no
        diffusion); state, rates, out: (n x nstates) arrays."""
        self.reactions(state, rates, *constants, out)
        return out


@numba.njit(cache=True)
def karma_thermal_rates(temperature, kk, ka, out):
    """(1/tau_v, 1/tau_n, 1/tau_xi) at every node's temperature."""
    for i in range(temperature.shape[0]):
        out[i, 0] = 1.0 / karma.tau_v(temperature[i], kk)
        out[i, 1] = 1.0 / karma.tau_n(temperature[i], kk)
        out[i, 2] = 1.0 / activation.tau_xi(temperature[i], ka)


@numba.njit(cache=True)
def karma_reactions(state, rates, kk, ka, out):
    """(f(v, n), g(v, n), l(xi, n)) times the thermal factors, at every node."""
    for i in range(state.shape[0]):
        v, n, xi = state[i, 0], state[i, 1], state[i, 2]
        out[i, 0] = karma.reaction(v, n, kk) * rates[i, 0]
        out[i, 1] = karma.recovery(v, n, kk) * rates[i, 1]
        out[i, 2] = activation.shortening_rate(xi, n, ka) * rates[i, 2]


KARMA_ACTIVATION = IonicModel(
    "karma_activation", ("v", "n", "xi"), (karma.KARMA, activation.ACTIVATION), "xi",
    karma_thermal_rates, karma_reactions)

MODELS = {m.name: m for m in (KARMA_ACTIVATION,)}
