"""The single cell (0D): an ionic model (plexem.physics.cell_model) at one point,

    d(state)/dt = model.rhs(state) + I_ext(t) e_v,      state(0) = the model's resting state,
with I_ext the sum of the stimulus pulses that are on at t (start <= t < start + duration;
a pulse's region is meaningless in 0D and ignored), added to the rate of v.  Integrated by
a PETSc TS of prefix -cell_ on a sequential Vec of the model's states with an explicit RHS
function (configured by setFromOptions; defaults pushed under the prefix unless given):

  -cell_ts_type rk -cell_ts_rk_type 4 -cell_ts_dt 0.01 -cell_ts_adapt_type none
  -cell_ts_max_time 660 -cell_ts_exact_final_time matchstep

Classical RK4 with a fixed step suits the paper's model: it is not stiff at this step (its
fastest rate is |d(dxi/dt)/dxi| = 2 K1 |xi| / ((1 + n) tau_xi) < 5 /ms at 41 degC and
|df/dv| / tau_v < 2 /ms, far inside RK4's stability interval |lambda dt| < 2.78), so an
explicit method is right.  The Heaviside in g(v, n) makes the RHS discontinuous at
v = v_n: a step that straddles the crossing loses RK4's order there (its error is O(dt) per
crossing, like forward Euler's), while between crossings the solution is smooth and RK4
accurate.  An adaptive step is pointless across the jump: keep the step fixed and small.
"""

import math

import numpy as np

from plexem import options
from plexem.solvers.nonlinear import SolverDivergedError

PREFIX = "cell_"
TS_DEFAULTS = {
    "ts_type": "rk",
    "ts_rk_type": "4",
    "ts_dt": "0.01",
    "ts_adapt_type": "none",
    "ts_max_time": "660",
    "ts_exact_final_time": "matchstep",
    "ts_max_steps": "100000000",
}


def make_ts(prefix=PREFIX):
    """The TS of ``prefix`` on COMM_SELF, configured from the options database (the
    defaults above unless given)."""
    from petsc4py import PETSc

    options.register_prefix(prefix)
    for k, v in TS_DEFAULTS.items():
        options.set_default(prefix + k, v)
    ts = PETSc.TS().create(comm=PETSc.COMM_SELF)
    ts.setOptionsPrefix(prefix)
    ts.setProblemType(PETSc.TS.ProblemType.NONLINEAR)
    ts.setFromOptions()
    if ts.getTimeStep() <= 0:
        raise options.OptionError(f"-{prefix}ts_dt must be positive, got {ts.getTimeStep()}")
    if ts.getMaxTime() <= 0:
        raise options.OptionError(f"-{prefix}ts_max_time must be positive, got "
                                  f"{ts.getMaxTime()}")
    return ts


class _Recorder:
    """TS monitor: the time and the state after every step, in growing arrays."""

    def __init__(self, size, nstates):
        self.t = np.empty(size)
        self.u = np.empty((size, nstates))
        self.count = 0

    def __call__(self, ts, step, time, u):
        if self.count == len(self.t):
            self.t = np.concatenate([self.t, np.empty(len(self.t))])
            self.u = np.concatenate([self.u, np.empty_like(self.u)])
        self.t[self.count] = time
        self.u[self.count] = u.getArray(readonly=True)
        self.count += 1

    def arrays(self):
        return self.t[:self.count].copy(), self.u[:self.count].copy()


def integrate(model, temperature, constants, pulses, prefix=PREFIX):
    """Integrate ``model`` (an IonicModel) from rest at ``temperature`` (degC) with its
    ``constants`` (model.constants(...)) and stimulus ``pulses``; returns (t (n), state
    (n x nstates) after every step, from t = 0, info)."""
    from petsc4py import PETSc

    ts = make_ts(prefix)
    dt, tmax = ts.getTimeStep(), ts.getMaxTime()
    ns = model.nstates
    rates = model.rates([temperature], constants)
    stim = [(p.start, p.start + p.duration, p.amplitude) for p in pulses]
    reactions = model.reactions
    out = np.empty((1, ns))

    def rhs_function(ts, t, u, f):
        reactions(u.getArray(readonly=True).reshape(1, ns), rates, *constants, out)
        for start, end, amplitude in stim:
            if start <= t < end:
                out[0, 0] += amplitude
        f.setArray(out)

    u = PETSc.Vec().createSeq(ns, comm=PETSc.COMM_SELF)
    u.setArray(model.initial_state())
    ts.setRHSFunction(rhs_function, u.duplicate())
    rec = _Recorder(int(math.ceil(tmax / dt)) + 2, ns)
    ts.setMonitor(rec)

    def after_step(ts):
        # PETSc has read the TS's options after one step, but for -ts_view*, read at the end.
        options.check_after_solve(prefix, read_at_end=("ts_view", "ts_view_solution"))

    ts.setPostStep(after_step)
    ts.setTime(0.0)
    ts.setSolution(u)
    ts.solve(u)
    reason = ts.getConvergedReason()
    t, state = rec.arrays()
    info = {"ts_type": ts.getType(), "dt": dt, "max_time": tmax, "steps": ts.getStepNumber(),
            "final_time": ts.getTime(), "converged_reason": int(reason)}
    if ts.getType() == "rk":
        info["ts_rk_type"] = ts.getRKType()
    ts.destroy()
    u.destroy()
    bad = ~np.all(np.isfinite(state), axis=1)
    if bad.any():
        raise SolverDivergedError(f"single cell at T = {temperature:g} degC: the state is not "
                                  f"finite from t = {t[np.argmax(bad)]:g} ms on (-{prefix}"
                                  f"ts_type {info['ts_type']}, -{prefix}ts_dt {dt:g}: try a "
                                  f"smaller step)")
    if reason < 0:
        raise SolverDivergedError(f"single cell at T = {temperature:g} degC: TS diverged "
                                  f"(reason {reason}) at t = {info['final_time']:g} ms")
    if info["final_time"] < tmax * (1 - 1e-12):
        print(f"[single_cell] warning: stopped at t = {info['final_time']:g} ms before "
              f"-{prefix}ts_max_time {tmax:g} (-{prefix}ts_max_steps?)", flush=True)
    return t, state, info
