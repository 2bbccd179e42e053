"""The nested-dissection dof numbering (plexem.fem.ordering): a permutation with true
separators, the order MUMPS keeps, less fill than MUMPS' own ordering, the same solution."""

import numpy as np
import pytest
from helpers import by_coordinates, petsc_options
from petsc4py import PETSc

from plexem.fem.ordering import nested_dissection, point_permutation
from plexem.mesh.build import create_box
from plexem.mesh.ring import create_ring
from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver

FRAME = np.r_[1.0, 0, 0, 0, 1, 0, 0, 0, 1]


def _meshes():
    return [create_box((7, 5, 4), (0, 0, 0), (1.4, 1, 0.8), comm=PETSc.COMM_SELF),
            create_ring(comm=PETSc.COMM_SELF)]


def _check_dissection(kind, index, coords, cell_vertices, nv, nc):
    """Every vertex and cell once; the separator emitted last splits the rest: no cell
    has vertices on both sides (the first and second groups before the separator)."""
    assert len(kind) == nv + nc
    assert np.array_equal(np.sort(index[kind == 0]), np.arange(nv))
    assert np.array_equal(np.sort(index[kind == 1]), np.arange(nc))
    # The top-level split, recomputed: the separator is the upper side's vertices that
    # share a cell with the lower side, and it is emitted after both sides.
    axis = int(np.argmax(coords.max(axis=0) - coords.min(axis=0)))
    median = np.partition(coords[:, axis], nv // 2)[nv // 2]
    upper = coords[:, axis] >= median
    verts = index[kind == 0]
    cut = cell_vertices[(~upper[cell_vertices]).any(axis=1)]
    sep = np.unique(cut[upper[cut]])
    assert set(verts[nv - len(sep):]) == set(sep)
    before = np.zeros(nv, dtype=np.int8)  # 1: lower, 2: upper, 0: separator
    before[verts[:nv - len(sep)]] = np.where(upper[verts[:nv - len(sep)]], 2, 1)
    sides = before[cell_vertices]
    assert not ((sides == 1).any(axis=1) & (sides == 2).any(axis=1)).any()
    # All lower vertices come before all upper ones.
    order = before[verts[:nv - len(sep)]]
    assert (np.diff(order) >= 0).all()


@pytest.mark.parametrize("which", [0, 1])
def test_nested_dissection_is_a_permutation_with_separators(which):
    mesh = _meshes()[which]
    kind, index = nested_dissection(mesh.coordinates, mesh.cell_vertices)
    _check_dissection(kind, index, mesh.coordinates, mesh.cell_vertices, mesh.num_vertices,
                      mesh.num_cells)
    perm = point_permutation(mesh)
    pstart, pend = mesh.dm.getChart()
    assert np.array_equal(np.sort(perm), np.arange(pend - pstart))


def _cube_solver(n, ordering, comm=None):
    mesh = create_box((n, n, n), (0, 0, 0), (1, 1, 1), comm=comm)
    bcs = [BoundaryCondition("normal", lab) for lab in ("xmin", "ymin", "zmin")]
    with petsc_options(mech_dof_ordering=ordering, mech_snes_linf_atol="1e-10",
                       mech_load_steps="2"):
        ms = MechanicsSolver(mesh, np.tile(FRAME, (mesh.num_cells, 1)), bcs)
    ms.set_activation(np.full(mesh.num_vertices, -0.06) * (1 + mesh.coordinates[:, 1]))
    return ms


def test_mumps_keeps_the_nested_dissection_order_and_it_needs_less_fill():
    """The 8^3 active cube's Jacobian: numbered by nested dissection, MUMPS reports the
    user's order (INFOG(7) = 1) and fewer factor entries and flops than with its own
    ordering of the natural numbering (PORD here; METIS or SCOTCH elsewhere)."""
    stats = {}
    for ordering in ("natural", "nested_dissection"):
        ms = _cube_solver(8, ordering)
        ms._jacobian(ms.snes, ms.solution, ms.matrix, ms.matrix)
        ksp = ms.snes.getKSP()
        ksp.setOperators(ms.matrix, ms.matrix)
        ksp.setUp()
        factor = ksp.getPC().getFactorMatrix()
        stats[ordering] = (factor.getMumpsInfog(7), factor.getMumpsInfog(29),
                           factor.getMumpsRinfog(1))
    assert stats["nested_dissection"][0] == 1 and stats["natural"][0] != 1
    assert stats["nested_dissection"][1] < stats["natural"][1]
    assert stats["nested_dissection"][2] < stats["natural"][2]


@pytest.mark.parallel
def test_nested_dissection_numbering_gives_the_same_solution(comm):
    """Newton on the active cube with either numbering: the same iterations and the same
    nodal displacements (to 1e-10) and cell pressures; on several ranks the numbering stays
    natural."""
    out = []
    for ordering in ("natural", "nested_dissection"):
        ms = _cube_solver(4, ordering, comm=PETSc.COMM_WORLD)
        assert ms.space.ordering == (ordering if comm.size == 1 else "natural")
        ms.solve()
        out.append((ms.newton_iterations, *by_coordinates(ms)))
    assert out[0][0] == out[1][0]
    assert np.abs(out[0][1] - out[1][1]).max() < 1e-10
    assert np.abs(out[0][2] - out[1][2]).max() < 1e-8

