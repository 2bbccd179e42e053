"""Benchmark of one EP time step (not a test; docs/benchmarks.md has its figures).

    python scaling/bench_ep.py -case reference -steps 200 -output_dir DIR   (mpirun -n P ...)

Cases: ``reference`` (64 x 64 x 8 hexahedra on 6.72 x 6.72 x 0.672 cm, 38,025 nodes),
``slab100k`` (64 x 64 x 24 hexahedra, 105,625 nodes) and ``slab1m`` (128 x 128 x 60,
1,015,101 nodes); T = 37, dt = 0.03 ms, the default diffusion, a stimulus of amplitude 2 for
2 ms from t = 0 on x <= 0.21 cm.  Solver options are the EP experiments' (run/ep.opts is
read by default; pass -options_file run/ep_paper.opts for the paper's BiCGStab + GAMG, or
any -ep_* option).  Writes DIR/bench.json: seconds per step split by PETSc log events
(residual = EPIFunction, Jacobian = EPIJacobian, PC setup = PCSetUp, linear solve =
KSPSolve without PCSetUp, reaction = EPReaction; wall times of the PETSc events), wall and
CPU time per step with the share of the CPUs other processes used meanwhile (/proc/stat),
Newton and Krylov iterations, one MatMult with the diffusion matrix K0 (and with the step's
Jacobian) timed in the same run, each step as MatMult equivalents, peak memory per rank and
per (compute) node.  Also writes DIR/bench.md, the same as a table.
"""

import json
import os
import resource
import sys
import time

import plexem  # noqa: F401
from plexem.petsc import init

# run/ep.opts first, so that options on the command line (later) override it.
PETSc = init(sys.argv[:1] + ["-options_file", "run/ep.opts"] + sys.argv[1:]
             if "-options_file" not in sys.argv else sys.argv)

import numpy as np  # noqa: E402
from machine import CPUWindow  # noqa: E402
from mpi4py import MPI  # noqa: E402

from plexem import options  # noqa: E402
from plexem.mesh.build import create_box  # noqa: E402
from plexem.physics.diffusion import DIFFUSION  # noqa: E402
from plexem.solvers.ep import EPSolver  # noqa: E402
from plexem.solvers.stimulus import Pulse  # noqa: E402

CASES = {"reference": (64, 64, 8), "slab100k": (64, 64, 24), "slab1m": (128, 128, 60)}
EXTENT = (6.72, 6.72, 0.672)


def _time_mult(comm, mat, n):
    """(wall, cpu) seconds of one MatMult with ``mat`` (mean of n, slowest rank)."""
    x = mat.createVecRight()
    x.setRandom()
    y = mat.createVecLeft()
    mat.mult(x, y)
    comm.Barrier()
    w, c = time.perf_counter(), time.process_time()
    for _ in range(n):
        mat.mult(x, y)
    w, c = (time.perf_counter() - w) / n, (time.process_time() - c) / n
    return comm.allreduce(w, op=MPI.MAX), comm.allreduce(c, op=MPI.MAX)


CPU_PARTS = {"_ifunction": "residual_assembly", "_ijacobian": "jacobian_assembly",
             "_rhs": "reaction"}


def _count_cpu(cpu):
    """Wrap the EP solver's TS callbacks so that their CPU time adds up in ``cpu`` (PETSc's
    events give wall time, which includes the time other processes take from the cores)."""
    for name, part in CPU_PARTS.items():
        method = getattr(EPSolver, name)

        def timed(self, *args, _method=method, _part=part):
            c = time.process_time()
            try:
                return _method(self, *args)
            finally:
                cpu[_part] += time.process_time() - c

        setattr(EPSolver, name, timed)


