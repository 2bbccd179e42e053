"""Benchmark of the ventricle meshes and the rule-based fibres (not a test; docs/benchmarks.md
has its figures).

    python scaling/bench_fibres.py -output_dir DIR            (mpirun -n P ...)

Cases (``-bench_cases``, comma-separated): ``paper_coarse`` (the paper's ventricle,
h = 0.255 cm, 13,824 hexahedra), ``paper_fine`` (h = 0.1325, 86,490), ``benchmark``
(the Land et al. ellipsoid, h = 1 mm, 6,708).  For each case and each method in
``-bench_methods`` (mixed,q1) it times, as the slowest rank's wall time: ``mesh_s`` (the mesh
built on rank 0, DMPlex built, labelled and distributed: create_ellipsoid),
``fibres_s`` (compute_fibres: the potential's assembly and direct solve, the recovery and
the rule), and within it ``solve_s`` (the potential alone).  A small warm-up case first
loads the numba caches, so no compilation is timed.  The fibre KSP options are the
defaults of plexem.solvers.fibres (MUMPS LU) unless given as -fib_*.  Writes
DIR/bench_fibres_npP.json (P ranks) and prints a table.
"""

import json
import os
import resource
import sys
import time

import plexem  # noqa: F401
from plexem.petsc import init

PETSc = init(sys.argv)

from machine import CPUWindow  # noqa: E402
from mpi4py import MPI  # noqa: E402

from plexem import options  # noqa: E402
from plexem.mesh.ellipsoid import PAPER_SIZES, create_ellipsoid, preset  # noqa: E402
from plexem.solvers import fibres as fibre_solver  # noqa: E402

CASES = {
    "paper_coarse": ("paper", PAPER_SIZES["coarse"]),
    "paper_fine": ("paper", PAPER_SIZES["fine"]),
    "benchmark": ("benchmark", 1.0),
}


def timed(comm, func, *args):
    comm.Barrier()
    t0 = time.perf_counter()
    out = func(*args)
    comm.Barrier()
    return out, comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)


def main():
    comm = MPI.COMM_WORLD
    cases = options.get_string("bench_cases", ",".join(CASES)).split(",")
    methods = options.get_string("bench_methods", "mixed,q1").split(",")
    out = options.get_string("output_dir", "output/bench_fibres")
    for c in cases:
        if c not in CASES:
            raise SystemExit(f"unknown case {c} (known: {', '.join(CASES)})")
    warm = create_ellipsoid(preset("benchmark", size=3.0, layers=2))
    for m in methods:
        fibre_solver.compute_fibres(warm, m)
    window = CPUWindow(comm)
    results = []
    for case in cases:
        name, size = CASES[case]
        mesh, mesh_s = timed(comm, create_ellipsoid, preset(name, size=size))
        for method in methods:
            solve = {"mixed": fibre_solver.solve_potential_mixed,
                     "q1": fibre_solver.solve_potential_q1}[method]
            _, solve_s = timed(comm, solve, mesh)
            fb, fibres_s = timed(comm, fibre_solver.compute_fibres, mesh, method)
            results.append({
                "case": case, "preset": name, "size": size, "method": method,
                "ranks": comm.size, "cells": mesh.num_global_cells,
                "vertices": mesh.num_global_vertices, "mesh_s": mesh_s,
                "fibres_s": fibres_s, "solve_s": solve_s,
                "peak_rss_mb_max": comm.allreduce(
                    resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                    op=MPI.MAX)})
    info = {"results": results,
            "cpus": os.cpu_count(), "others_cpu_share": window.share(),
            "ksp": {k: PETSc.Options().getString("fib_" + k, v)
                    for k, v in fibre_solver.KSP_DEFAULTS.items()}}
    if comm.rank == 0:
        os.makedirs(out, exist_ok=True)
        path = os.path.join(out, f"bench_fibres_np{comm.size}.json")
        with open(path, "w") as fh:
            json.dump(info, fh, indent=2)
        print("| case | method | ranks | cells | mesh s | fibres s | potential solve s |")
        print("|---|---|---|---|---|---|---|")
        for r in results:
            print(f"| {r['case']} | {r['method']} | {r['ranks']} | {r['cells']} | "
                  f"{r['mesh_s']:.2f} | {r['fibres_s']:.2f} | {r['solve_s']:.2f} |")
        print(f"written {path}")


if __name__ == "__main__":
    main()
