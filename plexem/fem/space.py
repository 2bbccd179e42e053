"""Function spaces: a PetscSection on a clone of the mesh's DMPlex for any combination of
Q1 (vertex dofs) and P0 (cell dofs) fields, and the cell-to-dof array built once.

Layout of ``cell_dofs[c]`` (local Vec indices of cell c), field-major:
    for each field f: Q1 -> 8 nodes (VTK order) x ncomp; P0 -> ncomp.
so a cell's dof vector reads [u_f0(node 0, comp 0..), u_f0(node 1, ...), ..., u_f1...].
Dirichlet conditions are section constraints (as in PETSc's DMPlex examples): constrained
dofs are left out of global Vecs and Mats (MatSetValuesLocal drops them, their l2g index
is negative) and their values live only in local Vecs (``insert_dirichlet``).
"""

import numba
import numpy as np
from mpi4py import MPI

from plexem.fem.reference import Quadrature
from plexem.mesh import _bulk
from plexem.mesh.core import set_local_section, stratum
from plexem.petsc import dm_mat_type, init

PETSc = init()

FAMILIES = ("Q1", "P0")


class Field:
    """One field of a space: ``name``, ``family`` ('Q1' or 'P0'), ``ncomp``."""

    def __init__(self, name, family="Q1", ncomp=1):
        if family not in FAMILIES:
            raise ValueError(f"field '{name}': unknown family '{family}' (known: Q1, P0)")
        if ncomp < 1:
            raise ValueError(f"field '{name}': ncomp must be positive, got {ncomp}")
        self.name, self.family, self.ncomp = name, family, int(ncomp)

    @property
    def nodes(self):
        return 8 if self.family == "Q1" else 1

    def __repr__(self):
        return f"Field({self.name!r}, {self.family!r}, {self.ncomp})"


class DirichletBC:
    """u_field[components] = value on the closure of the faces of a boundary label.

    ``value`` is a function of the coordinates (n x 3 array) returning (n x ncomp_bc), or a
    constant.
    """

    def __init__(self, field, label, components=None, value=0.0):
        self.field, self.label, self.components, self.value = field, label, components, value


