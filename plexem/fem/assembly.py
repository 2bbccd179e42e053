"""Generic assembly of residuals, Jacobians and functionals from pointwise kernels.

A ``Form`` binds a FunctionSpace, pointwise kernels (signatures in plexem.fem.loops),
auxiliary fields and constants.  Each call gathers the local (ghosted) solution, runs one
compiled loop over the cells (and the labelled boundary faces) that evaluates the kernels
and inserts into the local residual / the matrix (MatSetValuesLocal called from compiled
code), then does one PETSc assembly.  Python touches each call a few times, never each cell.
"""

import numpy as np

from plexem.fem import loops
from plexem.fem.codegen import specialise
from plexem.fem.geometry import cell_geometry, face_geometry
from plexem.fem.reference import HEX_FACE_AXIS, Quadrature
from plexem.petsc import init

PETSc = init()


class Aux:
    """Auxiliary fields for the kernels: nodal (nverts x k, interpolated with gradients),
    per cell (ncells x k) and per quadrature point (ncells x nq x k) arrays."""

    def __init__(self, mesh, nq, nodal=None, cell=None, point=None):
        self.nodal = _as2(nodal, mesh.num_vertices)
        self.cell = _as2(cell, mesh.num_cells)
        if point is None:
            point = np.zeros((mesh.num_cells, nq, 0))
        self.point = np.ascontiguousarray(point, dtype=np.float64)
        if self.point.shape[:2] != (mesh.num_cells, nq):
            raise ValueError(f"point aux must be (ncells, nq, k) = ({mesh.num_cells}, {nq}, k), "
                             f"got {self.point.shape}")

    @property
    def size(self):
        return self.nodal.shape[1] + self.cell.shape[1] + self.point.shape[2]


def _as2(arr, n):
    if arr is None:
        return np.zeros((n, 0))
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.shape[0] != n:
        raise ValueError(f"aux array has {arr.shape[0]} rows, expected {n}")
    return arr


class Geometry:
    """Quadrature geometry of a space's mesh, computed once: J^-1 and w det J per point."""

    def __init__(self, space, quad):
        mesh = space.mesh
        self.quadrature = quad
        self.invj, detj = cell_geometry(mesh.coordinates, mesh.cell_vertices, quad.dphi)
        self.wdet = detj * quad.weights[None, :]
        self.face_axis = np.ascontiguousarray(HEX_FACE_AXIS, dtype=np.int64)
        self._faces = {}
        self.space = space

    def faces(self, label):
        """(cells, local faces, J^-1, da, normal) at the Gauss points of a boundary label."""
        if label not in self._faces:
            mesh = self.space.mesh
            quad = self.quadrature
            cells, lfaces = mesh.boundary_faces(label)
            invj, da, normal = face_geometry(mesh.coordinates, mesh.cell_vertices, cells,
                                             lfaces, quad.face_dphi, self.face_axis)
            da = da * quad.face_weights[lfaces]
            self._faces[label] = (cells, lfaces, invj, da, normal)
        return self._faces[label]


def geometry_of(space, order=None):
    """The Geometry of a space for a Gauss rule of ``order`` points per direction (default:
    the space's), computed once per space and order."""
    cache = space.__dict__.setdefault("_geometries", {})
    order = order or space.quadrature.order
    if order not in cache:
        quad = space.quadrature if order == space.quadrature.order else Quadrature(order)
        cache[order] = Geometry(space, quad)
    return cache[order]


