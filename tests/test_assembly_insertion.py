"""Jacobian insertion (plexem.fem.assembly): after the first assembly (from the first, for
FunctionSpace.create_matrix's), seqaij/mpiaij matrices are filled by adding element matrices
straight into their CSR values.  That path must give
the matrices MatSetValuesLocal gives, entry by entry, for any mix of Q1/P0 fields, Dirichlet
constraints, boundary-face Jacobians and ``diagonal=`` entries; repeated assemblies must be
identical and bump the matrix state (so preconditioners are rebuilt); other matrix types and
entries outside the pattern fall back to MatSetValuesLocal.  Serial and on 2 ranks.  Also
the code generation the loops come from (plexem.fem.codegen): kernel_reads, and what
specialise writes from a template."""

import numba
import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

from plexem import slots
from plexem.fem import assembly, codegen
from plexem.fem.assembly import Aux, Form
from plexem.fem.codegen import kernel_reads
from plexem.fem.space import ELEMENT_PATTERN_KEY, DirichletBC, Field, FunctionSpace
from plexem.fem.standard import laplace_jacobian
from plexem.fem.templates import mixed as mixed_template
from plexem.fem.templates import pointwise
from plexem.mesh.build import create_box
from plexem.physics import incompressible
from plexem.physics.kernel_blocks import zero_jacobian_blocks
from plexem.slots import SlotError

pytestmark = pytest.mark.parallel

RTOL = 1e-14


# -- kernels ----------------------------------------------------------------------------------
@numba.njit(cache=True)
def _coupled_jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3):
    """Every block nonzero, depending on x and u (nonlinear), scaled by k[0]; the diagonal
    blocks alike where x[0] < k[1] and not beyond (within some elements)."""
    n = g0.shape[0]
    for c in range(n):
        for e in range(n):
            s = k[0] * (1.0 + 0.1 * c + 0.03 * e + 0.2 * x[0] * x[1] + 0.05 * u[e] * u[c])
            g0[c, e] = s
            for d in range(3):
                g1[c, e, d] = 0.1 * s * (d + 1) - 0.02 * x[d]
                g2[c, e, d] = 0.07 * s * (2 - d) + 0.01 * gu[e, d]
                for f in range(3):
                    g3[c, e, d, f] = 0.01 * s * (d + 2 * f) + (1.0 if d == f else 0.0)
    for c in range(n):
        bump = 0.5 * c if x[0] >= k[1] else 0.0
        for d in range(3):
            for f in range(3):
                g3[c, c, d, f] = k[0] * ((1.0 + bump) if d == f else 0.1 * x[2])


@numba.njit(cache=True)
def _robin_jacobian(u, gu, a, ga, x, n, k, g0, g1, g2, g3):
    """A boundary Jacobian: (1 + x_1) u v + 0.5 (n . grad u_0) v_0."""
    nc = g0.shape[0]
    for c in range(nc):
        for e in range(nc):
            g0[c, e] = (1.0 + x[1]) if c == e else 0.0
            for d in range(3):
                g1[c, e, d] = 0.5 * n[d] if (c == 0 and e == 0) else 0.0
                g2[c, e, d] = 0.0
                for f in range(3):
                    g3[c, e, d, f] = 0.0


@numba.njit(cache=True)
def _ep_jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3):
    """The structure of the monodomain Jacobian on (v, n, xi): shift * mass and an
    anisotropic, v-dependent diffusion on v only (n and xi get ``diagonal=`` entries)."""
    zero_jacobian_blocks(g0, g1, g2, g3)
    g0[0, 0] = k[0]
    for d in range(3):
        g2[0, 0, d] = 0.1 * gu[0, d] * (1.0 + x[d])
        for f in range(3):
            g3[0, 0, d, f] = (1.0 + u[0] * u[0]) * ((2.0 if d == 0 else 1.0) if d == f else 0.2)


@numba.njit(cache=True)
def _linear_coefficients(c, e, x):
    """Coefficient of the linear test operator coupling components c and e at x."""
    return 1.0 + 0.25 * c - 0.1 * e + 0.3 * x[0] - 0.2 * x[2] * x[1]