class FunctionSpace:
    """Fields on one mesh, their PetscSection, DM, and cell-to-dof map."""

    def __init__(self, mesh, fields, bcs=(), quadrature_order=2, name=None):
        self.mesh = mesh
        self.fields = [f if isinstance(f, Field) else Field(*f) for f in fields]
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ValueError(f"field names must be unique, got {names}")
        self.name = name or "+".join(names)
        self.bcs = list(bcs)
        self.quadrature = Quadrature(quadrature_order)
        self.dm = mesh.dm.clone()
        self._build_section()
        self._build_cell_dofs()
        self._build_bc_dofs()
        self.ncomp = sum(f.ncomp for f in self.fields)
        # Per component: its field's family (0 = Q1, 1 = P0) and offset in the cell vector.
        fam, off = [], []
        base = 0
        for f in self.fields:
            for k in range(f.ncomp):
                fam.append(FAMILIES.index(f.family))
                off.append(base + k)
            base += f.nodes * f.ncomp
        self.comp_family = np.array(fam, dtype=np.int32)
        self.comp_offset = np.array(off, dtype=np.int32)
        # Stride between nodes of one component in the cell vector (ncomp of its field).
        self.comp_stride = np.array([f.ncomp for f in self.fields for _ in range(f.ncomp)],
                                    dtype=np.int32)

    # -- construction ---------------------------------------------------------------------
    def field_index(self, name):
        for i, f in enumerate(self.fields):
            if f.name == name:
                return i
        raise ValueError(f"space {self.name}: no field '{name}' "
                         f"(fields: {', '.join(f.name for f in self.fields)})")

    def _bc_vertices(self, bc):
        """Local vertex points (sorted) in the closure of the faces of ``bc.label``."""
        mesh = self.mesh
        mesh.require_label(bc.label, "boundary label")
        return _bulk.closure_vertex_set(mesh.dm, stratum(mesh.dm, bc.label))

    def _constrained(self):
        """{field index: (nverts x ncomp) bool array of the constrained components at each
        local vertex} from the Dirichlet conditions (fields without conditions absent)."""
        mesh = self.mesh
        out = {}
        self._bc_vertex_lists = []
        for bc in self.bcs:
            fi = self.field_index(bc.field)
            f = self.fields[fi]
            if f.family != "Q1":
                raise ValueError(f"Dirichlet condition on P0 field '{f.name}' is not supported")
            comps = list(range(f.ncomp)) if bc.components is None else list(bc.components)
            if any(not 0 <= c < f.ncomp for c in comps):
                raise ValueError(f"Dirichlet condition on '{f.name}': components {comps} "
                                 f"outside 0..{f.ncomp - 1}")
            verts = self._bc_vertices(bc)
            self._bc_vertex_lists.append((fi, comps, verts))
            mask = out.setdefault(fi, np.zeros((mesh.num_vertices, f.ncomp), dtype=bool))
            mask[np.ix_(verts - mesh.vstart, comps)] = True
        return out

    def _build_section(self):
        mesh = self.mesh
        dm = self.dm
        sec = PETSc.Section().create(comm=dm.comm)
        sec.setNumFields(len(self.fields))
        for i, f in enumerate(self.fields):
            sec.setFieldName(i, f.name)
            sec.setFieldComponents(i, f.ncomp)
        sec.setChart(*dm.getChart())
        for i, f in enumerate(self.fields):
            start, end = ((mesh.vstart, mesh.vend) if f.family == "Q1"
                          else (mesh.cstart, mesh.cend))
            _bulk.set_dofs(sec, start, end, f.ncomp, add=True)
            _bulk.set_dofs(sec, start, end, f.ncomp, field=i)
        masks = self._constrained()
        verts = np.arange(mesh.vstart, mesh.vend)
        # Per constrained vertex: as many constrained dofs as components, in total and per
        # field (Section.addConstraintDof / setFieldConstraintDof).
        for fi, mask in masks.items():
            ndof = mask.sum(axis=1)
            _bulk.add_constraint_dofs(sec, verts, ndof)
            _bulk.add_constraint_dofs(sec, verts, ndof, field=fi)
        sec.setUp()
        # Constraint indices: the field's components, and their sorted positions among the
        # point's dofs (field offset - point offset + component).
        rows, dofs = [], []
        base = _bulk.range_offsets(sec, mesh.vstart, mesh.vend) if masks else None
        for fi, mask in masks.items():
            v, c = np.nonzero(mask)  # by vertex, components ascending
            offsets = np.concatenate([[0], np.cumsum(mask.sum(axis=1))])
            _bulk.set_constraint_indices(sec, verts, offsets, c, field=fi)
            foff = _bulk.range_offsets(sec, mesh.vstart, mesh.vend, field=fi)
            rows.append(v)
            dofs.append(foff[v] - base[v] + c)
        if masks:
            rows, dofs = np.concatenate(rows), np.concatenate(dofs)
            order = np.lexsort((dofs, rows))
            counts = np.bincount(rows, minlength=mesh.num_vertices)
            offsets = np.concatenate([[0], np.cumsum(counts)])
            _bulk.set_constraint_indices(sec, verts, offsets, dofs[order])
        set_local_section(dm, sec)
        self.section = sec
        self.global_section = dm.getGlobalSection()

    def _build_cell_dofs(self):
        mesh = self.mesh
        sec = self.section
        cols = []
        for i, f in enumerate(self.fields):
            if f.family == "Q1":
                voff = _bulk.range_offsets(sec, mesh.vstart, mesh.vend, field=i).astype(np.int64)
                node = voff[mesh.cell_vertices]  # ncells x 8
                cols.append((node[:, :, None] + np.arange(f.ncomp)[None, None, :])
                            .reshape(mesh.num_cells, 8 * f.ncomp))
            else:
                coff = _bulk.range_offsets(sec, mesh.cstart, mesh.cend, field=i).astype(np.int64)
                cols.append(coff[:, None] + np.arange(f.ncomp)[None, :])
        self.cell_dofs = np.ascontiguousarray(np.hstack(cols), dtype=PETSc.IntType)
        self.dofs_per_cell = self.cell_dofs.shape[1]

    def _build_bc_dofs(self):
        """Local indices of constrained dofs with the coordinates and component of each.

        A dof on several labels appears once per condition; conditions are applied in
        order, so the last one listed wins where they overlap.
        """
        idx, xyz, comp, which = [], [], [], []
        mesh = self.mesh
        for k, (fi, comps, verts) in enumerate(self._bc_vertex_lists):
            comps = np.asarray(comps, dtype=np.int64)
            off = _bulk.section_offsets(self.section, verts, field=fi).astype(np.int64)
            # Vertex by vertex, each vertex's components in the condition's order.
            idx.append((off[:, None] + comps[None, :]).ravel())
            xyz.append(np.repeat(mesh.coordinates[verts - mesh.vstart], len(comps), axis=0))
            comp.append(np.tile(comps, len(verts)))
            which.append(np.full(len(verts) * len(comps), k, dtype=np.int64))
        self.bc_dofs = np.concatenate(idx) if idx else np.zeros(0, dtype=np.int64)
        self.bc_coords = np.concatenate(xyz) if xyz else np.zeros((0, 3))
        self.bc_comp = np.concatenate(comp) if comp else np.zeros(0, dtype=np.int64)
        self.bc_which = np.concatenate(which) if which else np.zeros(0, dtype=np.int64)
        self.bc_values = np.zeros(len(self.bc_dofs))
        self.update_dirichlet()

    def update_dirichlet(self):
        """Re-evaluate every condition's value at its dofs (e.g. for time-dependent data)."""
        for k, bc in enumerate(self.bcs):
            sel = self.bc_which == k
            if not sel.any():
                continue
            if callable(bc.value):
                vals = np.asarray(bc.value(self.bc_coords[sel]), dtype=float)
                if vals.ndim == 1:
                    vals = vals[:, None]
                comp = self.bc_comp[sel]
                ncol = vals.shape[1]
                self.bc_values[sel] = vals[np.arange(sel.sum()), np.minimum(comp, ncol - 1)] \
                    if ncol > 1 else vals[:, 0]
            else:
                self.bc_values[sel] = float(bc.value)

    # -- vectors and matrices -------------------------------------------------------------
    def create_global_vec(self):
        v = self.dm.createGlobalVec()
        v.setName(self.name)
        return v

    def create_local_vec(self):
        return self.dm.createLocalVec()

    def create_matrix(self):
        """A matrix with the nonzero pattern of the element couplings, every entry present
        (zero), and the DM's local-to-global map (constrained dofs map to negative indices).

        As DMCreateMatrix: the DM's matrix type (DMSetMatType, default aij), then
        MatSetFromOptions (so ``-mat_type`` applies), the DM's block size, MatSetDM.  For
        seqaij/mpiaij the pattern is built from ``cell_dofs`` (``aij_pattern``) and set
        with MatXAIJSetPreallocationCSR; other types go through DMCreateMatrix.
        """
        dm = self.dm
        lgmap = dm.getLGMap()
        probe = dm.getGlobalVec()
        nown = probe.getLocalSize()
        dm.restoreGlobalVec(probe)
        mat = PETSc.Mat().create(comm=dm.comm)
        lg = np.asarray(lgmap.getIndices())
        bs = self._block_size(lg)
        if lgmap.getBlockSize() not in (1, bs):  # the DM's is blocked by a common divisor
            lgmap = PETSc.LGMap().create(lg, bsize=1, comm=dm.comm)
        mat.setSizes(((nown, PETSc.DECIDE), (nown, PETSc.DECIDE)), bsize=bs)
        mat.setType(dm_mat_type(dm))
        mat.setFromOptions()
        if mat.getType() not in ("seqaij", "mpiaij"):
            mat.destroy()
            mat = dm.createMatrix()
        else:
            comm = dm.comm.tompi4py()
            ranges = np.concatenate([[0], np.cumsum(comm.allgather(nown))])
            ia, ja = aij_pattern(self.cell_dofs, lg, ranges, comm)
            mat.setPreallocationCSR((ia.astype(PETSc.IntType), ja))
            # MatXAIJSetPreallocationCSR forbids new locations; DMCreateMatrix does not.
            mat.setOption(PETSc.Mat.Option.NEW_NONZERO_LOCATION_ERR, False)
            mat.setLGMap(lgmap, lgmap)
            mat.setDM(dm)
        mat.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        return mat

    def _block_size(self, lg):
        """The block size DMCreateMatrix (DMPlex) gives: the number of dofs of every point
        with dofs, counting a partly constrained point as 1, if all agree on every rank;
        else 1.  ``lg``: the local-to-global map (negative for constrained dofs)."""
        mesh = self.mesh
        sizes = []
        nv = sum(f.ncomp for f in self.fields if f.family == "Q1")
        if nv and mesh.num_vertices:
            ncon = np.zeros(mesh.num_vertices, dtype=np.int64)
            for i, f in enumerate(self.fields):
                if f.family == "Q1":
                    off = self.field_offsets(i)
                    ncon += (lg[off[:, None] + np.arange(f.ncomp)[None, :]] < 0).sum(axis=1)
            sizes.append(np.where((ncon > 0) & (ncon < nv), 1, nv))
        nc = sum(f.ncomp for f in self.fields if f.family == "P0")
        if nc and mesh.num_cells:
            sizes.append(np.full(1, nc))
        sizes = np.unique(np.concatenate(sizes)) if sizes else np.zeros(0, dtype=np.int64)
        bs = -1 if len(sizes) == 0 else int(sizes[0]) if len(sizes) == 1 else 1
        comm = self.mesh.comm
        lo = comm.allreduce(bs if bs > 0 else np.iinfo(np.int32).max, op=MPI.MIN)
        hi = comm.allreduce(bs, op=MPI.MAX)
        return max(1, lo if lo == hi else 1)

    def global_to_local(self, gvec, lvec=None):
        """Scatter a global Vec to a local (ghosted) one and insert the Dirichlet values."""
        if lvec is None:
            lvec = self.create_local_vec()
        self.dm.globalToLocal(gvec, lvec, addv=PETSc.InsertMode.INSERT_VALUES)
        self.insert_dirichlet(lvec)
        return lvec

    def insert_dirichlet(self, lvec):
        if self.bc_dofs.size:
            arr = lvec.getArray()
            arr[self.bc_dofs] = self.bc_values

    def local_to_global(self, lvec, gvec, add=True):
        mode = PETSc.InsertMode.ADD_VALUES if add else PETSc.InsertMode.INSERT_VALUES
        if add:
            gvec.zeroEntries()
        self.dm.localToGlobal(lvec, gvec, addv=mode)
        return gvec

    # -- helpers for fields ----------------------------------------------------------------
    def interpolate(self, funcs, gvec=None):
        """A global Vec whose Q1 dofs are func(vertex coords) and P0 dofs func(centroid).

        ``funcs`` maps field names to callables of an (n x 3) array returning (n x ncomp).
        """
        gvec = gvec or self.create_global_vec()
        lvec = self.create_local_vec()
        arr = lvec.getArray()
        mesh = self.mesh
        centroids = mesh.coordinates[mesh.cell_vertices].mean(axis=1)
        for i, f in enumerate(self.fields):
            if f.name not in funcs:
                continue
            pts = mesh.coordinates if f.family == "Q1" else centroids
            vals = np.asarray(funcs[f.name](pts), dtype=float).reshape(len(pts), f.ncomp)
            off = self.field_offsets(i)
            arr[off[:, None] + np.arange(f.ncomp)[None, :]] = vals
        self.insert_dirichlet(lvec)
        self.dm.localToGlobal(lvec, gvec, addv=PETSc.InsertMode.INSERT_VALUES)
        return gvec

    def field_offsets(self, i):
        """Local Vec offset of field i's first component at each vertex (Q1) or cell (P0)."""
        f = self.fields[i]
        mesh = self.mesh
        start, end = (mesh.vstart, mesh.vend) if f.family == "Q1" else (mesh.cstart, mesh.cend)
        return _bulk.range_offsets(self.section, start, end, field=i).astype(np.int64)

    def field_array(self, lvec, name):
        """Values of field ``name`` from a local Vec: (nverts or ncells) x ncomp."""
        i = self.field_index(name)
        f = self.fields[i]
        off = self.field_offsets(i)
        return lvec.getArray(readonly=True)[off[:, None] + np.arange(f.ncomp)[None, :]]


