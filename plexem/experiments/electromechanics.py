"""Coupled thermo-electro-mechanical runs on a box: the paper's slab (its section 4.1, second
part), its scroll-wave slabs (section 4.2) and the verification case run/em_verify.opts.

The EP (plexem.experiments.ep_setup: temperature, stimuli, model parameters, -ep_* solver)
and the mechanics (-mech_*: the law, its solver; boundary conditions below) on one mesh, or
the EP on that mesh refined, advanced by plexem.solvers.coupled (-coupling_mechanics_every,
-coupling_feedback).

Options besides those:
  -coupling_ep_refine k               the EP on the mesh (-mesh_*, the mechanics') refined k
                                      times, each hexahedron into 8 (default 0: one mesh)
  -dt (ms), -t_end (ms)               time step and final time
  -fibre_direction x,y,z              f0 (default 1,0,0); -sheet_direction x,y,z  s0 (0,1,0)
  -mech_bc_normal LABELS              u.n = 0 on these boundary labels (comma-separated)
  -mech_bc_robin LABELS               Robin springs P N + eta J F^-T u = 0 on these labels
  -mech_bc_robin_eta eta              their stiffness (kPa/cm)
  -probes x,y,z;...                   probe points: v, n, xi, u, p over time in probes.csv,
                                      activation times, and their final values in summary.json
  -history_times t1,t2                the summary's figures also at these times ("history")
  -snapshot_times t1,...              XDMF steps and PNG maps of v and |u| at these times
  -output_every N                     also an XDMF step every N EP steps (0: none)
  -progress_every K                   a progress line every K EP steps (0: none)
  -checkpoint_every M                 the whole state to checkpoint.h5 every M EP steps
  -restart DIR                        continue from DIR's checkpoint (the same mesh and
                                      options; -t_end may be larger); output to -output_dir
  -compare_run DIR                    a finished run of the same mesh: the differences of v at
                                      the snapshot times go to difference.xdmf and PNGs
  -png 1|0                            write the PNG figures (default 1)

Output: em.xdmf (+ .h5; v, n, xi, activation time and T at the vertices, u as a vector
for ParaView's "Warp By Vector", p, the Kirchhoff stress and J per cell), probes.csv,
summary.json (``t_end``, ``steps``, ``norm_v`` = sqrt of the sum of v^2 over the vertices,
``norm_u`` = the same over the three components of u, ``max_displacement`` = the largest
|u| at a vertex, ``probes``, ``history``, J's range, Newton and Krylov statistics, seconds
per phase, the mesh), snapshots_<field>.png and probes.png, checkpoint.h5.  A run that a
solver failure stops still writes its summary (``complete`` false, ``failure`` with the
step, time and message; the figures of the last state), probes.csv and probes.png, then
ends with the error.
"""

import math
import os
import time

import numpy as np
from mpi4py import MPI

from plexem import options
from plexem.experiments.common import parse_points
from plexem.experiments.coupled_checkpoint import (
    completion,
    restore_coupled_checkpoint,
    run_to_end_or_failure,
    write_coupled_checkpoint,
)
from plexem.experiments.ep_setup import ep_from_options, temperature_from_options
from plexem.fem.probes import Probes
from plexem.io.summary import write_summary, write_text_atomic
from plexem.mesh.options import mesh_from_options
from plexem.mesh.positions import rows_by_position
from plexem.solvers.coupled import CoupledSolver, MechanicsOnRefinedMesh
from plexem.solvers.ep_observables import ActivationTimes, crossing_times
from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver


def _frames(mesh):
    f0 = np.asarray(options.get_real_list("fibre_direction", [1.0, 0.0, 0.0], length=3))
    s0 = np.asarray(options.get_real_list("sheet_direction", [0.0, 1.0, 0.0], length=3))
    for name, v in (("fibre_direction", f0), ("sheet_direction", s0)):
        if not np.linalg.norm(v) > 0:
            raise options.OptionError(f"-{name} must be a non-zero vector")
    f0, s0 = f0 / np.linalg.norm(f0), s0 / np.linalg.norm(s0)
    if abs(f0 @ s0) > 1e-12:
        raise options.OptionError("-fibre_direction and -sheet_direction must be orthogonal")
    frame = np.concatenate([f0, s0, np.cross(f0, s0)])
    return np.tile(frame, (mesh.num_cells, 1))


def _labels(name):
    text = options.get_string(name, "")
    return [s for s in text.split(",") if s]