@numba.njit(cache=True)
def _linear_residual(u, gu, a, ga, x, k, f0, f1):
    """F(u) = sum over e of A_ce u_e, B, C, D terms: linear in u with the Jacobian below."""
    n = f0.shape[0]
    for c in range(n):
        s0 = 0.0
        for e in range(n):
            s = _linear_coefficients(c, e, x)
            s0 += s * u[e]
            for d in range(3):
                s0 += 0.1 * s * gu[e, d]
        f0[c] = s0
        for d in range(3):
            s1 = 0.0
            for e in range(n):
                s = _linear_coefficients(c, e, x)
                s1 += 0.2 * s * u[e]
                for f in range(3):
                    s1 += _linear_g3(c, e, d, f, x) * gu[e, f]
            f1[c, d] = s1


@numba.njit(cache=True)
def _linear_g3(c, e, d, f, x):
    """g3 of the linear operator: diagonal blocks alike for x[0] < 0.5, not beyond."""
    if c == e:
        bump = 0.5 * c if x[0] >= 0.5 else 0.0
        return (1.0 + bump) if d == f else 0.0
    return 0.01 * (c + e + d + f) * _linear_coefficients(c, e, x)


@numba.njit(cache=True)
def _linear_jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3):
    n = g0.shape[0]
    for c in range(n):
        for e in range(n):
            s = _linear_coefficients(c, e, x)
            g0[c, e] = s
            for d in range(3):
                g1[c, e, d] = 0.1 * s
                g2[c, e, d] = 0.2 * s
                for f in range(3):
                    g3[c, e, d, f] = _linear_g3(c, e, d, f, x)


@numba.njit(cache=True)
def _aux_residual(u, gu, a, ga, x, k, f0, f1):
    """Linear in u, with coefficients from the nodal aux a[0] (and its gradient) and the
    cell aux a[1]."""
    n = f0.shape[0]
    for c in range(n):
        f0[c] = (1.0 + a[0] * a[0]) * u[c] + a[1] * gu[c, 0]
        for d in range(3):
            f1[c, d] = (2.0 + a[1]) * gu[c, d] + ga[0, d] * u[c]


@numba.njit(cache=True)
def _aux_jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3):
    """The Jacobian of _aux_residual: reads the aux fields only (not u, gu or x)."""
    n = g0.shape[0]
    for c in range(n):
        for e in range(n):
            g0[c, e] = (1.0 + a[0] * a[0]) if c == e else 0.0
            for d in range(3):
                g1[c, e, d] = a[1] if (c == e and d == 0) else 0.0
                g2[c, e, d] = ga[0, d] if c == e else 0.0
                for f in range(3):
                    g3[c, e, d, f] = (2.0 + a[1]) if (c == e and d == f) else 0.0


def _helper(v):
    return v[0]


@numba.njit
def _reads_via_call(u, gu, a, ga, x, k, g0, g1, g2, g3):
    g0[0, 0] = _helper(gu) + k[0]


@numba.njit
def _reads_via_closure(u, gu, a, ga, x, k, g0, g1, g2, g3):
    def inner():
        return ga[0, 0]
    g0[0, 0] = inner()


@numba.njit
def _reassigns(u, gu, a, ga, x, k, g0, g1, g2, g3):
    x = g0
    g0[0, 0] = x[0, 0] + a[1]


# -- set-up -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def mesh():
    return create_box((5, 4, 3))


def _vertex_dofs(space, comps):
    """Local dof indices of components ``comps`` (of the point's dofs) at every local vertex."""
    mesh = space.mesh
    base = np.array([space.section.getOffset(p) for p in range(mesh.vstart, mesh.vend)])
    return np.concatenate([base + c for c in comps])


