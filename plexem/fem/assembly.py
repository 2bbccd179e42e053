"""Generic assembly of residuals, Jacobians and functionals from pointwise kernels.

A ``Form`` binds a FunctionSpace, pointwise kernels (signatures in plexem.fem.loops),
auxiliary fields and constants.  Each call gathers the local (ghosted) solution, runs one
compiled loop over the cells (and the labelled boundary faces) that evaluates the kernels
and inserts into the local residual / the matrix, then does one PETSc assembly.  Python
touches each call a few times, never each cell.

Jacobians go into the matrix in one of two ways.  The first assembly into a matrix (which
fixes its nonzero pattern), and every assembly into a matrix type other than seqaij/mpiaij,
calls MatSetValuesLocal from compiled code per element.  Later assemblies into seqaij/mpiaij
add the element matrices of the rows this rank owns straight into the CSR value arrays of
the matrix, through a map from each element entry to its position in the pattern (built at
the first such assembly), which costs a fraction of the generic insertion; rows of ghost
dofs still go through MatSetValuesLocal.  The seqaij/mpiaij matrices of
FunctionSpace.create_matrix hold every element coupling from the start, so they take the
direct path from their first assembly.  If an entry is not in the pattern, that assembly is
redone through MatSetValuesLocal.
"""

import contextlib
import weakref

import numpy as np