def mechanics_conditions():
    """The boundary conditions of the -mech_bc_* options."""
    bcs = [BoundaryCondition("normal", lab) for lab in _labels("mech_bc_normal")]
    robin = _labels("mech_bc_robin")
    if robin:
        eta = options.get_real("mech_bc_robin_eta", None, nonnegative=True)
        if eta is None:
            raise options.OptionError("-mech_bc_robin needs -mech_bc_robin_eta (kPa/cm)")
        bcs += [BoundaryCondition("robin", lab, eta) for lab in robin]
    return bcs


class Recorder:
    """v, n, xi, u and p at probe points over time (rank 0 keeps the series)."""

    def __init__(self, coupled, points):
        self.coupled = coupled
        self.probes = Probes(coupled.ep.mesh, points, name="probes") if len(points) else None
        self.times, self.rows = [], []
        self._mechanics = (None, None)  # (solves so far, u and p at the probes)

    def sample(self):
        """(npts x 7): v, n, xi, u (3), p at the probes now."""
        ep, ms = self.coupled.ep, self.coupled.mechanics
        v = self.probes.evaluate(ep.local_fields())
        # u and p change only at a mechanics solve: evaluated once per solve.
        solves, up = self._mechanics
        if solves != len(self.coupled.mechanics_log):
            u = self.probes.evaluate(ms.displacement())
            p = self.probes.evaluate_cells(ms.pressure()[:, None]).reshape(len(u), -1)
            up = np.hstack([u, p])
            self._mechanics = (len(self.coupled.mechanics_log), up)
        return np.hstack([v, up])

    def record(self, t):
        if self.probes is not None:
            self.times.append(float(t))
            self.rows.append(self.sample())

    def arrays(self):
        if not self.rows:
            return np.zeros(0), np.zeros((0, 0, 7))
        return np.asarray(self.times), np.asarray(self.rows)

    def activation_times(self, threshold):
        t, rows = self.arrays()
        out = []
        for p in range(rows.shape[1]):
            c = crossing_times(t, rows[:, p, 0], threshold) if len(t) > 1 else []
            out.append(float(c[0]) if len(c) else None)
        return out

    def csv(self):
        t, rows = self.arrays()
        head = ["t_ms"] + [f"{f}_{p}" for p in range(rows.shape[1])
                           for f in ("v", "n", "xi", "ux", "uy", "uz", "p")]
        lines = [",".join(head)]
        for i in range(len(t)):
            lines.append(",".join([f"{t[i]:.10g}"] + [f"{x:.10g}" for x in rows[i].ravel()]))
        return "\n".join(lines) + "\n"


def global_figures(coupled):
    """norm_v, norm_u, max_displacement over all vertices (each counted once)."""
    ep, ms = coupled.ep, coupled.mechanics
    mesh = ep.mesh
    owned = np.asarray(mesh.vertex_owned, dtype=bool)
    v = ep.local_fields()[owned, 0]
    u = ms.displacement()[owned]
    sums = np.array([float(v @ v), float((u * u).sum())])
    mesh.comm.Allreduce(MPI.IN_PLACE, sums, op=MPI.SUM)
    umax = mesh.comm.allreduce(float(np.linalg.norm(u, axis=1).max(initial=0.0)), op=MPI.MAX)
    return {"norm_v": math.sqrt(sums[0]), "norm_u": math.sqrt(sums[1]),
            "max_displacement": umax}


def probe_figures(recorder, points, threshold):
    """Per probe: point, activation time, and v, xi, u now."""
    if recorder.probes is None:
        return []
    now = recorder.sample()
    act = recorder.activation_times(threshold)
    return [{"point": [float(x) for x in points[k]], "activation_time": act[k],
             "v": float(now[k, 0]), "xi": float(now[k, 2]),
             "u": [float(x) for x in now[k, 3:6]], "p": float(now[k, 6])}
            for k in range(len(points))]


