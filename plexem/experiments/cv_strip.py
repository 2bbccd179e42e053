"""Conduction velocity of a plane wave (the paper's section 4.2, table 4.1).

The paper's slab (0,10) x (0,5) x (0,5) cm with f0 = x is stimulated on x = 0, so the wave is
plane and travels along x: a strip of length L (10 cm) and cross-section h x h with one cell
across reproduces it at a fraction of the cost.  CV is measured between the probes at
x = 4.663 and 5.337 (y, z at the strip's centre) from the first upward crossings of v = 1.

Options: -temperature T, -mesh_size h (cm), -dt dt (ms), -diffusion_d0/d1/d2 (cm^2/s),
-cv_length L, -cv_points x1,x2, -cv_threshold, -cv_t_end (ms, the run stops as soon as both
probes have activated), the stimulus -s1_* (run/cv_strip.opts), the EP solver -ep_*.
Stimulus: the paper's face stimulus (amplitude 2 for 2 ms on x = 0) excites nothing at
h = 0.025 cm (measured: v stays below 0.06), because a single layer of nodes loses its
charge to diffusion faster than the stimulus injects it; run/cv_strip.opts stimulates the
layer x <= 0.2 cm instead, 4.4 cm away from the first probe.
"""

import time

import numpy as np

from plexem import options
from plexem.experiments.ep_setup import ep_from_options
from plexem.io.summary import write_summary, write_text_atomic
from plexem.mesh.build import create_box
from plexem.mesh.options import partitioner_from_options
from plexem.solvers.ep_observables import ProbeRecorder, conduction_velocity


def run(output_dir, comm):
    h = options.get_real("mesh_size", 0.025, positive=True)
    dt = options.get_real("dt", 0.03, positive=True)
    length = options.get_real("cv_length", 10.0, positive=True)
    x1, x2 = options.get_real_list("cv_points", [4.663, 5.337], length=2)
    threshold = options.get_real("cv_threshold", 1.0)
    t_end = options.get_real("cv_t_end", 400.0, positive=True)
    if not 0 < x1 < x2 < length:
        raise options.OptionError(f"-cv_points {x1},{x2}: need 0 < x1 < x2 < -cv_length {length}")
    ncell = max(1, int(round(length / h)))
    mesh = create_box((ncell, 1, 1), (0.0, 0.0, 0.0), (length, h, h), name="strip",
                      partitioner=partitioner_from_options())
    solver = ep_from_options(mesh)
    points = np.array([[x1, h / 2, h / 2], [x2, h / 2, h / 2]])
    recorder = ProbeRecorder(solver, points, name="cv probes")
    recorder.record(0.0)

    def observe(s, t):
        recorder.record(t)
        v = recorder.values[-1][:, 0]
        return bool(np.all(v >= threshold))

    start = time.perf_counter()
    t_final = solver.run(t_end, dt, observe)
    wall = time.perf_counter() - start
    t1, t2 = recorder.activation_times(threshold)
    cv = conduction_velocity([x1], [x2], t1, t2)
    summary = {
        "experiment": "cv_strip", "conduction_velocity": cv,
        "activation_times_ms": [t1, t2], "points": points.tolist(),
        "temperature": float(np.mean(solver.temperature)) if mesh.num_vertices else None,
        "mesh_size": h, "dt": dt, "length": length, "cells": mesh.num_global_cells,
        "diffusion": {k: options.get_real("diffusion_" + k) for k in ("d0", "d1", "d2")},
        "t_final": t_final, "steps": len(solver.newton_its),
        "newton_per_step": float(np.mean(solver.newton_its)) if solver.newton_its else 0.0,
        "ksp_per_step": float(np.mean(solver.ksp_its)) if solver.ksp_its else 0.0,
        "wall_seconds": wall, "ranks": comm.size, "mesh": mesh.identity(),
    }
    summary["temperature"] = comm.bcast(summary["temperature"] if comm.rank == 0 else None)
    if comm.rank == 0:
        write_text_atomic(f"{output_dir}/probes.csv", recorder.csv())
        print(f"[cv_strip] T = {summary['temperature']:g} degC, h = {h:g} cm, dt = {dt:g} ms: "
              f"CV = {cv:.4f} m/s ({summary['steps']} steps, {wall:.1f} s)", flush=True)
    write_summary(output_dir, summary, comm)
    return summary
