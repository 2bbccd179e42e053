"""Mechanics benchmark: active contraction of a unit cube, 1 or P ranks (docs/benchmarks.md).

    python scaling/bench_mech.py -n 16 -output_dir DIR [-options_file run/mech.opts] \
        [-sizes 8,16,32] [-xi -0.1] [-beam_faces 110,11,11 | -beam_faces 0]
    mpirun -n 2 python scaling/bench_mech.py -n 16 -output_dir DIR

The cube [0,1]^3 with n^3 hexahedra, u.n = 0 on x = 0, y = 0, z = 0, f0 = x, s0 = y, a
uniform xi (-0.1) applied from rest, Holzapfel-Ogden, the solver of
run/mech_lagged_lu.opts (MUMPS LU reused over Newton iterations, the fastest plexem has at
16^3 cells; the default when no -options_file is given) or of any
options file (run/mech_direct.opts: a fresh LU at every Newton iteration; run/mech.opts:
the fieldsplit, for sizes beyond a direct solver) or any -mech_* options given.  For each
size (``-sizes``, default n only): Newton iterations (load steps included), Krylov
iterations per Newton iteration, seconds per Newton iteration, the residual and Jacobian
assembly seconds per Newton iteration, peak memory;
the Krylov growth factor between successive sizes is reported as
``ksp_growth_per_halving`` (ratio of ksp_per_newton, scaled to a halving of h).
The second anchor, the community cantilever of run/beam.opts (10 x 1 x 1 mm, Guccione,
clamped at x = 0, follower pressure 0.004 kPa on z = 0), is solved with the same solver
options on a ``-beam_faces`` grid (default 110 x 11 x 11 hexahedra, 60,830 unknowns once
the clamped face's are removed, beside fenics-pulse's 64,000 dofs; 0 skips it) and
reported under ``beam``.
Writes DIR/bench.json and prints a table.  A benchmark, not a test.  Since a virtual
machine's speed can move by up to 2x over hours, bench.json also records the dense speed
before and after the runs (``dgemm_gflops_before_after``, a 1000 x 1000 matrix product on
rank 0) and the share of the CPUs other processes used meanwhile (``others_cpu_share``).
"""

import json
import os
import resource
import sys
import time

import numpy as np

from plexem.petsc import init

if "-options_file" not in sys.argv:
    # The default solver: MUMPS LU reused over Newton iterations.
    # (first, so options on the command line win)
    sys.argv[1:1] = ["-options_file",
                     os.path.join(os.path.dirname(__file__), "..", "run", "mech_lagged_lu.opts")]
PETSc = init(sys.argv)

from machine import CPUWindow, dgemm_gflops, openblas_core  # noqa: E402

from plexem import options  # noqa: E402
from plexem.mesh.build import create_box  # noqa: E402
from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver  # noqa: E402


def case(n, xi):
    comm = PETSc.COMM_WORLD.tompi4py()
    t0 = time.perf_counter()
    mesh = create_box((n, n, n), (0, 0, 0), (1, 1, 1))
    fibres = np.tile(np.r_[1.0, 0, 0, 0, 1, 0, 0, 0, 1], (mesh.num_cells, 1))
    bcs = [BoundaryCondition("normal", lab) for lab in ("xmin", "ymin", "zmin")]
    ms = MechanicsSolver(mesh, fibres, bcs)  # Holzapfel-Ogden unless -mech_material
    ms.set_activation(np.full(mesh.num_vertices, xi))
    setup = time.perf_counter() - t0
    timers = {"residual": 0.0, "jacobian": 0.0}
    res0, jac0 = ms._residual, ms._jacobian

    def residual(snes, x, f):
        t = time.perf_counter()
        res0(snes, x, f)
        timers["residual"] += time.perf_counter() - t

    def jacobian(snes, x, J, P):
        t = time.perf_counter()
        jac0(snes, x, J, P)
        timers["jacobian"] += time.perf_counter() - t

    ms.snes.setFunction(residual, ms.residual_vec)
    ms.snes.setJacobian(jacobian, ms.matrix, ms.matrix)
    comm.Barrier()
    t0 = time.perf_counter()
    newton = ms.solve()
    comm.Barrier()
    solve = time.perf_counter() - t0
    ksp = int(sum(ms.ksp_iterations))
    fields = ms.cell_fields()
    jdev = comm.allreduce(float(np.abs(fields["J"] - 1).max()) if mesh.num_cells else 0.0,
                          op=_max())
    peak = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                          op=_max())
    return {
        "n": n, "cells": mesh.num_global_cells, "displacement_nodes": mesh.num_global_vertices,
        "dofs": ms.solution.getSize(), "setup_s": setup, "solve_s": solve,
        "newton_iterations": newton, "load_steps": len(ms.newton_iterations),
        "ksp_iterations": ksp, "ksp_per_newton": ksp / max(newton, 1),
        "seconds_per_newton": solve / max(newton, 1),
        "assembly_seconds_per_newton": (timers["residual"] + timers["jacobian"]) / max(newton, 1),
        "residual_seconds_total": timers["residual"], "jacobian_seconds_total": timers["jacobian"],
        "max_abs_J_minus_1": jdev, "peak_rss_mb": peak, "formulation": ms.formulation,
        "forced_preconditioner_rebuilds": ms.preconditioner_rebuilds,
    }