def _case(name, mesh):
    """(space, form, constants, diagonal) of a test case."""
    if name == "scalar":
        space = FunctionSpace(mesh, [Field("u", "Q1", 1)])
        return space, Form(space, None, laplace_jacobian), None
    if name == "vector_dirichlet":
        space = FunctionSpace(mesh, [Field("u", "Q1", 3)],
                              bcs=[DirichletBC("u", "xmin", components=[0, 2]),
                                   DirichletBC("u", "zmax", components=[1])])
        return space, Form(space, None, _coupled_jacobian, constants=[1.0, 0.5]), None
    if name == "q1_vector_p0":
        space = FunctionSpace(mesh, [Field("u", "Q1", 3), Field("p", "P0", 1)],
                              bcs=[DirichletBC("u", "ymin")])
        form = Form(space, None, _coupled_jacobian, constants=[1.0, 0.5],
                    boundary=[("xmax", None, _robin_jacobian), ("zmin", None, _robin_jacobian)])
        return space, form, None
    if name == "ep_diagonal":
        space = FunctionSpace(mesh, [Field(f, "Q1", 1) for f in ("v", "n", "xi")], name="ep")
        form = Form(space, None, _ep_jacobian, constants=[3.0])
        rows = _vertex_dofs(space, (1, 2))
        return space, form, (rows, np.linspace(1.0, 2.0, len(rows)))
    raise ValueError(name)


def _state(space, seed=0):
    u = space.create_global_vec()
    lo, hi = u.getOwnershipRange()
    rng = np.random.default_rng(seed)
    u.setArray(rng.uniform(-1.0, 1.0, u.getSize())[lo:hi])
    return u


@pytest.fixture
def paths(monkeypatch):
    """Counts of assemblies through MatSetValuesLocal ('local') and the CSR path ('csr'),
    and how many CSR attempts found every entry ('csr_ok')."""
    count = {"local": 0, "csr": 0, "csr_ok": 0}
    local, csr = Form._assemble_local, Form._assemble_csr

    def counted_local(self, *args):
        count["local"] += 1
        return local(self, *args)

    def counted_csr(self, *args):
        count["csr"] += 1
        ok = csr(self, *args)
        count["csr_ok"] += bool(ok)
        return ok

    monkeypatch.setattr(Form, "_assemble_local", counted_local)
    monkeypatch.setattr(Form, "_assemble_csr", counted_csr)
    return count


def _local_first(mat):
    """``mat`` (from FunctionSpace.create_matrix) assembled through MatSetValuesLocal the
    first time, as any matrix without plexem's complete element pattern is: the reference
    path of these tests."""
    mat.getDict().pop(ELEMENT_PATTERN_KEY, None)
    return mat


def _csr(mat):
    ai, aj, av = mat.getValuesCSR()
    return ai.copy(), aj.copy(), av.copy()


def _everywhere(ok):
    """ok on every rank: asserting collectively keeps the ranks in step when one fails."""
    return MPI.COMM_WORLD.allreduce(bool(ok), op=MPI.LAND)


def _assert_same(mat, ref, rtol=RTOL):
    """Same local rows, columns and, to rtol of the largest entry, values."""
    ai, aj, av = _csr(mat)
    ri, rj, rv = _csr(ref)
    assert _everywhere(np.array_equal(ai, ri) and np.array_equal(aj, rj))
    scale = MPI.COMM_WORLD.allreduce(float(np.abs(rv).max(initial=0.0)), op=MPI.MAX)
    err = MPI.COMM_WORLD.allreduce(float(np.abs(av - rv).max(initial=0.0)), op=MPI.MAX)
    assert err <= rtol * scale, (err, scale)


def _assert_same_operator(mat, ref, rtol=1e-13):
    """mat x = ref x for random x (for matrices whose patterns may differ)."""
    x = ref.createVecRight()
    y, z = ref.createVecLeft(), ref.createVecLeft()
    for seed in range(3):
        x.setArray(np.random.default_rng(seed).uniform(-1, 1, x.getLocalSize()))
        mat.mult(x, y)
        ref.mult(x, z)
        z.axpy(-1.0, y)
        assert z.norm() <= rtol * y.norm()


# -- tests ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["scalar", "vector_dirichlet", "q1_vector_p0", "ep_diagonal"])
def test_csr_path_matches_matsetvalueslocal(mesh, name, paths):
    space, form, diagonal = _case(name, mesh)
    u = _state(space)
    mat = _local_first(space.create_matrix())
    form.assemble_jacobian(u, mat, diagonal=diagonal)
    # The first assembly fixes the pattern, through MatSetValuesLocal.
    assert _everywhere(paths == {"local": 1, "csr": 0, "csr_ok": 0}), paths
    reference = mat.copy()
    assert reference.norm() > 0
    states = [mat.stateGet()]
    form.assemble_jacobian(u, mat, diagonal=diagonal)
    assert _everywhere(paths == {"local": 1, "csr": 1, "csr_ok": 1}), paths
    states.append(mat.stateGet())
    _assert_same(mat, reference)
    first = _csr(mat)
    form.assemble_jacobian(u, mat, diagonal=diagonal)
    assert _everywhere(paths == {"local": 1, "csr": 2, "csr_ok": 2}), paths
    states.append(mat.stateGet())
    again = _csr(mat)
    assert _everywhere(all(np.array_equal(a, b) for a, b in zip(first, again)))  # bitwise
    assert _everywhere(states[0] < states[1] < states[2]), states


