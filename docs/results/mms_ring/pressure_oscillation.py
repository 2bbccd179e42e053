"""One level of the ring MMS (neo-Hookean, the options of run/mms_ring.opts): the pressure
error against the P0 best approximation, and the correlation of the pressure errors of
neighbouring cells (negative: an oscillation from cell to cell).

    python docs/results/mms_ring/pressure_oscillation.py [--size 0.03125] [--layout perturbed]
"""

import argparse

import numpy as np

from plexem.fem.reference import HEX_FACES
from plexem.mesh.ring import RING_LAYOUTS, create_ring
from plexem.petsc import init

PETSc = init()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=float, default=0.03125, help="-mesh_size of the level")
    parser.add_argument("--layout", default="perturbed", choices=RING_LAYOUTS)
    args = parser.parse_args()
    if not args.size > 0:
        parser.error("--size must be positive")
    db = PETSc.Options()
    for name, value in (("mech_load_steps", "2"), ("mech_ksp_type", "preonly"),
                        ("mech_pc_type", "lu"), ("mech_pc_factor_mat_solver_type", "mumps")):
        db.setValue(name, value)
    from plexem.experiments.mms_ring import errors, p0_best_approximation, solve_level
    from plexem.physics import mechanics_mms as mms

    mesh = create_ring(args.size, comm=PETSc.COMM_SELF, layout=args.layout)
    ms, kernels, consts, _ = solve_level(mesh, "neo_hookean", 1.0)
    e_pi, e_p, e_u = errors(ms, kernels, consts)
    best = p0_best_approximation(mesh.coordinates, mesh.cell_vertices.astype(np.int64))
    centres = mesh.coordinates[mesh.cell_vertices].mean(axis=1)
    grad = np.zeros((3, 3))
    exact = np.array([mms.exact_gradient(c, grad, 1.0) for c in centres])
    err = ms.pressure() - exact
    # Cells sharing a face: the same sorted four vertices.
    keys = np.sort(mesh.cell_vertices[:, HEX_FACES], axis=2).reshape(-1, 4)
    cells = np.repeat(np.arange(mesh.num_cells), len(HEX_FACES))
    order = np.lexsort(keys.T[::-1])
    keys, cells = keys[order], cells[order]
    same = (keys[1:] == keys[:-1]).all(axis=1)
    pairs = np.column_stack([cells[:-1][same], cells[1:][same]])
    corr = np.corrcoef(err[pairs[:, 0]], err[pairs[:, 1]])[0, 1]
    print(f"{args.layout}, {mesh.num_global_cells} cells: |Pi| {e_pi:.3e}, |p| {e_p:.3e}, "
          f"|u|_H1 {e_u:.3e}; P0 best approximation of p {best:.3e} "
          f"(|p| / best {e_p / best:.2f}); correlation of neighbouring cells' pressure "
          f"errors {corr:.2f}")


if __name__ == "__main__":
    main()