def run(output_dir, comm):
    dt = options.get_real("dt", 0.03, positive=True)
    t_end = options.get_real("t_end", 40.0, positive=True)
    threshold = options.get_real("activation_threshold", 1.0)
    points = parse_points(options.get_string("probes", ""), "probes") \
        if options.get_string("probes", "") else np.zeros((0, 3))
    history_times = sorted(options.get_real_list("history_times", []) or [])
    snapshot_times = sorted(options.get_real_list("snapshot_times", []) or [])
    output_every = options.get_int("output_every", 0, minimum=0)
    progress_every = options.get_int("progress_every", 100, minimum=0)
    checkpoint_every = options.get_int("checkpoint_every", 0, minimum=0)
    restart = options.get_string("restart", "")
    compare = options.get_string("compare_run", "")
    png = options.get_bool("png", True)
    if compare and not os.path.exists(os.path.join(compare, "em.xdmf")):
        raise options.OptionError(f"-compare_run {compare}: no em.xdmf there (run that "
                                  "case first)")

    ep_refine = options.get_int("coupling_ep_refine", 0, minimum=0)

    setup_start = time.perf_counter()
    mechanics_mesh = mesh_from_options()
    ms = MechanicsSolver(mechanics_mesh, _frames(mechanics_mesh), mechanics_conditions())
    mesh = mechanics_mesh
    if ep_refine:
        # The EP on the mechanics mesh refined: the wave needs the finer cells (its front
        # is a fraction of a millimetre wide), the mechanics does not.
        from plexem.mesh.refine import refine_mesh

        for _ in range(ep_refine):
            mesh = refine_mesh(mesh, 1)
            ms = MechanicsOnRefinedMesh(ms, mesh)
    nq = ms.space.quadrature.points.shape[0]
    identity_f = np.tile(np.eye(3).ravel(), (mesh.num_cells, nq, 1))
    ep = ep_from_options(mesh, deformation=identity_f)
    coupled = CoupledSolver(ep, ms)
    temperature = temperature_from_options(mesh)
    activation = ActivationTimes(ep, threshold)
    recorder = Recorder(coupled, points)
    history = {}
    t0, step0 = 0.0, 0
    if restart:
        ck = _restart(restart, coupled, activation, recorder, history)
        t0, step0 = ck.time, ck.step
    if not t_end > t0:
        raise options.OptionError(f"-t_end {t_end:g} must exceed the start time {t0:g}")
    from plexem.io.xdmf import XDMFWriter

    writer = XDMFWriter(os.path.join(output_dir, "em.xdmf"), mesh,
                        resume_after=t0 if restart else None)
    setup_seconds = time.perf_counter() - setup_start
    pending_snapshots = [t for t in snapshot_times if t > t0 + 1e-9]
    pending_history = [t for t in history_times if t > t0 + 1e-9]
    nsteps = int(round((t_end - t0) / dt))
    wall0 = time.perf_counter()

    def fields():
        f = ep.local_fields()
        cf = ms.cell_fields()
        return {**{name: ("vertex", f[:, k]) for k, name in enumerate(ep.model.states)},
                "activation_time": ("vertex", activation.vertex_field()),
                "T": ("vertex", temperature), "u": ("vertex", ms.displacement()),
                "p": ("cell", ms.pressure()), "stress": ("cell", cf["stress"]),
                "J": ("cell", cf["J"])}

    def observe(c, t):
        activation.update(t)
        recorder.record(t)
        step = c.step
        snap = bool(pending_snapshots) and t >= pending_snapshots[0] - 0.5 * dt
        if snap:
            pending_snapshots.pop(0)
        if snap or (output_every and step % output_every == 0):
            writer.write(t, fields())
            if snap and png:
                _snapshot_png(output_dir, coupled, t)
        while pending_history and t >= pending_history[0] - 0.5 * dt:
            history[f"{pending_history.pop(0):g}"] = {
                "time": t, **global_figures(c), "probes": probe_figures(recorder, points,
                                                                        threshold)}
        if checkpoint_every and step % checkpoint_every == 0:
            _checkpoint(output_dir, coupled, activation, recorder, history)
        if progress_every and step % progress_every == 0 and comm.rank == 0:
            done = step - step0
            wall = time.perf_counter() - wall0
            eta = wall / max(1, done) * max(0, nsteps - done)
            last = c.mechanics_log[-1] if c.mechanics_log else {"newton": 0, "ksp": 0}
            print(f"[em] t = {t:9.3f} ms  step {step:7d}  wall {wall:8.1f} s  ETA "
                  f"{eta:8.1f} s  EP Newton {ep.newton_its[-1]} KSP {ep.ksp_its[-1]}  "
                  f"mechanics Newton {last['newton']} KSP {last['ksp']}", flush=True)
        return False

    if not restart:
        activation.update(0.0)
        recorder.record(0.0)
        writer.write(0.0, fields())
    try:
        # A run that a solver failure stops keeps what it computed: summary, probes and
        # plots to the last step, marked incomplete, before the error ends it.
        t_final, failure = run_to_end_or_failure(coupled, t_end, dt, observe, t0, step0)
    finally:
        writer.close()
    wall = time.perf_counter() - wall0
    cf = ms.cell_fields()
    jmin = comm.allreduce(float(cf["J"].min(initial=np.inf)), op=MPI.MIN)
    jmax = comm.allreduce(float(cf["J"].max(initial=-np.inf)), op=MPI.MAX)
    import resource

    peak = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                          op=MPI.MAX)
    summary = {"experiment": "electromechanics", "ranks": comm.size, "t_end": t_final,
               "steps": coupled.step, "dt": dt, **global_figures(coupled),
               "probes": probe_figures(recorder, points, threshold), "history": history,
               "J_min": jmin, "J_max": jmax, **coupled.statistics(),
               "setup_seconds": setup_seconds, "wall_seconds": wall,
               "peak_memory_mb": peak,
               "mechanics_every": coupled.every, "feedback": coupled.feedback,
               "restarted_from": {"step": step0, "time": t0} if restart else None,
               **completion(coupled, failure),
               "mesh": mesh.identity(), "ep_refine": ep_refine,
               "mechanics_mesh": mechanics_mesh.identity()}
    if comm.rank == 0:
        write_text_atomic(os.path.join(output_dir, "probes.csv"), recorder.csv())
        if png and recorder.probes is not None:
            _probe_png(output_dir, recorder, points)
    if compare and failure is None:
        summary["difference"] = _compare(output_dir, compare, mesh, snapshot_times, png)
    write_summary(output_dir, summary, comm)
    if failure is not None:
        raise failure
    if comm.rank == 0:
        print(f"[em] {coupled.step} steps to t = {t_final:g} ms in {wall:.1f} s (EP "
              f"{summary['ep_seconds']:.1f} s, mechanics {summary['mechanics_seconds']:.1f} s "
              f"over {summary['mechanics_solves']} solves of "
              f"{summary['newton_per_mechanics_solve']:.2f} Newton iterations); max |u| "
              f"{summary['max_displacement']:.4g} cm; output in {output_dir}", flush=True)
    return summary