@pytest.mark.parametrize("name", ["scalar", "vector_dirichlet", "q1_vector_p0", "ep_diagonal"])
def test_matrices_of_the_space_take_the_csr_path_from_their_first_assembly(mesh, name, paths):
    """FunctionSpace.create_matrix puts every element coupling in the pattern, so even the
    first assembly adds straight into the CSR values, and gives the MatSetValuesLocal
    matrix."""
    space, form, diagonal = _case(name, mesh)
    u = _state(space)
    mat = space.create_matrix()
    form.assemble_jacobian(u, mat, diagonal=diagonal)
    assert _everywhere(paths == {"local": 0, "csr": 1, "csr_ok": 1}), paths
    reference = _local_first(space.create_matrix())
    form.assemble_jacobian(u, reference, diagonal=diagonal)
    assert _everywhere(paths == {"local": 1, "csr": 1, "csr_ok": 1}), paths
    assert reference.norm() > 0
    _assert_same(mat, reference)


@pytest.mark.parametrize("name", ["scalar", "vector_dirichlet", "q1_vector_p0", "ep_diagonal"])
def test_insertion_map_matches_the_searched_csr_path_bitwise(mesh, name, monkeypatch):
    """The re-assemblies go through the insertion map built at the first direct assembly
    (loops.INSERT_MAP) and give, bit for bit, the matrix of the CSR path that searches each
    position (_coupled_jacobian's diagonal blocks are active in some elements only)."""
    space, form, diagonal = _case(name, mesh)
    u = _state(space)
    mat = _local_first(space.create_matrix())
    form.assemble_jacobian(u, mat, diagonal=diagonal)  # MatSetValuesLocal: the pattern
    form.assemble_jacobian(u, mat, diagonal=diagonal)  # the map, built
    maps = assembly._CSRMaps.of(mat)
    assert _everywhere(maps is not None and maps.element_maps.get(form) is not None)
    with_map = _csr(mat)
    monkeypatch.setattr(assembly, "_insertion_map_of", lambda form, csr, arrays: None)
    form.assemble_jacobian(u, mat, diagonal=diagonal)
    searched = _csr(mat)
    assert _everywhere(all(np.array_equal(a, b) for a, b in zip(with_map, searched)))
    assert mat.norm() > 0


@pytest.mark.parametrize("name", ["scalar", "vector_dirichlet", "q1_vector_p0"])
def test_public_insertion_map_is_the_map_of_the_loops(mesh, name):
    """assembly.insertion_map (which the EP solver's compiled loops use) is the map the
    Jacobian loops of a Form build, entry for entry, and refuses a pattern that lacks an
    element entry."""
    space, form, diagonal = _case(name, mesh)
    u = _state(space)
    mat = space.create_matrix()
    form.assemble_jacobian(u, mat, diagonal=diagonal)
    loops_map = assembly._CSRMaps.of(mat).element_maps[form]
    public = assembly.insertion_map(mat, space.cell_dofs)
    assert _everywhere(np.array_equal(public, loops_map) and public.dtype == loops_map.dtype)
    faces = Form(space, None, None, boundary=[("xmax", None, _robin_jacobian)])
    with pytest.raises(ValueError, match="not in the matrix's nonzero pattern"):
        assembly.insertion_map(_face_pattern(space, faces, u), space.cell_dofs)


def _face_pattern(space, faces, u):
    """An AIJ matrix of the space's layout holding only what the face Jacobian touches."""
    ref = space.create_matrix()
    lgmap = ref.getLGMap()[0]
    mat = PETSc.Mat().createAIJ(ref.getSizes(), bsize=ref.getBlockSize(), nnz=(100, 100),
                                comm=ref.getComm())
    mat.setLGMap(lgmap, lgmap)
    mat.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
    mat.setUp()
    faces.assemble_jacobian(u, mat)
    return mat


