"""A thermo-electric monodomain run on any mesh: fields to XDMF, activation map, probes.

Options: the mesh (-mesh_*), the EP model and solver (plexem.experiments.ep_setup, -ep_*),
  -dt (ms), -t_end (ms), -output_every N (steps between XDMF snapshots, 0: none),
  -probes x,y,z[;x,y,z...] (time series in probes.csv, activation times and APDs),
  -activation_threshold (v, default 1).
summary.json: activation-time statistics, per-probe activation times and APDs, conduction
velocity between the first two probes, Newton and Krylov iterations per step, timings.
"""

import time

import numpy as np

from plexem import options
from plexem.experiments.common import parse_points
from plexem.experiments.ep_setup import ep_from_options
from plexem.io.summary import write_summary, write_text_atomic
from plexem.mesh.options import mesh_from_options
from plexem.solvers.ep_observables import (
    ActivationTimes,
    ProbeRecorder,
    conduction_velocity,
)


def run(output_dir, comm):
    dt = options.get_real("dt", 0.03)
    t_end = options.get_real("t_end", 10.0)
    every = options.get_int("output_every", 0, minimum=0)
    threshold = options.get_real("activation_threshold", 1.0)
    probe_text = options.get_string("probes", "")
    if not dt > 0:
        raise options.OptionError(f"-dt must be positive, got {dt}")
    mesh = mesh_from_options()
    solver = ep_from_options(mesh)
    activation = ActivationTimes(solver, threshold)
    recorder = ProbeRecorder(solver, parse_points(probe_text, "probes")) if probe_text else None
    writer = None
    if every:
        from plexem.io.xdmf import XDMFWriter

        writer = XDMFWriter(f"{output_dir}/ep.xdmf", mesh)

    def snapshot(t):
        f = solver.local_fields()
        writer.write(t, {"v": ("vertex", f[:, 0]), "n": ("vertex", f[:, 1]),
                         "xi": ("vertex", f[:, 2]),
                         "activation_time": ("vertex", activation.vertex_field())})

    steps = [0]

    def observe(s, t):
        activation.update(t)
        if recorder is not None:
            recorder.record(t)
        steps[0] += 1
        if writer is not None and steps[0] % every == 0:
            snapshot(t)
        return False

    activation.update(0.0)
    if recorder is not None:
        recorder.record(0.0)
    if writer is not None:
        snapshot(0.0)
    start = time.perf_counter()
    try:
        t_final = solver.run(t_end, dt, observe)
        if writer is not None and steps[0] % every:
            snapshot(t_final)  # the final state and activation map, always
    finally:
        if writer is not None:
            writer.close()
    wall = time.perf_counter() - start
    act = activation.times
    finite = act[np.isfinite(act)]
    from mpi4py import MPI

    nact = comm.allreduce(len(finite))
    stats = {
        "activated_nodes": nact,
        "nodes": mesh.num_global_vertices,
        "min": comm.allreduce(float(finite.min()) if len(finite) else np.inf, op=MPI.MIN),
        "max": comm.allreduce(float(finite.max()) if len(finite) else -np.inf, op=MPI.MAX),
    }
    summary = {"experiment": "monodomain", "ranks": comm.size, "dt": dt, "t_final": t_final,
               "steps": len(solver.newton_its), "wall_seconds": wall,
               "seconds_per_step": wall / max(1, len(solver.newton_its)),
               "newton_per_step": float(np.mean(solver.newton_its)),
               "ksp_per_step": float(np.mean(solver.ksp_its)),
               "activation_time": stats, "cells": mesh.num_global_cells,
               "mesh": mesh.identity()}
    if recorder is not None:
        pts = recorder.probes.points
        ta = recorder.activation_times(threshold)
        summary["probes"] = {"points": pts.tolist(), "activation_times_ms": ta,
                             "apd_ms": recorder.apd(threshold)}
        if len(pts) >= 2:
            summary["conduction_velocity"] = conduction_velocity(pts[0], pts[1], ta[0], ta[1])
        if comm.rank == 0:
            write_text_atomic(f"{output_dir}/probes.csv", recorder.csv())
    write_summary(output_dir, summary, comm)
    if comm.rank == 0:
        print(f"[monodomain] {summary['steps']} steps to t = {t_final:g} ms in {wall:.1f} s; "
              f"{nact} of {mesh.num_global_vertices} nodes activated", flush=True)
    return summary