# -- the nonzero pattern of a matrix -----------------------------------------------------------
@numba.njit(cache=True)
def _dof_cells(cell_dofs, ndofs):
    """The cells of each local dof, as CSR (offsets, cells)."""
    count = np.zeros(ndofs + 1, dtype=np.int64)
    for c in range(cell_dofs.shape[0]):
        for i in range(cell_dofs.shape[1]):
            count[cell_dofs[c, i] + 1] += 1
    for d in range(ndofs):
        count[d + 1] += count[d]
    pos = count[:-1].copy()
    cells = np.empty(count[ndofs], dtype=np.int64)
    for c in range(cell_dofs.shape[0]):
        for i in range(cell_dofs.shape[1]):
            d = cell_dofs[c, i]
            cells[pos[d]] = c
            pos[d] += 1
    return count, cells


@numba.njit(cache=True)
def _row_patterns(cell_dofs, lg, rows, dcoff, dcells, offsets, out):
    """The global columns coupled to each local dof of ``rows``: the unconstrained global
    indices of the dofs of its cells.  With an empty ``out``, returns their counts as
    offsets (n + 1); otherwise writes each row's columns, sorted, at ``offsets``."""
    n = rows.shape[0]
    fill = out.shape[0] > 0
    counts = np.zeros(n + 1, dtype=np.int64)
    mark = np.full(lg.shape[0], -1, dtype=np.int64)
    for t in range(n):
        r = rows[t]
        m = 0
        start = offsets[t] if fill else 0
        for p in range(dcoff[r], dcoff[r + 1]):
            c = dcells[p]
            for i in range(cell_dofs.shape[1]):
                d = cell_dofs[c, i]
                if mark[d] == t or lg[d] < 0:
                    continue
                mark[d] = t
                if fill:
                    out[start + m] = lg[d]
                m += 1
        if fill:
            out[start:start + m].sort()
        counts[t + 1] = counts[t] + m
    return counts