def test_csr_path_with_another_state_and_wrapper(mesh, paths):
    """A different u gives the MatSetValuesLocal matrix at that u, also through another
    petsc4py wrapper of the same matrix (as TS callbacks receive)."""
    space, form, _ = _case("q1_vector_p0", mesh)
    mat = _local_first(space.create_matrix())
    form.assemble_jacobian(_state(space, 1), mat)
    u = _state(space, 2)
    reference = _local_first(space.create_matrix())
    form.assemble_jacobian(u, reference)  # first assembly of that matrix: MatSetValuesLocal
    ksp = PETSc.KSP().create(comm=mat.getComm())
    ksp.setOperators(mat)
    wrapper = ksp.getOperators()[0]
    form.assemble_jacobian(u, wrapper)
    assert _everywhere(paths["csr_ok"] == 1), paths
    _assert_same(mat, reference)
    ksp.destroy()


def test_preconditioner_rebuilt_after_csr_assembly(mesh, paths):
    """An exact preconditioner (redundant LU) set up for one matrix is refactored after the
    values change through the CSR path: preonly then solves the new system exactly."""
    space, form, _ = _case("q1_vector_p0", mesh)
    u = _state(space)
    mat = _local_first(space.create_matrix())
    form.assemble_jacobian(u, mat)
    ksp = PETSc.KSP().create(comm=mat.getComm())
    ksp.setOperators(mat)
    ksp.setType("preonly")
    ksp.getPC().setType("redundant")
    b = mat.createVecLeft()
    b.set(1.0)
    x = mat.createVecRight()
    ksp.solve(b, x)
    form.constants[0] = 3.0  # new values, same pattern
    form.assemble_jacobian(u, mat)
    assert _everywhere(paths["csr_ok"] == 1), paths
    ksp.solve(b, x)
    r = b.duplicate()
    mat.mult(x, r)
    r.axpy(-1.0, b)
    assert r.norm() < 1e-8 * b.norm()
    ksp.destroy()


def test_other_matrix_types_use_matsetvalueslocal(mesh, paths):
    space, form, _ = _case("vector_dirichlet", mesh)
    u = _state(space)
    aij = _local_first(space.create_matrix())
    form.assemble_jacobian(u, aij)
    space.dm.setMatType("baij")
    try:
        baij = _local_first(space.create_matrix())
    finally:
        space.dm.setMatType("aij")
    assert _everywhere("baij" in baij.getType())
    form.assemble_jacobian(u, baij)
    form.assemble_jacobian(u, baij)
    assert _everywhere(paths == {"local": 3, "csr": 0, "csr_ok": 0}), paths
    _assert_same_operator(baij, aij)


def test_entry_outside_pattern_falls_back(mesh, paths):
    """A matrix whose pattern holds only what a boundary-face Jacobian touches: the CSR
    attempt of a cell Jacobian misses entries and the assembly is redone, correctly, through
    MatSetValuesLocal (which may add entries to this matrix)."""
    space = FunctionSpace(mesh, [Field("u", "Q1", 2)])
    faces = Form(space, None, None, boundary=[("xmax", None, _robin_jacobian)])
    cells = Form(space, None, _coupled_jacobian, constants=[1.0, 0.5])
    reference = _local_first(space.create_matrix())
    u = _state(space)
    cells.assemble_jacobian(u, reference)
    # A bare AIJ matrix with room for every entry, not the DM's (which is pre-filled).
    lgmap = reference.getLGMap()[0]
    mat = PETSc.Mat().createAIJ(reference.getSizes(), bsize=reference.getBlockSize(),
                                nnz=(100, 100), comm=reference.getComm())
    mat.setLGMap(lgmap, lgmap)
    mat.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
    mat.setUp()
    faces.assemble_jacobian(u, mat)
    before = mat.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)["nz_used"]
    cells.assemble_jacobian(u, mat)
    assert _everywhere(paths == {"local": 3, "csr": 1, "csr_ok": 0}), paths
    assert mat.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)["nz_used"] > before
    _assert_same_operator(mat, reference)
    cells.assemble_jacobian(u, mat)  # pattern complete now: the CSR path finds everything
    assert _everywhere(paths == {"local": 3, "csr": 2, "csr_ok": 1}), paths
    _assert_same_operator(mat, reference)


