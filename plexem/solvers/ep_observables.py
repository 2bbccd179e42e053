"""What an EP run measures, computed in parallel from the solver's state after each step:
activation times (first upward crossing of a threshold at every node, linear in time),
time series at probe points (Q1 interpolation), and from those the conduction velocity
between two points and the action potential duration (upward to downward crossing).
"""

import numpy as np

from plexem.fem.probes import Probes


def crossing_times(t, values, threshold, upward=True):
    """Times where ``values`` (a sampled signal) crosses ``threshold``, linear in time."""
    t = np.asarray(t)
    v = np.asarray(values) - threshold
    if upward:
        idx = np.flatnonzero((v[:-1] < 0) & (v[1:] >= 0))
    else:
        idx = np.flatnonzero((v[:-1] >= 0) & (v[1:] < 0))
    frac = -v[idx] / (v[idx + 1] - v[idx])
    return t[idx] + frac * (t[idx + 1] - t[idx])


def action_potential_durations(t, v, threshold):
    """APD of every complete beat: each upward crossing to the next downward one."""
    ups = crossing_times(t, v, threshold, upward=True)
    downs = crossing_times(t, v, threshold, upward=False)
    out = []
    for u in ups:
        later = downs[downs > u]
        if later.size:
            out.append(float(later[0] - u))
    return out


class ActivationTimes:
    """First time v crosses ``threshold`` upward at each owned node (inf: not yet)."""

    def __init__(self, solver, threshold=1.0):
        self.solver = solver
        self.threshold = float(threshold)
        self.times = np.full(len(solver.owned_vertices), np.inf)
        self._v = solver.owned_state()[:, 0].copy()
        self._t = None

    def update(self, t):
        v = self.solver.owned_state()[:, 0]
        if self._t is not None:
            thr = self.threshold
            up = (self._v < thr) & (v >= thr) & np.isinf(self.times)
            frac = (thr - self._v[up]) / (v[up] - self._v[up])
            self.times[up] = self._t + frac * (t - self._t)
        self._v[:] = v
        self._t = t

    def vertex_field(self):
        """Activation times at the local vertices (NaN at ghosts and never-activated ones),
        for output; ghosts are not written by the XDMF writer."""
        out = np.full(self.solver.mesh.num_vertices, np.nan)
        out[self.solver.owned_vertices] = np.where(np.isinf(self.times), np.nan, self.times)
        return out

    def last_time(self):
        """The time of the last update (None before the first)."""
        return self._t

    def restore(self, vertex_times, t):
        """Continue from a checkpoint: ``vertex_times`` as vertex_field gave them (NaN: not
        activated), ``t`` the time of the last update; the solver holds that state."""
        times = np.asarray(vertex_times, dtype=float)[self.solver.owned_vertices]
        self.times = np.where(np.isnan(times), np.inf, times)
        self._v = self.solver.owned_state()[:, 0].copy()
        self._t = float(t)

    def all_activated(self):
        return self.solver.mesh.comm.allreduce(int(np.isinf(self.times).sum())) == 0


class ProbeRecorder:
    """(t, v, n, xi) at fixed points after every ``every``-th call of ``record``."""

    def __init__(self, solver, points, every=1, name="probes"):
        self.solver = solver
        self.probes = Probes(solver.mesh, points, name=name)
        self.every = max(1, int(every))
        self.times = []
        self.values = []
        self._calls = 0

    def record(self, t, force=False):
        if force or self._calls % self.every == 0:
            self.times.append(t)
            self.values.append(self.probes.evaluate(self.solver.local_fields()))
        self._calls += 1

    def series(self):
        """(times (nt), values (nt x npts x 3))."""
        return np.asarray(self.times), np.asarray(self.values).reshape(len(self.times), -1, 3)

    def activation_times(self, threshold=1.0):
        """First upward crossing time of v at each probe (NaN if none)."""
        t, vals = self.series()
        out = []
        for p in range(vals.shape[1]):
            c = crossing_times(t, vals[:, p, 0], threshold) if len(t) > 1 else []
            out.append(float(c[0]) if len(c) else float("nan"))
        return out

    def apd(self, threshold=1.0):
        t, vals = self.series()
        return [action_potential_durations(t, vals[:, p, 0], threshold)
                for p in range(vals.shape[1])]

    def csv(self):
        """The series as CSV text: t, then v, n, xi per probe."""
        t, vals = self.series()
        head = ["t_ms"] + [f"{f}_{p}" for p in range(vals.shape[1]) for f in ("v", "n", "xi")]
        rows = [",".join(head)]
        for i in range(len(t)):
            rows.append(",".join([f"{t[i]:.10g}"] + [f"{x:.10g}" for x in vals[i].ravel()]))
        return "\n".join(rows) + "\n"


def conduction_velocity(x1, x2, t1, t2):
    """|x2 - x1| / (t2 - t1) in m/s for positions in cm and times in ms."""
    if not (np.isfinite(t1) and np.isfinite(t2)) or t2 <= t1:
        return float("nan")
    return float(np.linalg.norm(np.subtract(x2, x1)) / (t2 - t1) * 10.0)