def _patterns(cell_dofs, lg, rows, dcoff, dcells):
    """(ia, ja) of _row_patterns for ``rows``."""
    none = np.zeros(0, dtype=cell_dofs.dtype)
    ia = _row_patterns(cell_dofs, lg, rows, dcoff, dcells, np.zeros(0, dtype=np.int64), none)
    ja = np.empty(ia[-1], dtype=cell_dofs.dtype)
    if len(ja):
        _row_patterns(cell_dofs, lg, rows, dcoff, dcells, ia, ja)
    return ia, ja


@numba.njit(cache=True)
def _merge_rows(ia, ja, rows, cols):
    """The union of the pattern (ia, ja; each row sorted, unique) and the entries
    (rows, cols), sorted by row then column (duplicates allowed): a new (ia, ja)."""
    n = ia.shape[0] - 1
    out_ia = np.zeros(n + 1, dtype=np.int64)
    out_ja = np.empty(ja.shape[0] + cols.shape[0], dtype=ja.dtype)
    k = 0
    m = 0
    for r in range(n):
        p = ia[r]
        e = ia[r + 1]
        row_start = m
        while True:
            have_a = p < e
            have_b = k < rows.shape[0] and rows[k] == r
            if not (have_a or have_b):
                break
            if have_b and (not have_a or cols[k] <= ja[p]):
                v = cols[k]
                k += 1
            else:
                v = ja[p]
                p += 1
            if m == row_start or out_ja[m - 1] != v:
                out_ja[m] = v
                m += 1
        out_ia[r + 1] = m
    return out_ia, out_ja[:m].copy()


