"""Function spaces: a PetscSection on a clone of the mesh's DMPlex for any combination of
Q1 (vertex dofs) and P0 (cell dofs) fields, and the cell-to-dof array built once.

Layout of ``cell_dofs[c]`` (local Vec indices of cell c), field-major:
    for each field f: Q1 -> 8 nodes (VTK order) x ncomp; P0 -> ncomp.
so a cell's dof vector reads [u_f0(node 0, comp 0..), u_f0(node 1, ...), ..., u_f1...].
Dirichlet conditions are section constraints (as in PETSc's DMPlex examples): constrained
dofs are left out of global Vecs and Mats (MatSetValuesLocal drops them, their l2g index
is negative) and their values live only in local Vecs (``insert_dirichlet``).
"""

import numpy as np

from plexem.fem.reference import Quadrature
from plexem.mesh import _bulk
from plexem.mesh.core import set_local_section, stratum
from plexem.petsc import init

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
        """A matrix preallocated from the DM's adjacency, with its local-to-global map."""
        mat = self.dm.createMatrix()
        mat.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        return mat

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