def main():
    PETSc.Log.begin()  # event timings need the default log handler
    cpu_parts = dict.fromkeys(CPU_PARTS.values(), 0.0)
    _count_cpu(cpu_parts)
    comm = MPI.COMM_WORLD
    case = options.get_string("case", "reference", choices=tuple(CASES))
    steps = options.get_int("steps", 200, minimum=1)
    out = options.get_string("output_dir", f"output/bench_ep_{case}")
    nmult = options.get_int("bench_matmults", 50, minimum=1)
    dt = 0.03
    t0 = time.perf_counter()
    mesh = create_box(CASES[case], (0, 0, 0), EXTENT, name=case)
    stim = Pulse("s1", 2.0, 0.0, 2.0, "box", box=[0, 0.21, 0, EXTENT[1], 0, EXTENT[2]])
    ep = EPSolver(mesh, np.full(mesh.num_vertices, 37.0), [stim],
                  diffusion=DIFFUSION.defaults)
    setup_s = time.perf_counter() - t0
    # One step outside the timed stage: numba cache loads, first assembly fixes the pattern.
    ep.run(dt, dt)
    for k in cpu_parts:
        cpu_parts[k] = 0.0
    stage = PETSc.Log.Stage("EP steps")
    stage.push()
    comm.Barrier()
    window = CPUWindow(comm)
    t1, c1 = time.perf_counter(), time.process_time()
    ep.run(dt * (steps + 1), dt, t0=dt)
    wall, cpu = time.perf_counter() - t1, time.process_time() - c1
    comm.Barrier()
    others = window.share()
    stage.pop()
    wall = comm.allreduce(wall, op=MPI.MAX)
    cpu = comm.allreduce(cpu, op=MPI.MAX)
    events = ("EPIFunction", "EPIJacobian", "EPReaction", "PCSetUp", "KSPSolve", "MatMult",
              "SNESSolve", "TSStep")
    info = {name: PETSc.Log.Event(name).getPerfInfo(stage.id) for name in events}
    # The unit: one MatMult with the diffusion matrix K0 (scalar Q1, v only), in the same run;
    # also one MatMult with the step's Jacobian over (v, n, xi).
    mm_wall, mm_cpu = _time_mult(comm, ep.stiffness, nmult)
    jm_wall, jm_cpu = _time_mult(comm, ep.jacobian, nmult)
    per_step = wall / steps
    per_step_cpu = cpu / steps

    def t(name):
        return comm.allreduce(info[name]["time"], op=MPI.MAX) / steps

    split = {"residual_assembly": t("EPIFunction"), "jacobian_assembly": t("EPIJacobian"),
             "pc_setup": t("PCSetUp"), "linear_solve": t("KSPSolve") - t("PCSetUp"),
             "reaction": t("EPReaction")}
    newton = np.array(ep.newton_its[1:])
    ksp = np.array(ep.ksp_its[1:])
    rss = comm.allgather(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    hosts = comm.allgather(MPI.Get_processor_name())
    per_host = {h: sum(r for r, hh in zip(rss, hosts) if hh == h) for h in set(hosts)}
    result = {
        "case": case, "ranks": comm.size, "steps": steps, "dt_ms": dt,
        "nodes": mesh.num_global_vertices, "cells": mesh.num_global_cells, "setup_s": setup_s,
        "seconds_per_step": per_step, "cpu_seconds_per_step": per_step_cpu,
        "others_cpu_share": others,
        "split_seconds_per_step": split,
        "split_share": {k: v / per_step for k, v in split.items()},
        # CPU seconds per step of the callbacks; the rest is PETSc's SNES/KSP/PC/TS work.
        "cpu_split_seconds_per_step": dict(
            {k: comm.allreduce(v, op=MPI.MAX) / steps for k, v in cpu_parts.items()},
            solver_and_rest=per_step_cpu - sum(comm.allreduce(v, op=MPI.MAX)
                                               for v in cpu_parts.values()) / steps),
        "other_seconds_per_step": per_step - sum(split.values()),
        "matmult_seconds": mm_wall, "matmult_cpu_seconds": mm_cpu,
        "matmult_equivalents_per_step": per_step / mm_wall,
        "matmult_equivalents_per_step_cpu": per_step_cpu / mm_cpu,
        "jacobian_matmult_seconds": jm_wall, "jacobian_matmult_cpu_seconds": jm_cpu,
        "matmults_in_step": comm.allreduce(info["MatMult"]["count"], op=MPI.MAX) / steps,
        "newton_per_step": float(newton.mean()),
        "ksp_per_newton": float(ksp.sum() / max(1, newton.sum())),
        "ksp_per_step": float(ksp.mean()),
        "peak_rss_mb_per_rank": rss, "peak_rss_mb_per_node": per_host,
        "peak_rss_mb_total": float(sum(rss)),
        "peak_bytes_per_mesh_vertex": sum(rss) * 1024 * 1024 / mesh.num_global_vertices,
        "solver": {k: PETSc.Options().getString(k, "") for k in (
            "ep_ts_arkimex_type", "ep_ksp_type", "ep_pc_type", "ep_fieldsplit_v_pc_type",
            "ep_snes_lag_jacobian", "ep_snes_lag_preconditioner", "ep_initial_guess")},
    }
    if comm.rank == 0:
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, "bench.json"), "w") as fh:
            json.dump(result, fh, indent=2)
        table = _table(result)
        with open(os.path.join(out, "bench.md"), "w") as fh:
            fh.write(table)
        print(table, end="")


def _table(r):
    """The result as a markdown table (one row per quantity)."""
    rows = [("nodes / cells / ranks", f"{r['nodes']} / {r['cells']} / {r['ranks']}"),
            ("s per step, wall / CPU", f"{r['seconds_per_step']:.4f} / "
             f"{r['cpu_seconds_per_step']:.4f}"),
            ("others' CPU share", f"{r['others_cpu_share']:.2f}"),
            ("MatMult K0 (s), wall / CPU", f"{r['matmult_seconds']:.2e} / "
             f"{r['matmult_cpu_seconds']:.2e}"),
            ("MatMult-equivalents per step, wall / CPU",
             f"{r['matmult_equivalents_per_step']:.1f} / "
             f"{r['matmult_equivalents_per_step_cpu']:.1f}"),
            ("MatMults in a step", f"{r['matmults_in_step']:.1f}"),
            ("Newton per step, KSP per Newton", f"{r['newton_per_step']:.2f}, "
             f"{r['ksp_per_newton']:.2f}")]
    for k, v in r["split_seconds_per_step"].items():
        rows.append((k.replace("_", " ") + " (wall s/step, share)",
                     f"{v:.4f} ({100 * r['split_share'][k]:.0f} %)"))
    rows.append(("rest (s/step)", f"{r['other_seconds_per_step']:.4f}"))
    for k, v in r["cpu_split_seconds_per_step"].items():
        rows.append((k.replace("_", " ") + " (CPU s/step)", f"{v:.4f}"))
    rows.append(("peak RSS MB per node (machine)",
                 ", ".join(f"{v:.0f}" for v in r["peak_rss_mb_per_node"].values())))
    rows.append(("solver", ", ".join(f"{k[3:]}={v}" for k, v in r["solver"].items() if v)))
    lines = [f"| {r['case']} | |", "|---|---|"] + [f"| {a} | {b} |" for a, b in rows]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