def aij_pattern(cell_dofs, lg, ranges, comm):
    """(ia, ja) of the rows this rank owns: for each owned global row (in order), the sorted
    global columns of every unconstrained dof sharing a cell with it.  ``lg`` is the local
    to global map (negative for constrained dofs), ``ranges`` the row ownership ranges.

    Each rank finds the couplings of its cells; those of rows owned by another rank are
    sent there (the owner may not have every cell around its rows).  Collective.
    """
    lg = np.ascontiguousarray(lg, dtype=cell_dofs.dtype)
    ranges = np.asarray(ranges, dtype=np.int64)
    rank = comm.rank
    rstart, rend = ranges[rank], ranges[rank + 1]
    dcoff, dcells = _dof_cells(cell_dofs, lg.shape[0])
    owned = np.flatnonzero((lg >= rstart) & (lg < rend))
    owned = owned[np.argsort(lg[owned], kind="stable")]
    if len(owned) != rend - rstart:
        raise RuntimeError(f"{len(owned)} owned dofs in the local-to-global map, expected "
                           f"{rend - rstart}")
    ia, ja = _patterns(cell_dofs, lg, owned, dcoff, dcells)
    if comm.size == 1:
        return ia, ja
    # Rows of ghost dofs: (row, column) pairs to their owners.
    ghost = np.flatnonzero((lg >= 0) & ((lg < rstart) | (lg >= rend)))
    gia, gja = _patterns(cell_dofs, lg, ghost, dcoff, dcells)
    grow = np.repeat(lg[ghost].astype(np.int64), np.diff(gia))
    dest = np.searchsorted(ranges, grow, side="right") - 1
    order = np.argsort(dest, kind="stable")
    send = np.empty((len(grow), 2), dtype=np.int64)
    send[:, 0] = grow[order]
    send[:, 1] = gja[order]
    scount = np.bincount(dest, minlength=comm.size) * 2
    rcount = np.array(comm.alltoall(scount.tolist()), dtype=np.int64)
    recv = np.empty(rcount.sum(), dtype=np.int64)
    comm.Alltoallv([send.reshape(-1), scount, MPI.INT64_T],
                   [recv, rcount, MPI.INT64_T])
    recv = recv.reshape(-1, 2)
    keep = np.lexsort((recv[:, 1], recv[:, 0]))
    recv = recv[keep]
    return _merge_rows(ia, ja, (recv[:, 0] - rstart).astype(np.int64),
                       recv[:, 1].astype(cell_dofs.dtype))
