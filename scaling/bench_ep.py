"""Benchmark of one EP time step (issue 3; not a test).

    python scaling/bench_ep.py -case reference -steps 200 -output_dir DIR   (mpirun -n P ...)

Cases: ``reference`` (64 x 64 x 8 hexahedra on 6.72 x 6.72 x 0.672 cm, 38,025 nodes),
``slab100k`` (64 x 64 x 24 hexahedra, 105,625 nodes) and ``slab1m`` (128 x 128 x 60,
1,015,101 nodes); T = 37, dt = 0.03 ms, the default diffusion, a stimulus of amplitude 2 for
2 ms from t = 0 on x <= 0.21 cm.  Solver options are the EP experiments' (run/ep.opts is
read by default; pass -options_file run/ep_paper.opts for the paper's BiCGStab + GAMG, or
any -ep_* option).  Writes DIR/bench.json: seconds per step split by PETSc log events
(residual = EPIFunction, Jacobian = EPIJacobian, PC setup = PCSetUp, linear solve =
KSPSolve without PCSetUp, reaction = EPReaction), Newton and Krylov iterations, one MatMult
with the EP Jacobian timed in the same run, each step as MatMult equivalents, peak memory.
"""

import json
import os
import resource
import sys
import time

import plexem  # noqa: F401
from plexem.petsc import init

PETSc = init(sys.argv + ["-options_file", "run/ep.opts"]
             if "-options_file" not in sys.argv else sys.argv)

import numpy as np  # noqa: E402
from mpi4py import MPI  # noqa: E402

from plexem import options  # noqa: E402
from plexem.mesh.build import create_box  # noqa: E402
from plexem.physics.diffusion import DIFFUSION  # noqa: E402
from plexem.solvers.ep import EPSolver  # noqa: E402
from plexem.solvers.stimulus import Pulse  # noqa: E402

CASES = {"reference": (64, 64, 8), "slab100k": (64, 64, 24), "slab1m": (128, 128, 60)}
EXTENT = (6.72, 6.72, 0.672)


def main():
    PETSc.Log.begin()  # event timings need the default log handler
    comm = MPI.COMM_WORLD
    case = options.get_string("case", "reference", choices=tuple(CASES))
    steps = options.get_int("steps", 200, minimum=1)
    out = options.get_string("output_dir", f"output/bench_ep_{case}")
    dt = 0.03
    t0 = time.perf_counter()
    mesh = create_box(CASES[case], (0, 0, 0), EXTENT, name=case)
    stim = Pulse("s1", 2.0, 0.0, 2.0, "box", box=[0, 0.21, 0, EXTENT[1], 0, EXTENT[2]])
    ep = EPSolver(mesh, np.full(mesh.num_vertices, 37.0), [stim],
                  diffusion=DIFFUSION.defaults)
    setup_s = time.perf_counter() - t0
    # One step outside the timed stage: numba cache loads, first assembly fixes the pattern.
    ep.run(dt, dt)
    stage = PETSc.Log.Stage("EP steps")
    stage.push()
    comm.Barrier()
    t1 = time.perf_counter()
    ep.run(dt * (steps + 1), dt, t0=dt)
    comm.Barrier()
    wall = time.perf_counter() - t1
    stage.pop()
    info = {name: PETSc.Log.Event(name).getPerfInfo(stage.id) for name in (
        "EPIFunction", "EPIJacobian", "EPReaction", "PCSetUp", "KSPSolve", "SNESSolve",
        "TSStep")}
    # MatMult with the EP Jacobian, in the same run.
    x = ep.state.duplicate()
    x.setRandom()
    y = x.duplicate()
    nmult = 50
    comm.Barrier()
    t2 = time.perf_counter()
    for _ in range(nmult):
        ep.jacobian.mult(x, y)
    comm.Barrier()
    matmult = (time.perf_counter() - t2) / nmult
    per_step = wall / steps

    def t(name):
        return comm.allreduce(info[name]["time"], op=MPI.MAX) / steps

    split = {"residual_assembly": t("EPIFunction"), "jacobian_assembly": t("EPIJacobian"),
             "pc_setup": t("PCSetUp"), "linear_solve": t("KSPSolve") - t("PCSetUp"),
             "reaction": t("EPReaction")}
    newton = np.array(ep.newton_its[1:])
    ksp = np.array(ep.ksp_its[1:])
    peak = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                          op=MPI.SUM)
    result = {
        "case": case, "ranks": comm.size, "steps": steps, "nodes": mesh.num_global_vertices,
        "cells": mesh.num_global_cells, "setup_s": setup_s,
        "seconds_per_step": per_step, "split_seconds_per_step": split,
        "other_seconds_per_step": per_step - sum(split.values()),
        "matmult_seconds": matmult, "matmult_equivalents_per_step": per_step / matmult,
        "newton_per_step": float(newton.mean()),
        "ksp_per_newton": float(ksp.sum() / max(1, newton.sum())),
        "peak_rss_mb_total": peak,
        "peak_bytes_per_node": peak * 1024 * 1024 / mesh.num_global_vertices,
        "solver": {k: PETSc.Options().getString(k, "") for k in (
            "ep_ts_arkimex_type", "ep_ksp_type", "ep_pc_type", "ep_snes_lag_jacobian")},
    }
    if comm.rank == 0:
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, "bench.json"), "w") as fh:
            json.dump(result, fh, indent=2)
        print(f"case {case}: {mesh.num_global_vertices} nodes, {comm.size} rank(s), "
              f"{steps} steps")
        print(f"  {per_step * 1e3:9.2f} ms per step = {per_step / matmult:7.1f} MatMults "
              f"(one MatMult {matmult * 1e3:.3f} ms)")
        for k, v in split.items():
            print(f"  {k:18s} {v * 1e3:9.2f} ms  ({100 * v / per_step:5.1f} %)")
        print(f"  Newton/step {result['newton_per_step']:.2f}, KSP/Newton "
              f"{result['ksp_per_newton']:.2f}, peak {peak:.0f} MB "
              f"({result['peak_bytes_per_node']:.0f} B/node)")


if __name__ == "__main__":
    main()