from plexem.fem import loops
from plexem.fem.codegen import specialise
from plexem.fem.geometry import cell_geometry, face_geometry
from plexem.fem.reference import HEX_FACE_AXIS, Quadrature
from plexem.fem.space import ELEMENT_PATTERN_KEY, FRAMES_KEY
from plexem.fem.templates import pointwise
from plexem.petsc import CSRArrays, aij_blocks, init, nonzero_state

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
    (label, residual_kernel, jacobian_kernel[, constants]) integrated over the faces of that
    label (either kernel may be None; the optional float array replaces ``constants`` for
    those two kernels); ``constants``: float array passed to every other kernel;
    ``aux``: an Aux (or None).
    """

    def __init__(self, space, residual=None, jacobian=None, boundary=(), constants=(),
                 aux=None, quadrature_order=None, template=None):
        self.space = space
        # ``template``: the template of the cell loops (a module or a codegen.Template:
        # plexem.fem.templates.pointwise by default; plexem.fem.mixed's for the condensed
        # mechanics).  Its entry points have the same names and arguments; only what the
        # kernels mean differs.
        template = template or pointwise
        self.geometry = geometry_of(space, quadrature_order)
        self.quadrature = self.geometry.quadrature
        self.constants = np.ascontiguousarray(constants, dtype=np.float64).reshape(-1)
        nq = self.quadrature.points.shape[0]
        self.aux = aux or Aux(space.mesh, nq)
        self.cells = np.arange(space.mesh.num_cells, dtype=np.int64)
        self._res = specialise(template, {"residual_kernel": residual},
                               ["residual_cells"])[0] if residual is not None else None
        # _jac / _jac_aij: the cell loop through MatSetValuesLocal / with the insertion modes
        # of plexem.fem.loops; the same for each boundary label in _jac_faces.
        self._jac, self._jac_aij = specialise(
            template, {"jacobian_kernel": jacobian},
            ["jacobian_cells", "jacobian_cells_aij"]) if jacobian is not None else (None, None)
        self.boundary = []
        self._jac_faces = {}
        self._face_constants = []
        for entry in boundary:
            label, fres, fjac = entry[:3]
            self._face_constants.append(
                np.ascontiguousarray(entry[3], dtype=np.float64).reshape(-1)
                if len(entry) > 3 else self.constants)
            r = specialise(pointwise, {"boundary_residual_kernel": fres},
                           ["residual_faces"])[0] if fres is not None else None
            j = None
            if fjac is not None:
                j, self._jac_faces[len(self.boundary)] = specialise(
                    pointwise, {"boundary_jacobian_kernel": fjac},
                    ["jacobian_faces", "jacobian_faces_aij"])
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

    def _face_args(self, index, uarr):
        label = self.boundary[index][0]
        s = self.space
        q = self.quadrature
        cells, lfaces, invj, da, normal = self.geometry.faces(label)
        return (cells, lfaces, s.cell_dofs, s.mesh.cell_vertices, s.mesh.coordinates, uarr,
                s.comp_family, s.comp_offset, s.comp_stride, q.face_phi, q.face_dphi, invj, da,
                normal, self.aux.nodal, self.aux.cell, self._face_constants[index])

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
            # What the cell loop returns (None for the pointwise template; the smallest
            # det F at the quadrature points for plexem.fem.mixed's), for the caller's checks.
            self.cell_status = self._res(*self._cell_args(uarr), rarr)
        for index, (_, fres, _) in enumerate(self.boundary):
            if fres is not None:
                fres(*self._face_args(index, uarr), rarr)
        self.space.local_to_global(self._rloc, r, add=True)
        return r

    def assemble_jacobian(self, u, mat, diagonal=None):
        """mat = dF/du at u (zeroed first, then assembled).

        ``diagonal`` = (local dof indices, values) adds values to those diagonal entries in
        the same assembly (so entries the kernels never touch still exist in the pattern).
        """
        frames = mat.getDict().get(FRAMES_KEY)
        if frames is not None:
            # A space with rotated vertices (plexem.fem.frames): the Cartesian matrix A as
            # usual, then mat = P^T A P.
            cart, P = frames
            self.assemble_jacobian(u, cart, diagonal)
            cart.ptap(P, result=mat)
            return mat
        uarr = self.local_solution(u)
        csr = _CSRMaps.of(mat)
        mat.zeroEntries()
        if csr is None or not self._assemble_csr(uarr, mat, csr, diagonal):
            if csr is not None:  # an entry outside the pattern: start again, generically
                mat.zeroEntries()
            self._assemble_local(uarr, mat, diagonal)
            csr = None
        mat.assemble()
        if csr is None:
            _CSRMaps.record(mat)
        return mat

    def _check(self, ierr):
        if ierr:
            raise RuntimeError(f"MatSetValuesLocal failed (error {ierr}) assembling "
                               f"{self.space.name}")

    def _assemble_local(self, uarr, mat, diagonal):
        """Every element matrix and the diagonal entries through MatSetValuesLocal."""
        handle = mat.handle
        ierr = 0
        if self._jac is not None:
            ierr |= self._jac(*self._cell_args(uarr), handle)
        for index, (_, _, fjac) in enumerate(self.boundary):
            if fjac is not None:
                ierr |= fjac(*self._face_args(index, uarr), handle)
        self._check(ierr)
        if diagonal is not None:
            rows, vals = _diagonal_arrays(diagonal)
            _add_diagonal_local(mat, rows, vals)

    def _assemble_csr(self, uarr, mat, csr, diagonal):
        """Owned rows straight into the AIJ values, then ghost rows through
        MatSetValuesLocal; False (and nothing sent to other ranks) if an entry is missing
        from the pattern."""
        maps = (csr.rowl, csr.cold, csr.colo)
        handle = mat.handle
        cell_args = self._cell_args(uarr) if self._jac_aij is not None else None
        face_args = {index: self._face_args(index, uarr) for index in self._jac_faces}
        ghosts = {}
        with contextlib.ExitStack() as stack:
            arrays = stack.enter_context(CSRArrays(csr.ad))
            arrays += (stack.enter_context(CSRArrays(csr.ao)) if csr.ao is not None
                       else csr.empty)
            if cell_args is not None:
                ghost = np.empty(len(self.cells), dtype=np.int64)
                pos = _insertion_map_of(self, csr, arrays)
                mode = loops.INSERT_CSR if pos is None else loops.INSERT_MAP
                n = self._jac_aij(*cell_args, mode, handle, *maps, *arrays, ghost,
                                  loops.NO_MAP if pos is None else pos)
                if n < 0:
                    return False
                ghosts[None] = ghost[:n]
            for label, args in face_args.items():
                ghost = np.empty(len(args[0]), dtype=np.int64)
                n = self._jac_faces[label](*args, loops.INSERT_CSR, handle, *maps, *arrays,
                                           ghost, loops.NO_MAP)
                if n < 0:
                    return False
                ghosts[label] = ghost[:n]
            if diagonal is not None:
                rows, vals = _diagonal_arrays(diagonal)
                if loops.add_diagonal_csr(rows, vals, csr.rowl, csr.cold, *arrays[:3]) < 0:
                    return False
        # Only now, with every owned entry found, rows owned elsewhere go to PETSc's stash.
        ierr = 0
        for label, ghost in ghosts.items():
            if not len(ghost):
                continue
            if label is None:
                args = (ghost,) + cell_args[1:]
                ierr |= self._jac_aij(*args, loops.INSERT_GHOST, handle, *maps, *arrays, ghost,
                                      loops.NO_MAP)
            else:
                fcells, lfaces, cd, cv, x, ua, fam, off, st, fphi, fdphi, invj, da, nrm, an, \
                    ac, k = face_args[label]
                args = (fcells[ghost], lfaces[ghost], cd, cv, x, ua, fam, off, st, fphi, fdphi,
                        np.ascontiguousarray(invj[ghost]), np.ascontiguousarray(da[ghost]),
                        np.ascontiguousarray(nrm[ghost]), an, ac, k)
                ierr |= self._jac_faces[label](*args, loops.INSERT_GHOST, handle, *maps,
                                               *arrays, ghost, loops.NO_MAP)
        self._check(ierr)
        if diagonal is not None:
            ghost_rows = csr.rowl[rows] == loops.ROW_GHOST
            if ghost_rows.any():
                _add_diagonal_local(mat, rows[ghost_rows], vals[ghost_rows])
        return True


def _insertion_map_of(form, csr, arrays):
    """The cells' insertion map (loops.INSERT_MAP) for the matrix of ``csr``, built at the
    first direct assembly and kept with the matrix's maps (a new pattern makes new maps,
    hence a new insertion map); None if an element entry is not in the pattern."""
    maps = csr.element_maps
    if form not in maps:
        maps[form] = _build_insertion_map(form.cells, form.space.cell_dofs, csr, arrays)
    return maps[form]


def _build_insertion_map(cells, cell_dofs, csr, arrays):
    """loops.build_insertion_map of ``cells`` into the CSR blocks ``arrays`` (read-only:
    the loops' one signature, loops.NO_MAP), or None if an entry is not in the pattern."""
    ia_d, ja_d, _, ia_o, ja_o, _ = arrays
    ndof = cell_dofs.shape[1]
    big = max(len(ja_d), len(ja_o)) >= np.iinfo(np.int32).max - 2
    pos = np.empty((len(cells), ndof * ndof), dtype=np.int64 if big else np.int32)
    if loops.build_insertion_map(cells, cell_dofs, csr.rowl, csr.cold, csr.colo, ia_d, ja_d,
                                 ia_o, ja_o, pos):
        return None
    pos.flags.writeable = False
    return pos


def insertion_map(mat, cell_dofs):
    """Where each element matrix entry goes in the CSR values of the assembled seqaij or
    mpiaij ``mat`` (the map the Jacobian loops use, loops.INSERT_MAP):
    ``pos[c, i * ndof + j]`` for entry (i, j) of cell c, whose local dofs (indices of the
    matrix's local-to-global map) are ``cell_dofs[c]``, is its position in the values of
    the diagonal block Ad, or -(position in the off-diagonal block Ao) - 2, or -1 in a row
    owned by another rank or a column of a constrained dof.  Read-only; valid while the
    nonzero pattern is unchanged.  Raises ValueError if an entry of an owned row is not in
    the pattern.
    """
    csr = _CSRMaps(mat)
    cells = np.arange(cell_dofs.shape[0], dtype=np.int64)
    with contextlib.ExitStack() as stack:
        arrays = stack.enter_context(CSRArrays(csr.ad))
        arrays += (stack.enter_context(CSRArrays(csr.ao)) if csr.ao is not None
                   else csr.empty)
        pos = _build_insertion_map(cells, np.ascontiguousarray(cell_dofs), csr, arrays)
    if pos is None:
        raise ValueError("an element matrix entry is not in the matrix's nonzero pattern")
    return pos


def _diagonal_arrays(diagonal):
    """(local dof indices as PetscInt, float values) of a ``diagonal=`` argument."""
    rows, vals = diagonal
    rows = np.ascontiguousarray(np.asarray(rows).reshape(-1), dtype=PETSc.IntType)
    vals = np.ascontiguousarray(np.asarray(vals, dtype=float).reshape(-1))
    if rows.shape != vals.shape:
        raise ValueError(f"diagonal: {rows.size} rows but {vals.size} values")
    return rows, vals


def _add_diagonal_local(mat, rows, vals):
    if len(rows):
        r = rows.reshape(-1, 1)
        mat.setValuesLocalRCV(r, r, vals.reshape(-1, 1), addv=PETSc.InsertMode.ADD_VALUES)


class _CSRMaps:
    """Where each local dof of an AIJ matrix lives in its local CSR blocks.

    Per local dof (index of the matrix's local-to-global map): ``rowl`` its row in the
    owned rows (loops.ROW_CONSTRAINED for Dirichlet dofs, whose global index is negative,
    loops.ROW_GHOST for dofs owned elsewhere), ``cold`` its column in the diagonal block Ad
    (or -1) and otherwise ``colo`` its compressed column in the off-diagonal block Ao
    (loops.COL_CONSTRAINED, or loops.COL_MISSING if in neither block, so that the loops
    fail and the assembly falls back to MatSetValuesLocal).  Kept in the matrix's PETSc
    dictionary, so it lives as long as the matrix and every petsc4py wrapper of it (e.g.
    the one a TS callback receives) finds it.
    """

    KEY = "plexem.csr_maps"
    TYPES = ("seqaij", "mpiaij")

    def __init__(self, mat):
        self.state = nonzero_state(mat)
        self.ad, self.ao, garray = aij_blocks(mat)
        self.garray = np.array(garray)
        lg = np.asarray(mat.getLGMap()[0].getIndices(), dtype=np.int64)
        rstart, rend = mat.getOwnershipRange()
        cstart, cend = mat.getOwnershipRangeColumn()
        it = PETSc.IntType
        owned = (lg >= rstart) & (lg < rend)
        rowl = np.where(owned, lg - rstart, loops.ROW_GHOST)
        self.rowl = np.ascontiguousarray(np.where(lg < 0, loops.ROW_CONSTRAINED, rowl),
                                         dtype=it)
        incol = (lg >= cstart) & (lg < cend)
        self.cold = np.ascontiguousarray(np.where(incol, lg - cstart, -1), dtype=it)
        pos = np.searchsorted(self.garray, lg)
        hit = pos < len(self.garray)
        hit[hit] = self.garray[pos[hit]] == lg[hit]
        colo = np.where(hit, pos, loops.COL_MISSING)
        colo[incol] = -1
        colo[lg < 0] = loops.COL_CONSTRAINED
        self.colo = np.ascontiguousarray(colo, dtype=it)
        self.empty = (np.zeros(0, dtype=it), np.zeros(0, dtype=it), np.zeros(0))
        # Form -> its cells' insertion map into this pattern (or None): _insertion_map_of.
        self.element_maps = weakref.WeakKeyDictionary()

    @classmethod
    def record(cls, mat):
        """Store the maps of an assembled seqaij/mpiaij ``mat`` (other types: nothing)."""
        if mat.getType() in cls.TYPES:
            mat.getDict()[cls.KEY] = cls(mat)

    @classmethod
    def of(cls, mat):
        """The maps of ``mat`` if it can be assembled into directly, else None: its type is
        seqaij/mpiaij, it was assembled before through MatSetValuesLocal or made by
        FunctionSpace.create_matrix (which puts every element coupling in the pattern), and
        (mpiaij) its off-diagonal block is still the one the maps were made for."""
        if mat.getType() not in cls.TYPES or not mat.assembled:
            return None
        maps = mat.getDict().get(cls.KEY)
        if maps is None:
            if not mat.getDict().get(ELEMENT_PATTERN_KEY):
                return None
            maps = cls(mat)
            mat.getDict()[cls.KEY] = maps
            return maps
        if maps.state != nonzero_state(mat):
            # The pattern changed since (e.g. other entries were added): maps again.
            maps = cls(mat)
            mat.getDict()[cls.KEY] = maps
            return maps
        ad, ao, garray = aij_blocks(mat)
        if ad != maps.ad or ao != maps.ao or not np.array_equal(garray, maps.garray):
            maps = cls(mat)
            mat.getDict()[cls.KEY] = maps
        return maps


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
        fn = specialise(pointwise, {"functional_kernel": kernel}, ["functional_cells"])[0]
        local = fn(*form._cell_args(uarr))
    else:
        fn = specialise(pointwise, {"boundary_functional_kernel": kernel},
                        ["functional_faces"])[0]
        form.boundary = [(label, None, None)]
        form._face_constants = [form.constants]
        local = fn(*form._face_args(0, uarr))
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


# The CSR maps' public name (scaling/bench_assembly.py checks that the fast path is taken).
CSRMaps = _CSRMaps
