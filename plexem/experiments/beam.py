"""The community cardiac-mechanics cantilever (Land et al. 2015, problem 1, the deformation
of a beam): a 10 x 1 x 1 mm beam clamped at x = 0, transversely isotropic Guccione law
(C = 2 kPa, bf = 8, bt = 2, bfs = 4), fibres along x, fully incompressible, a follower
pressure of 0.004 kPa on the face z = 0 (it pushes along -N = +z: the beam bends up).  The
benchmark's answer is the deformed position of the point (10, 0.5, 1), above all its z.

-beam_refinements levels, each halving the cells of the last, from -mesh_box_faces (every
level is solved afresh); at each level the deformed position of (10, 0.5, 1) goes to
summary.json (``tip_positions``, one per level; ``tip_position``, the finest's), with Newton
iterations and dofs; the finest fields to beam.xdmf.  Q1/P0 is stiff in bending on coarse
meshes: run/beam.opts's default mesh is fine enough for the benchmark's answer, and coarser
ones (-mesh_box_faces 10,1,1) are for quick checks.
"""

import numpy as np

from plexem import options
from plexem.fem.probes import Probes
from plexem.io.summary import write_summary
from plexem.mesh.options import mesh_from_options
from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver

TIP = (10.0, 0.5, 1.0)


def solve_level(mesh, pressure):
    fibres = np.tile(np.r_[1.0, 0, 0, 0, 1, 0, 0, 0, 1], (mesh.num_cells, 1))
    bcs = [BoundaryCondition("dirichlet", "xmin"),
           BoundaryCondition("pressure", "zmin", pressure)]
    ms = MechanicsSolver(mesh, fibres, bcs, material="guccione", active="none")
    its = ms.solve(where=f"on mesh {mesh.name}")
    tip = Probes(mesh, np.array([TIP])).evaluate(ms.displacement())[0] + np.array(TIP)
    return ms, its, tip


def run(output_dir, comm):
    nref = options.get_int("beam_refinements", 1, minimum=1)
    pressure = options.get_real("beam_pressure", 0.004)
    tips, its, dofs, h, ksp = [], [], [], [], []
    for k in range(nref):
        mesh = mesh_from_options(refinement=k)
        ms, n, tip = solve_level(mesh, pressure)
        tips.append(tip.tolist())
        its.append(n)
        ksp.append(int(sum(ms.ksp_iterations)))
        dofs.append(ms.solution.getSize())
        h.append(mesh.cell_diameter())
        if comm.rank == 0:
            print(f"[beam] level {k}: dofs {dofs[-1]}, Newton {n}, tip "
                  f"({tip[0]:.5f}, {tip[1]:.5f}, {tip[2]:.5f})", flush=True)
    summary = {"experiment": "beam", "ranks": comm.size, "h": h, "dofs": dofs,
               "newton_its": its, "ksp_its": ksp, "tip_positions": tips,
               "tip_position": tips[-1], "formulation": ms.formulation}
    write_summary(output_dir, summary, comm)
    from plexem.io.mechanics_output import write_mechanics
    write_mechanics(f"{output_dir}/beam.xdmf", ms)
    return summary