@pytest.mark.parametrize("fields", [[("u", "Q1", 3)], [("u", "Q1", 2), ("p", "P0", 2)]])
def test_jacobian_of_linear_residual(mesh, fields, paths):
    """For a linear F, F(du) - F(0) = J du: checks the element matrices, which both
    insertion paths share, against the residual loop, which computes element vectors
    independently."""
    space = FunctionSpace(mesh, [Field(*f) for f in fields], bcs=[DirichletBC("u", "xmin",
                                                                              value=0.7)])
    form = Form(space, _linear_residual, _linear_jacobian)
    mat = _local_first(space.create_matrix())
    zero = space.create_global_vec()
    zero.zeroEntries()
    du = _state(space, 3)
    f0, f1, jdu = zero.duplicate(), zero.duplicate(), zero.duplicate()
    form.assemble_residual(zero, f0)
    form.assemble_residual(du, f1)
    f1.axpy(-1.0, f0)
    for _ in range(2):  # MatSetValuesLocal, then the CSR path
        form.assemble_jacobian(zero, mat)
        mat.mult(du, jdu)
        jdu.axpy(-1.0, f1)
        assert jdu.norm() <= 1e-12 * f1.norm()
    assert _everywhere(paths["csr_ok"] == 1), paths


@pytest.mark.parametrize("case", ["linear", "aux"])
def test_jacobian_skipping_unread_inputs(mesh, case, paths):
    """The loops skip the inputs a Jacobian kernel does not read (here u and gu, and x for
    the aux kernel): its matrix must still be the derivative of a residual whose loop
    evaluates all of them, through both insertion paths."""
    space = FunctionSpace(mesh, [Field("u", "Q1", 2)], bcs=[DirichletBC("u", "xmin")])
    nq = space.quadrature.points.shape[0]
    if case == "linear":
        res, jac, aux = _linear_residual, _linear_jacobian, None
    else:
        res, jac = _aux_residual, _aux_jacobian
        m = space.mesh
        aux = Aux(m, nq, nodal=np.sin(3.0 * m.coordinates[:, 0]) + m.coordinates[:, 1],
                  cell=np.linspace(0.5, 1.5, m.num_cells))
    assert kernel_reads(jac)[:5] == ((False,) * 4 + (True,) if case == "linear"
                                     else (False, False, True, True, False))
    assert kernel_reads(res)[:2] == (True, True)
    form = Form(space, res, jac, aux=aux)
    mat = _local_first(space.create_matrix())
    zero = space.create_global_vec()
    zero.zeroEntries()
    du = _state(space, 5)
    f0, f1, jdu = zero.duplicate(), zero.duplicate(), zero.duplicate()
    form.assemble_residual(zero, f0)
    form.assemble_residual(du, f1)
    f1.axpy(-1.0, f0)
    for _ in range(2):  # MatSetValuesLocal, then the CSR path, each at a nonzero state
        form.assemble_jacobian(du, mat)
        mat.mult(du, jdu)
        jdu.axpy(-1.0, f1)
        assert jdu.norm() <= 1e-12 * f1.norm()
    assert _everywhere(paths["csr_ok"] == 1), paths


def test_kernel_reads_is_conservative():
    """A parameter counts as read if it is passed on, captured by a nested function or
    reassigned; unread ones are the parameters no instruction loads."""
    assert kernel_reads(laplace_jacobian) == (False,) * 6 + (True,) * 4
    assert kernel_reads(_reads_via_call) == (False, True, False, False, False, True, True,
                                             False, False, False)
    assert kernel_reads(_reads_via_closure)[:6] == (False, False, False, True, False, False)
    assert kernel_reads(_reassigns)[:6] == (False, False, True, False, True, False)