class Form:
    """Residual/Jacobian/functional of pointwise kernels on a FunctionSpace.

    ``residual``, ``jacobian``: cell kernels; ``boundary``: list of
    (label, residual_kernel, jacobian_kernel) integrated over the faces of that label
    (either kernel may be None); ``constants``: float array passed to every kernel;
    ``aux``: an Aux (or None).
    """

    def __init__(self, space, residual=None, jacobian=None, boundary=(), constants=(),
                 aux=None, quadrature_order=None):
        self.space = space
        self.geometry = geometry_of(space, quadrature_order)
        self.quadrature = self.geometry.quadrature
        self.constants = np.ascontiguousarray(constants, dtype=np.float64).reshape(-1)
        nq = self.quadrature.points.shape[0]
        self.aux = aux or Aux(space.mesh, nq)
        self.cells = np.arange(space.mesh.num_cells, dtype=np.int64)
        self._res = specialise(loops.TEMPLATE, {"residual_kernel": residual},
                               ["residual_cells"])[0] if residual is not None else None
        self._jac = specialise(loops.TEMPLATE, {"jacobian_kernel": jacobian},
                               ["jacobian_cells"])[0] if jacobian is not None else None
        self.boundary = []
        for label, fres, fjac in boundary:
            r = specialise(loops.TEMPLATE, {"boundary_residual_kernel": fres},
                           ["residual_faces"])[0] if fres is not None else None
            j = specialise(loops.TEMPLATE, {"boundary_jacobian_kernel": fjac},
                           ["jacobian_faces"])[0] if fjac is not None else None
            self.boundary.append((label, r, j))
            self.geometry.faces(label)  # fails early on a missing label
        self._uloc = space.create_local_vec()
        self._rloc = space.create_local_vec()

    def _cell_args(self, uarr):
        s, g = self.space, self.geometry
        q = self.quadrature
        return (self.cells, s.cell_dofs, s.mesh.cell_vertices, s.mesh.coordinates, uarr,
                s.comp_family, s.comp_offset, s.comp_stride, q.phi, q.dphi, g.invj, g.wdet,
                self.aux.nodal, self.aux.cell, self.aux.point, self.constants)

    def _face_args(self, label, uarr):
        s = self.space
        q = self.quadrature
        cells, lfaces, invj, da, normal = self.geometry.faces(label)
        return (cells, lfaces, s.cell_dofs, s.mesh.cell_vertices, s.mesh.coordinates, uarr,
                s.comp_family, s.comp_offset, s.comp_stride, q.face_phi, q.face_dphi, invj, da,
                normal, self.aux.nodal, self.aux.cell, self.constants)

    def local_solution(self, u):
        """Local array of a global Vec ``u`` with ghosts and Dirichlet values filled in."""
        self.space.global_to_local(u, self._uloc)
        return self._uloc.getArray(readonly=True)

    def assemble_residual(self, u, r):
        """r = F(u) for global Vecs u and r (constrained dofs are not part of r)."""
        uarr = self.local_solution(u)
        self._rloc.zeroEntries()
        rarr = self._rloc.getArray()
        if self._res is not None:
            self._res(*self._cell_args(uarr), rarr)
        for label, fres, _ in self.boundary:
            if fres is not None:
                fres(*self._face_args(label, uarr), rarr)
        self.space.local_to_global(self._rloc, r, add=True)
        return r

    def assemble_jacobian(self, u, mat, diagonal=None):
        """mat = dF/du at u (zeroed first, then assembled).

        ``diagonal`` = (local dof indices, values) adds values to those diagonal entries in
        the same assembly (so entries the kernels never touch still exist in the pattern).
        """
        uarr = self.local_solution(u)
        mat.zeroEntries()
        handle = mat.handle
        ierr = 0
        if self._jac is not None:
            ierr |= self._jac(*self._cell_args(uarr), handle)
        for label, _, fjac in self.boundary:
            if fjac is not None:
                ierr |= fjac(*self._face_args(label, uarr), handle)
        if ierr:
            raise RuntimeError(f"MatSetValuesLocal failed (error {ierr}) assembling "
                               f"{self.space.name}")
        if diagonal is not None:
            rows, vals = diagonal
            if len(rows):
                r = np.ascontiguousarray(np.asarray(rows).reshape(-1, 1), dtype=PETSc.IntType)
                mat.setValuesLocalRCV(r, r, np.ascontiguousarray(vals, dtype=float).reshape(-1, 1),
                                      addv=PETSc.InsertMode.ADD_VALUES)
        mat.assemble()
        return mat


def integrate(space, kernel, u=None, aux=None, constants=(), label=None,
              quadrature_order=None):
    """Global integral of a functional kernel over the mesh (or the faces of ``label``).

    ``u`` is a global Vec of ``space`` (None: zeros, Dirichlet values inserted).  Error norms
    should use ``quadrature_order=3``: the 2-point rule samples Q1 gradients at their
    superconvergent points and would overstate the H1 rate.  Collective.
    """
    uloc = space.create_local_vec()
    if u is not None:
        space.global_to_local(u, uloc)
    else:
        uloc.zeroEntries()
        space.insert_dirichlet(uloc)
    form = _FunctionalForm(space, aux, constants, quadrature_order)
    uarr = uloc.getArray(readonly=True)
    if label is None:
        fn = specialise(loops.TEMPLATE, {"functional_kernel": kernel}, ["functional_cells"])[0]
        local = fn(*form._cell_args(uarr))
    else:
        fn = specialise(loops.TEMPLATE, {"boundary_functional_kernel": kernel},
                        ["functional_faces"])[0]
        local = fn(*form._face_args(label, uarr))
    return space.mesh.comm.allreduce(local)


class _FunctionalForm(Form):
    """The argument plumbing of a Form, without kernels (for ``integrate``)."""

    def __init__(self, space, aux, constants, quadrature_order):
        self.space = space
        self.geometry = geometry_of(space, quadrature_order)
        self.quadrature = self.geometry.quadrature
        self.constants = np.ascontiguousarray(constants, dtype=np.float64).reshape(-1)
        self.aux = aux or Aux(space.mesh, self.quadrature.points.shape[0])
        self.cells = np.arange(space.mesh.num_cells, dtype=np.int64)