def beam_case(faces):
    """The cantilever of run/beam.opts on a faces[0] x faces[1] x faces[2] grid."""
    from plexem.experiments.beam import TIP
    from plexem.fem.probes import Probes

    comm = PETSc.COMM_WORLD.tompi4py()
    db = PETSc.Options()
    cholesky = db.getString("mech_pc_type", "") == "cholesky"
    if cholesky:  # a follower pressure makes the Jacobian non-symmetric: LU, same options
        db.setValue("mech_pc_type", "lu")
    mesh = create_box(tuple(faces), (0, 0, 0), (10, 1, 1))
    fibres = np.tile(np.r_[1.0, 0, 0, 0, 1, 0, 0, 0, 1], (mesh.num_cells, 1))
    bcs = [BoundaryCondition("dirichlet", "xmin"), BoundaryCondition("pressure", "zmin", 0.004)]
    ms = MechanicsSolver(mesh, fibres, bcs, material="guccione", active="none",
                         material_values={"C": 2.0, "bf": 8.0, "bt": 2.0, "bfs": 4.0})
    comm.Barrier()
    t0 = time.perf_counter()
    newton = ms.solve()
    comm.Barrier()
    solve = time.perf_counter() - t0
    tip = Probes(mesh, np.array([TIP])).evaluate(ms.displacement())[0] + np.array(TIP)
    if cholesky:
        db.setValue("mech_pc_type", "cholesky")
    return {"faces": list(faces), "dofs": ms.solution.getSize(), "newton_iterations": newton,
            "load_steps": len(ms.newton_iterations), "solve_s": solve,
            "seconds_per_newton": solve / max(newton, 1),
            "ksp_per_newton": int(sum(ms.ksp_iterations)) / max(newton, 1),
            "forced_preconditioner_rebuilds": ms.preconditioner_rebuilds,
            "tip_position": tip.tolist(), "reference_seconds_per_newton": 4.0,
            "reference": "fenics-pulse, Taylor-Hood P2-P1 tetrahedra, MUMPS, 64,000 dofs"}


def _max():
    from mpi4py import MPI
    return MPI.MAX


def main():
    n = options.get_int("n", 16, minimum=2)
    sizes = options.get_int_list("sizes", [n], minimum=2)
    xi = options.get_real("xi", -0.1)
    out = options.get_string("output_dir", "output/bench_mech")
    beam_faces = options.get_int_list("beam_faces", [110, 11, 11], minimum=0)
    if beam_faces != [0] and (len(beam_faces) != 3 or min(beam_faces) < 1):
        raise options.OptionError(f"-beam_faces: expected three positive integers or 0, "
                                  f"got {beam_faces}")
    comm = PETSc.COMM_WORLD.tompi4py()
    speed = [dgemm_gflops()]
    window = CPUWindow(comm)
    results = [case(s, xi) for s in sizes]
    beam = beam_case(beam_faces) if min(beam_faces) > 0 else None
    others = window.share()
    speed.append(dgemm_gflops())
    for a, b in zip(results, results[1:]):
        ratio = b["ksp_per_newton"] / max(a["ksp_per_newton"], 1e-300)
        b["ksp_growth_per_halving"] = ratio ** (np.log(2) / np.log(b["n"] / a["n"]))
    summary = dict(results[0])
    summary.update({"ranks": comm.size, "cases": results,
                    "target_seconds_per_newton_16": 0.3, "reference_newton_iterations": 21,
                    "beam": beam, "openblas_core": openblas_core(),
                    "dgemm_gflops_before_after": speed, "others_cpu_share": others})
    options.check_unused()
    if comm.rank == 0:
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, "bench.json"), "w") as fh:
            json.dump(summary, fh, indent=2)
        print(f"{'n':>4} {'cells':>8} {'dofs':>9} {'newton':>6} {'ksp/N':>7} {'s/N':>8} "
              f"{'asm s/N':>8} {'growth':>7} {'MB':>7}")
        for r in results:
            print(f"{r['n']:>4} {r['cells']:>8} {r['dofs']:>9} {r['newton_iterations']:>6} "
                  f"{r['ksp_per_newton']:>7.1f} {r['seconds_per_newton']:>8.3f} "
                  f"{r['assembly_seconds_per_newton']:>8.3f} "
                  f"{r.get('ksp_growth_per_halving', float('nan')):>7.2f} "
                  f"{r['peak_rss_mb']:>7.0f}")
        if beam is not None:
            print(f"beam {'x'.join(map(str, beam['faces']))}: {beam['dofs']} dofs, "
                  f"{beam['newton_iterations']} Newton, {beam['ksp_per_newton']:.1f} ksp/N, "
                  f"{beam['seconds_per_newton']:.3f} s/N (fenics-pulse: 4 s/N at 64,000 dofs)")
        print(f"OpenBLAS kernels: {summary['openblas_core']}; dgemm {speed[0]:.1f} / "
              f"{speed[1]:.1f} GFlop/s before / after (rank 0); others' CPU share "
              f"{others:.2f}; written {os.path.join(out, 'bench.json')}")


if __name__ == "__main__":
    main()