# -- checkpoints ------------------------------------------------------------------------------
def _checkpoint(output_dir, coupled, activation, recorder, history):
    t, rows = recorder.arrays()
    write_coupled_checkpoint(output_dir, coupled, activation,
                             data={"probe_times": t, "probe_rows": rows},
                             meta={"history": history})


def _restart(directory, coupled, activation, recorder, history):
    ck = restore_coupled_checkpoint(directory, coupled, activation, "em")
    if recorder.probes is not None and len(ck.data["probe_times"]):
        recorder.times = [float(x) for x in ck.data["probe_times"]]
        recorder.rows = list(ck.data["probe_rows"])
    history.update(ck.meta.get("history", {}))
    return ck


# -- figures ----------------------------------------------------------------------------------
def _top_surface(mesh, values):
    """(x, y, values) at the owned vertices of the top face z = zmax, gathered on rank 0."""
    lo, hi = mesh.bounding_box()
    x = mesh.coordinates
    owned = np.asarray(mesh.vertex_owned, dtype=bool)
    top = owned & (np.abs(x[:, 2] - hi[2]) <= 1e-9 * max(1.0, abs(hi[2])))
    parts = mesh.comm.gather((x[top, 0], x[top, 1], values[top]), root=0)
    if mesh.comm.rank != 0:
        return None
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))


def _snapshot_png(output_dir, coupled, t):
    ep, ms = coupled.ep, coupled.mechanics
    v = ep.local_fields()[:, 0]
    umag = np.linalg.norm(ms.displacement(), axis=1)
    data = [_top_surface(ep.mesh, v), _top_surface(ep.mesh, umag)]
    if ep.mesh.comm.rank != 0:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (x, y, val), title in zip(axes, data, ("v", "|u| (cm)")):
        tc = ax.tricontourf(x, y, val, levels=40, cmap="viridis")
        fig.colorbar(tc, ax=ax)
        ax.set_aspect("equal")
        ax.set_title(f"{title} on the top face, t = {t:g} ms")
        ax.set_xlabel("x (cm)")
        ax.set_ylabel("y (cm)")
    fig.tight_layout()
    fig.savefig(os.path.join(output_dir, f"snapshot_t{t:08.2f}.png"), dpi=100)
    plt.close(fig)


