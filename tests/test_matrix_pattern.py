"""FunctionSpace.create_matrix builds the AIJ nonzero pattern from the cell-to-dof array; it
must give what DMCreateMatrix gives: the same rows and columns on every rank, the same local-
to-global map (negative for Dirichlet dofs), block size and type, every entry present, and
the DM's matrix type and -mat_type honoured.  Serial and on 2 ranks."""

import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

from plexem.fem.space import DirichletBC, Field, FunctionSpace, aij_pattern
from plexem.mesh.build import create_box

pytestmark = pytest.mark.parallel

SPACES = {
    "q1_scalar": ([("u", "Q1", 1)], [DirichletBC("u", "xmin")]),
    "q1_vector": ([("u", "Q1", 3)], []),
    "q1_vector_dirichlet": ([("u", "Q1", 3)], [DirichletBC("u", "xmin", components=[0, 2]),
                                               DirichletBC("u", "zmax", components=[1])]),
    "q1_vector_clamped": ([("u", "Q1", 3)], [DirichletBC("u", "ymin")]),
    "q1_vector_p0": ([("u", "Q1", 3), ("p", "P0", 1)], [DirichletBC("u", "ymax")]),
    "q1_vector_p0_tensor": ([("u", "Q1", 3), ("s", "P0", 6)], []),
    "q1_scalars": ([("v", "Q1", 1), ("n", "Q1", 1), ("xi", "Q1", 1)],
                   [DirichletBC("n", "xmax")]),
}


@pytest.fixture(scope="module")
def mesh():
    return create_box((4, 3, 5))


def _everywhere(ok):
    return MPI.COMM_WORLD.allreduce(bool(ok), op=MPI.LAND)


@pytest.mark.parametrize("name", sorted(SPACES))
def test_pattern_matches_dmcreatematrix(mesh, name):
    fields, bcs = SPACES[name]
    space = FunctionSpace(mesh, [Field(*f) for f in fields], bcs=bcs)
    mat = space.create_matrix()
    ref = space.dm.createMatrix()
    assert mat.getType() == ref.getType()
    assert mat.getSizes() == ref.getSizes()
    assert mat.getBlockSizes() == ref.getBlockSizes()
    assert mat.assembled
    ai, aj, av = mat.getValuesCSR()
    ri, rj, _ = ref.getValuesCSR()
    assert _everywhere(np.array_equal(ai, ri) and np.array_equal(aj, rj))
    assert _everywhere(np.all(av == 0.0))
    lg, rlg = mat.getLGMap()[0].getIndices(), ref.getLGMap()[0].getIndices()
    assert _everywhere(np.array_equal(lg, rlg))
    assert _everywhere((lg < 0).sum() == len(np.unique(space.bc_dofs)))
    info, rinfo = mat.getInfo(), ref.getInfo()
    assert info["nz_allocated"] == rinfo["nz_allocated"] == info["nz_used"]
    assert mat.getDM() is not None
    # The allocation is exact: an entry outside the pattern is refused.
    if mat.getComm().getSize() == 1 and name == "q1_scalar":
        free = np.flatnonzero(lg >= 0)
        far = (int(free[0]), int(free[-1]))
        with pytest.raises(PETSc.Error):
            mat.setValueLocal(*far, 1.0)


def test_pattern_merges_rows_coupled_on_other_ranks():
    """Rows of dofs on the partition boundary get columns from cells of another rank: the
    pattern builder must merge them (checked against a pattern built from all cells)."""
    comm = MPI.COMM_WORLD
    # A 1D chain of two-dof 'cells' over global dofs 0..5, rank r owning dofs [3r, 3r + 3).
    # Locally every rank sees dofs 0..5 in the same order with cells (0,1)...(4,5), but only
    # its own cells: rows 2 and 3 then couple across the ranks.
    cells = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]], dtype=PETSc.IntType)
    lg = np.arange(6, dtype=PETSc.IntType)
    lg[5] = -1  # a constrained dof: neither row nor column
    size = comm.size
    nrows = 5
    ranges = np.linspace(0, nrows, size + 1).astype(np.int64)
    mine = np.array_split(np.arange(len(cells)), size)[comm.rank]
    ia, ja = aij_pattern(np.ascontiguousarray(cells[mine]), lg, ranges, comm)
    lo, hi = ranges[comm.rank], ranges[comm.rank + 1]
    expect = {r: sorted({int(c) for cell in cells if r in cell for c in cell if c < 5})
              for r in range(lo, hi)}
    got = {lo + r: list(ja[ia[r]:ia[r + 1]]) for r in range(hi - lo)}
    assert _everywhere(got == expect)


def test_dm_matrix_type_and_options_honoured(mesh):
    """The DM's matrix type, then -mat_type, decide the type as for DMCreateMatrix; other
    types than aij are made by DMCreateMatrix itself."""
    space = FunctionSpace(mesh, [Field("u", "Q1", 3)])
    space.dm.setMatType("baij")
    try:
        mat = space.create_matrix()
        assert mat.getType().endswith("baij")
        assert mat.getBlockSizes() == (3, 3)
    finally:
        space.dm.setMatType("aij")
    opts = PETSc.Options()
    opts["mat_type"] = "sbaij"
    try:
        mat = space.create_matrix()
        ref = space.dm.createMatrix()
    finally:
        opts.delValue("mat_type")
    assert mat.getType() == ref.getType() and mat.getType().endswith("sbaij")
    assert space.create_matrix().getType() in ("seqaij", "mpiaij")