def test_specialised_template_replaces_only_the_slot_import():
    """specialise writes the template with its plexem.slots import replaced by the bound
    names, on as many lines (the template's line numbers stay valid): a kernel imported by
    module and name with its kernel_reads tuple, a constant as a literal, a module imported;
    the slots left unbound stay placeholders."""
    template = codegen.Template(mixed_template, PROJECTED=False, K_AUGMENTED=3)
    source = codegen.specialised_source(template, {"formulation": incompressible,
                                                   "jacobian_kernel": _coupled_jacobian})
    original = open(mixed_template.__file__).read().splitlines()
    generated = source.splitlines()
    assert generated[-1].startswith("# generated by plexem.fem.codegen")
    changed = [i for i, (a, b) in enumerate(zip(original, generated)) if a != b]
    assert len(generated) == len(original) + 1 and len(changed) == 1
    line = generated[changed[0]]
    assert original[changed[0]].startswith("from plexem.slots import")
    for statement in ("K_AUGMENTED = 3", "PROJECTED = False",
                      "import plexem.physics.incompressible as formulation",
                      f"from {__name__} import _coupled_jacobian as jacobian_kernel",
                      "from plexem.slots import residual_kernel"):
        assert statement in line.split("; "), line
    pointwise_source = codegen.specialised_source(pointwise, {"jacobian_kernel": laplace_jacobian})
    reads = f"jacobian_kernel_reads = {kernel_reads(laplace_jacobian)!r}"
    assert reads in pointwise_source.splitlines()
    # One module per source: the same functions again.
    a = codegen.specialise(pointwise, {"jacobian_kernel": laplace_jacobian}, ["jacobian_cells"])
    b = codegen.specialise(pointwise, {"jacobian_kernel": laplace_jacobian}, ["jacobian_cells"])
    assert a[0] is b[0]


def test_unbound_slots_and_bad_bindings_fail_clearly(mesh):
    """A template function compiled without its slot bound fails in numba's typing, naming
    the placeholder; calling a placeholder from Python raises SlotError; bindings of unknown
    slots, of functions that generated code cannot import and of unsupported values are
    refused."""
    space = FunctionSpace(mesh, [Field("u", "Q1", 1)])
    form = assembly._FunctionalForm(space, None, (), None)
    uarr = np.zeros(space.create_local_vec().getLocalSize())
    with pytest.raises(numba.core.errors.TypingError,
                       match="'functional_kernel' is a placeholder of plexem.slots"):
        pointwise.functional_cells(*form._cell_args(uarr))
    with pytest.raises(SlotError, match="'residual_kernel' is a placeholder"):
        slots.residual_kernel()
    with pytest.raises(ValueError, match="has no slot material_energy"):
        codegen.specialised_source(pointwise, {"material_energy": laplace_jacobian})

    @numba.njit
    def local(u, gu, a, ga, x, k, g0, g1, g2, g3):
        g0[0, 0] = 1.0

    with pytest.raises(TypeError, match="module-level"):
        codegen.specialised_source(pointwise, {"jacobian_kernel": local})
    with pytest.raises(TypeError, match="cannot bind"):
        codegen.specialised_source(codegen.Template(mixed_template, PROJECTED=np.inf))


def test_csr_maps_of_constrained_and_ghost_dofs(mesh):
    """The per-dof maps: Dirichlet dofs are neither rows nor columns, owned dofs are rows and
    diagonal-block columns, ghost dofs ghost rows and off-diagonal-block columns."""
    space, form, _ = _case("vector_dirichlet", mesh)
    mat = _local_first(space.create_matrix())
    form.assemble_jacobian(_state(space), mat)
    maps = assembly._CSRMaps.of(mat)
    assert maps is not None
    lg = mat.getLGMap()[0].getIndices()
    constrained = lg < 0
    assert constrained.sum() == len(np.unique(space.bc_dofs))
    assert np.all(maps.rowl[constrained] < 0) and np.all(maps.cold[constrained] < 0)
    assert np.all(maps.colo[constrained] == -1)
    free = ~constrained
    rstart, rend = mat.getOwnershipRange()
    owned = (lg >= rstart) & (lg < rend)
    assert np.array_equal(maps.rowl[owned], lg[owned] - rstart)
    assert np.array_equal(maps.cold[owned], lg[owned] - rstart)
    ghost = free & ~owned
    assert np.all(maps.rowl[ghost] == -2) and np.all(maps.cold[ghost] == -1)
    # A ghost column is in the off-diagonal block unless no owned row couples to it.
    assert np.all((maps.colo[ghost] >= 0) | (maps.colo[ghost] == -2))
    if mat.getComm().getSize() == 1:
        assert not ghost.any()