def _probe_png(output_dir, recorder, points):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, rows = recorder.arrays()
    fig, axes = plt.subplots(len(points), 1, figsize=(8, 3 * len(points)), squeeze=False)
    for k, ax in enumerate(axes[:, 0]):
        ax.plot(t, rows[:, k, 0], label="v")
        ax.plot(t, rows[:, k, 1], label="n")
        ax.set_xlabel("t (ms)")
        ax.set_title(f"probe at ({', '.join(f'{c:g}' for c in points[k])})")
        right = ax.twinx()
        right.plot(t, rows[:, k, 2], "g--", label="xi")
        right.plot(t, np.linalg.norm(rows[:, k, 3:6], axis=1), "r-.", label="|u| (cm)")
        right.plot(t, rows[:, k, 6] / max(1e-300, np.abs(rows[:, k, 6]).max(initial=0)),
                   "k:", label="p / max|p|")
        lines = ax.get_lines() + right.get_lines()
        ax.legend(lines, [ln.get_label() for ln in lines], loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(output_dir, "probes.png"), dpi=100)
    plt.close(fig)


def _compare(output_dir, reference, mesh, times, png):
    """v of this run minus v of the reference run at the snapshot times both have."""
    from plexem.io.xdmf import XDMFWriter, read_xdmf

    mine = read_xdmf(os.path.join(output_dir, "em.xdmf")) if mesh.comm.rank == 0 else None
    theirs = read_xdmf(os.path.join(reference, "em.xdmf")) if mesh.comm.rank == 0 else None
    result = None
    if mesh.comm.rank == 0 and mine.geometry.shape == theirs.geometry.shape and \
            np.allclose(np.sort(mine.geometry, axis=0), np.sort(theirs.geometry, axis=0),
                        atol=1e-9, rtol=0):
        result = []
        for t in times:
            a, b = _step_at(mine, t), _step_at(theirs, t)
            if a is not None and b is not None:
                result.append((t, a, b))
    result = mesh.comm.bcast(result, root=0)
    if result is None:
        raise options.OptionError(f"-compare_run {reference}: another mesh")
    out = []
    writer = XDMFWriter(os.path.join(output_dir, "difference.xdmf"), mesh)
    try:
        for t, a, b in result:
            diff = _vertex_values(mesh, mine if mesh.comm.rank == 0 else None, a, "v") - \
                _vertex_values(mesh, theirs if mesh.comm.rank == 0 else None, b, "v")
            writer.write(t, {"v_difference": ("vertex", diff)})
            owned = np.asarray(mesh.vertex_owned, dtype=bool)
            out.append({"time": t, "max_abs": mesh.comm.allreduce(
                float(np.abs(diff[owned]).max(initial=0.0)), op=MPI.MAX)})
            if png:
                data = _top_surface(mesh, diff)
                if mesh.comm.rank == 0:
                    _difference_png(output_dir, data, t, reference)
    finally:
        writer.close()
    return {"reference": reference, "steps": out}


def _step_at(series, t):
    times = np.asarray(series.times)
    k = np.flatnonzero(np.abs(times - t) < 1e-6 * max(1.0, abs(t)) + 0.51 * _min_gap(times))
    return int(k[0]) if len(k) else None


def _min_gap(times):
    return float(np.diff(times).min()) if len(times) > 1 else 0.0


def _vertex_values(mesh, series, step, name):
    """A series' vertex field at this rank's local vertices (matched by coordinates)."""
    geom = vals = None
    if mesh.comm.rank == 0:
        geom, vals = series.geometry, series.field(name, step)[:, 0]
    geom = mesh.comm.bcast(geom, root=0)
    vals = mesh.comm.bcast(vals, root=0)
    rows = rows_by_position(geom, mesh.coordinates)
    if mesh.comm.allreduce(int((rows < 0).sum())):
        raise options.OptionError("-compare_run: the runs' meshes differ")
    return vals[rows]


def _difference_png(output_dir, data, t, reference):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, y, val = data
    lim = max(1e-12, float(np.abs(val).max()))
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    tc = ax.tricontourf(x, y, val, levels=np.linspace(-lim, lim, 41), cmap="RdBu_r")
    fig.colorbar(tc, ax=ax)
    ax.set_aspect("equal")
    ax.set_title(f"v - v({os.path.basename(os.path.normpath(reference))}), t = {t:g} ms")
    fig.tight_layout()
    fig.savefig(os.path.join(output_dir, f"difference_t{t:08.2f}.png"), dpi=100)
    plt.close(fig)

