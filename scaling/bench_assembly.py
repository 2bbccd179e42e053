"""Jacobian assembly throughput of plexem on a box of n^3 hexahedra.

    python scaling/bench_assembly.py -n 64 -output_dir DIR        (also under mpirun -n 2)

For (a) the scalar Q1 Laplacian and (b) the 3-component Q1 vector Laplacian on the unit cube
this measures re-assembly into an existing, already assembled matrix through
``Form.assemble_jacobian`` (MatZeroEntries, the compiled loop inserting each element matrix,
MatAssemblyBegin/End), one MatMult with that matrix, peak resident memory and setup cost,
and writes ``DIR/bench.json`` (rank 0).  Times are the median over repeats of the slowest
rank's time; ``*_cpu_s`` is the same with process CPU time, which is what to read when other
jobs share the cores (``others_cpu_share`` and the load average are recorded).

``insertion`` compares insertion strategies, all producing the same matrix (``max_rel_diff``
of A x against the production matrix).  plexem's own loops are used where they exist; the
batched strategies need element matrices in an array, computed by the loops of the template
scaling/assembly_alternatives.py (specialised by plexem.fem.codegen with the same kernel,
so they evaluate the points as plexem's loops do):

- ``production``: ``Form.assemble_jacobian`` as above (``path``: "csr" when plexem adds the
  owned rows straight into the AIJ values, "matsetvalueslocal" otherwise);
- ``compute_only``: plexem's direct-CSR loop with every row marked constrained: the element
  computation of the production path without insertion;
- ``compute_only_local``: plexem's MatSetValuesLocal loop into a matrix whose local-to-global
  map drops every row: its element computation, expansion and calls, without insertion;
- ``fused_matsetvalueslocal``: plexem's compiled loop calling MatSetValuesLocal per cell;
- ``fused_ignore_zero_entries``: the same with MAT_IGNORE_ZERO_ENTRIES set, so PETSc skips
  the (exactly zero) entries of the blocks the kernel leaves at zero;
- ``template_compute_only``: the benchmark's element loop without insertion;
- ``batched_rcv``: element matrices of a chunk of cells into an array, then petsc4py's
  ``Mat.setValuesLocalRCV`` per chunk;
- ``batched_numba``: the same chunks inserted by a compiled MatSetValuesLocal loop (separates
  the cost of the PETSc call from that of batching);
- ``coo``: all element matrices, then MatSetValuesCOO (PETSc's precomputed-scatter assembly,
  AIJ; bound through ctypes, petsc4py 3.18 has no binding);
- ``fused_blocked_baij`` (vector only): the benchmark's element loop with
  MatSetValuesBlockedLocal of 3x3 node blocks into a BAIJ matrix from the DM;
- ``specialised_compute``: a hand-written Laplacian element loop (no kernel, no insertion),
  a lower bound for the compute part;
- ``dmcreatematrix`` (option ``dmmatrix``): the time of DMCreateMatrix for the space beside
  ``FunctionSpace.create_matrix``'s, and whether their patterns and maps are equal.

Options (plexem.options): -n (cells per direction, 64), -output_dir (output/bench_assembly),
-bench_repeats (assemblies timed, 7), -bench_matmults (MatMults timed, 50), -bench_chunk
(cells per batch, 8192), -bench_cases (scalar,vector), -bench_alternatives
(compute,zeros,rcv,numba,coo,baij,specialised,dmmatrix; "none" or 0: the production numbers
only).
"""

import ctypes
import json
import os
import resource
import statistics
import sys
import time

import numpy as np

import plexem  # sets numba's cache directory before numba is imported
from plexem.petsc import init

PETSc = init(sys.argv)
SOURCE_DIGEST = plexem.source_digest()  # the plexem sources this run imported

import assembly_alternatives  # noqa: E402
import numba  # noqa: E402
from machine import CPUWindow  # noqa: E402
from mpi4py import MPI  # noqa: E402

from plexem import options  # noqa: E402
from plexem.fem import loops  # noqa: E402
from plexem.fem.assembly import Form, geometry_of  # noqa: E402
from plexem.fem.codegen import specialise  # noqa: E402
from plexem.fem.space import Field, FunctionSpace  # noqa: E402
from plexem.fem.standard import laplace_jacobian  # noqa: E402
from plexem.mesh.build import create_box  # noqa: E402
from plexem.petsc import libpetsc_path  # noqa: E402

try:  # plexem's direct-CSR re-assembly (to report which path Form.assemble_jacobian took)
    from plexem.fem.assembly import CSRMaps as _CSRMaps  # noqa: E402
except ImportError:
    _CSRMaps = None

# FEniCS (legacy) on a 64^3 hex box, one core, re-assembly into an existing matrix: the
# reference figures of the benchmark.
FENICS = {"scalar": {"cells_per_s": 1.6e5, "matmults_per_assembly": 270},
          "vector": {"cells_per_s": 6.1e4, "matmults_per_assembly": 45}}
REQUIRED_FACTOR = 2.0
CASES = {"scalar": 1, "vector": 3}
ALTERNATIVES = ("compute", "zeros", "rcv", "numba", "coo", "baij", "specialised", "dmmatrix")


@numba.njit(cache=True)
def specialised_laplace(cells, dphi, invj, wdet, ncomp):
    """Hand-written (vector) Laplacian element matrices, not inserted: the 8x8 stiffness
    sum_q w grad phi_a . grad phi_b, copied into the ncomp diagonal blocks.  A lower bound for
    what a generic loop can cost; returns a checksum."""
    nq = dphi.shape[0]
    kb = np.empty((8, 8))
    gphi = np.empty((8, 3))
    nd = 8 * ncomp
    ke = np.zeros((nd, nd))
    total = 0.0
    for ci in range(cells.shape[0]):
        c = cells[ci]
        kb[:, :] = 0.0
        for q in range(nq):
            jinv = invj[c, q]
            w = wdet[c, q]
            for b in range(8):
                for d in range(3):
                    gphi[b, d] = (dphi[q, b, 0] * jinv[0, d] + dphi[q, b, 1] * jinv[1, d]
                                  + dphi[q, b, 2] * jinv[2, d])
            for a in range(8):
                for b in range(8):
                    kb[a, b] += w * (gphi[a, 0] * gphi[b, 0] + gphi[a, 1] * gphi[b, 1]
                                     + gphi[a, 2] * gphi[b, 2])
        for a in range(8):
            for b in range(8):
                for k in range(ncomp):
                    ke[a * ncomp + k, b * ncomp + k] = kb[a, b]
        total += ke[ci % nd, (7 * ci) % nd]
    return total


# -- measuring -------------------------------------------------------------------------------
def now():
    """(wall, CPU) time stamps: CPU time is what to read when other jobs share the cores."""
    return np.array([time.perf_counter(), time.process_time()])


def split(entry, key, pair):
    """entry[key] = wall part, entry[key with _cpu] = CPU part of a (wall, cpu) pair."""
    entry[key] = float(pair[0])
    entry[key.replace("_s", "_cpu_s")] = float(pair[1])
    return entry


class Clock:
    """Wall and CPU time of collective steps: the slowest rank's, medians over repeats."""

    def __init__(self, comm):
        self.comm = comm

    def run(self, fn, *args):
        """(result, wall, cpu) of fn(*args) started together on all ranks (max over ranks)."""
        self.comm.Barrier()
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn(*args)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        return out, self.comm.allreduce(wall, MPI.MAX), self.comm.allreduce(cpu, MPI.MAX)

    def repeat(self, fn, repeats):
        """{'s': median wall, 'cpu_s': median CPU, 'samples_s': walls} of ``repeats`` calls."""
        walls, cpus = [], []
        for _ in range(repeats):
            _, w, c = self.run(fn)
            walls.append(w)
            cpus.append(c)
        return {"s": statistics.median(walls), "cpu_s": statistics.median(cpus),
                "min_s": min(walls), "min_cpu_s": min(cpus), "samples_s": walls,
                "samples_cpu_s": cpus}

    def parts(self, fn, repeats, warmup=1):
        """Medians of the per-part times fn() returns as a dict (each the max over ranks),
        after ``warmup`` untimed calls."""
        for _ in range(warmup):
            fn()
        samples = {}
        for _ in range(repeats):
            self.comm.Barrier()
            for key, val in fn().items():
                samples.setdefault(key, []).append(self.comm.allreduce(val, MPI.MAX))
        out = {key: statistics.median(vals) for key, vals in samples.items()}
        for key in ("assembly_s", "assembly_cpu_s"):
            if key in samples:
                out[key.replace("_s", "_min_s")] = min(samples[key])
        return out


def peak_rss_mb(comm):
    """(max over ranks, per-rank list) of the peak resident set size in MB (ru_maxrss)."""
    mine = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux
    per_rank = comm.allgather(round(mine, 1))
    return max(per_rank), per_rank


def matmult_time(clock, mat, count):
    """Medians over ``count`` MatMults (after 3 warm-up ones) of the slowest rank's wall and
    CPU time."""
    x = mat.createVecRight()
    x.setRandom()
    y = mat.createVecLeft()
    for _ in range(3):
        mat.mult(x, y)
    local = np.empty((count, 2))
    comm = clock.comm
    for k in range(count):
        comm.Barrier()
        t0 = now()
        mat.mult(x, y)
        local[k] = now() - t0
    worst = np.empty_like(local)
    comm.Allreduce(local, worst, op=MPI.MAX)
    x.destroy()
    y.destroy()
    wall, cpu = np.median(worst, axis=0)
    return float(wall), float(cpu)


class Probe:
    """A fixed random vector and A x for the production matrix, to check that another
    assembly gives the same operator (relative 2-norm difference of A x)."""

    def __init__(self, mat):
        self.x = mat.createVecRight()
        self.x.setRandom()
        self.ref = mat.createVecLeft()
        mat.mult(self.x, self.ref)

    def difference(self, mat):
        y = self.ref.duplicate()
        mat.mult(self.x, y)
        y.axpy(-1.0, self.ref)
        out = y.norm() / self.ref.norm()
        y.destroy()
        return float(out)


class CooBinding:
    """MatSetPreallocationCOOLocal and MatSetValuesCOO through ctypes (PETSc 3.18)."""

    def __init__(self):
        lib = ctypes.CDLL(libpetsc_path())
        self.prealloc = lib.MatSetPreallocationCOOLocal
        self.prealloc.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p,
                                  ctypes.c_void_p]
        self.setvalues = lib.MatSetValuesCOO
        self.setvalues.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]

    def preallocate(self, mat, rows, cols):
        err = self.prealloc(mat.handle, rows.size, rows.ctypes.data, cols.ctypes.data)
        if err:
            raise RuntimeError(f"MatSetPreallocationCOOLocal failed with error {err}")

    def set_values(self, mat, values, mode):
        err = self.setvalues(mat.handle, values.ctypes.data, int(mode))
        if err:
            raise RuntimeError(f"MatSetValuesCOO failed with error {err}")


# -- one case --------------------------------------------------------------------------------
class Case:
    """A Q1 Laplacian with ``ncomp`` components: space, form, matrix, and its measurements."""

    def __init__(self, name, ncomp, mesh, clock):
        self.name, self.ncomp, self.mesh, self.clock = name, ncomp, mesh, clock
        self.comm = mesh.comm
        setup = {}
        self.setup_cpu = {}
        self.space, setup["space_s"], _ = clock.run(
            FunctionSpace, mesh, [Field("u", "Q1", ncomp)])
        self.form, setup["form_s"], _ = clock.run(Form, self.space, None, laplace_jacobian)
        self.mat, setup["matrix_s"], self.setup_cpu["matrix_s"] = clock.run(
            self.space.create_matrix)
        self.u = self.space.create_global_vec()
        self.u.zeroEntries()
        _, setup["first_assembly_s"], _ = clock.run(self.assemble)
        stats = self.form._jac.stats
        # False on some rank: the loop was compiled in this run (and first_assembly_s has it).
        self.numba_cache_hit = all(self.comm.allgather(bool(sum(stats.cache_hits.values()))))
        self.setup = setup
        self.uarr = self.form.local_solution(self.u)
        self.args = self.form._cell_args(self.uarr)

    def assemble(self):
        return self.form.assemble_jacobian(self.u, self.mat)

    def measure(self, mesh_s, repeats, matmults):
        """The production numbers of this case."""
        window = CPUWindow(self.comm)
        asm = self.clock.repeat(self.assemble, repeats)
        mm, mm_cpu = matmult_time(self.clock, self.mat, matmults)
        others = window.share()
        peak, per_rank = peak_rss_mb(self.comm)
        cells = self.mesh.num_global_cells
        info = self.mat.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)
        fenics = FENICS[self.name]
        path = "matsetvalueslocal"
        if _CSRMaps is not None and _CSRMaps.of(self.mat) is not None:
            path = "csr"  # plexem adds owned rows straight into the AIJ values
        target = REQUIRED_FACTOR * fenics["cells_per_s"]
        setup = {"mesh_s": mesh_s, **self.setup}
        return {
            "ranks": self.comm.size, "cells": cells, "dofs": self.u.getSize(),
            "components": self.ncomp, "nonzeros": int(info["nz_used"]),
            "matrix_type": self.mat.getType(), "assembly_path": path,
            "cells_per_s": cells / asm["s"], "assembly_s": asm["s"],
            "assembly_min_s": asm["min_s"], "assembly_min_cpu_s": asm["min_cpu_s"],
            "assembly_samples_s": asm["samples_s"], "assembly_samples_cpu_s": asm["samples_cpu_s"],
            "cells_per_s_cpu": cells / asm["cpu_s"], "assembly_cpu_s": asm["cpu_s"],
            "matmult_s": mm, "assemblies_per_matmult": asm["s"] / mm,
            "matmult_cpu_s": mm_cpu, "assemblies_per_matmult_cpu": asm["cpu_s"] / mm_cpu,
            "peak_rss_mb": peak, "peak_rss_mb_per_rank": per_rank,
            "setup_s": sum(setup.values()), "setup_breakdown_s": setup,
            "numba_cache_hit": self.numba_cache_hit, "others_cpu_share": others,
            "target_cells_per_s": target, "fenics_cells_per_s": fenics["cells_per_s"],
            "fenics_matmults_per_assembly": fenics["matmults_per_assembly"],
            "meets_target": cells / asm["s"] >= target,
            "meets_target_cpu": cells / asm["cpu_s"] >= target,
        }

    # -- alternatives ---------------------------------------------------------------------
    def alternatives(self, which, repeats, chunk, production):
        """Insertion strategies and the compute/insert split, as a dict for the JSON.

        Insert times are CPU seconds: a strategy's assembly time minus the compute time of
        the loop it uses (``compute_only`` for plexem's loops, ``template_compute_only`` for
        the benchmark's element-matrix loops).  ``projected_*`` adds an insert time to the
        compute time of plexem's production loop.
        """
        cells = self.mesh.num_global_cells
        compute_tpl, batch, insert, blocked = specialise(
            assembly_alternatives, {"jacobian_kernel": laplace_jacobian},
            ["jacobian_compute_only", "jacobian_batch", "insert_batch", "jacobian_cells_blocked"])
        window = CPUWindow(self.comm)
        probe = Probe(self.mat)
        out = {"production": {"path": production["assembly_path"], **{
            key: production[key] for key in (
                "assembly_s", "assembly_cpu_s", "assembly_min_s", "assembly_min_cpu_s",
                "cells_per_s", "cells_per_s_cpu")}}}

        def timed(fn, **extra):
            fn()
            t = self.clock.repeat(fn, repeats)
            entry = {"assembly_s": t["s"], "assembly_cpu_s": t["cpu_s"],
                     "assembly_min_s": t["min_s"], "assembly_min_cpu_s": t["min_cpu_s"],
                     "cells_per_s": cells / t["s"], "cells_per_s_cpu": cells / t["cpu_s"]}
            entry.update(extra)
            return entry

        def compute(fn):
            fn()
            t = self.clock.repeat(fn, repeats)
            return {key: t[key] for key in ("s", "cpu_s", "min_s", "min_cpu_s")}

        def project(entry, base, insert_cpu=None):
            if insert_cpu is None:
                insert_cpu = entry["assembly_cpu_s"] - base
            entry["insert_cpu_s"] = insert_cpu
            if out.get("compute_only"):
                total = out["compute_only"]["cpu_s"] + insert_cpu
                entry["projected_assembly_cpu_s"] = total
                entry["projected_cells_per_s_cpu"] = cells / total
            return entry

        base = None
        if "compute" in which:
            drop = self._dropping_matrix()
            out["compute_only_local"] = compute(lambda: self._local(drop))
            drop.destroy()
            base = out["compute_only_local"]["cpu_s"]
            csr = self._csr_compute_only()
            if csr is not None:
                out["compute_only"] = compute(csr)
            else:
                out["compute_only"] = dict(out["compute_only_local"], note="csr loop unavailable")
            project(out["production"], out["compute_only"]["cpu_s"])
        out["fused_matsetvalueslocal"] = timed(lambda: self._local(self.mat))
        out["fused_matsetvalueslocal"]["max_rel_diff"] = probe.difference(self.mat)
        if base is not None:
            project(out["fused_matsetvalueslocal"], base)
            out["fused_matsetvalueslocal"].pop("projected_assembly_cpu_s")
            out["fused_matsetvalueslocal"].pop("projected_cells_per_s_cpu")
        if "zeros" in which:
            opt = PETSc.Mat.Option.IGNORE_ZERO_ENTRIES
            self.mat.setOption(opt, True)
            entry = timed(lambda: self._local(self.mat))
            self.mat.setOption(opt, False)
            entry["max_rel_diff"] = probe.difference(self.mat)
            out["fused_ignore_zero_entries"] = entry if base is None else project(entry, base)
        tpl = None
        if {"rcv", "numba", "coo", "baij"} & set(which):
            out["template_compute_only"] = compute(lambda: compute_tpl(*self.args))
            tpl = out["template_compute_only"]["cpu_s"]
        for key, name in (("rcv", "batched_rcv"), ("numba", "batched_numba")):
            if key in which:
                res = self.clock.parts(lambda k=key: self._batched(batch, insert, chunk, k),
                                       repeats)
                res["chunk_cells"] = chunk
                res["max_rel_diff"] = probe.difference(self.mat)
                res["cells_per_s"] = cells / res["assembly_s"]
                res["cells_per_s_cpu"] = cells / res["assembly_cpu_s"]
                out[name] = project(res, None, res["insert_cpu_s"])
        out["peak_rss_mb_before_coo_baij"] = peak_rss_mb(self.comm)[0]
        if "coo" in which:
            res = self._coo(batch, repeats, probe)
            res["peak_rss_mb"] = peak_rss_mb(self.comm)[0]
            out["coo"] = project(res, None, res["insert_cpu_s"])
        if "baij" in which and self.ncomp > 1:
            res = self._baij(blocked, repeats, probe)
            res["peak_rss_mb"] = peak_rss_mb(self.comm)[0]
            out["fused_blocked_baij"] = res if "skipped" in res else project(res, tpl)
        if "specialised" in which:
            g = geometry_of(self.space)
            sargs = (self.form.cells, self.space.quadrature.dphi, g.invj, g.wdet, self.ncomp)
            out["specialised_compute"] = compute(lambda: specialised_laplace(*sargs))
        if "dmmatrix" in which:
            out["dmcreatematrix"] = self._dm_matrix()
        probe.x.destroy()
        probe.ref.destroy()
        out["others_cpu_share"] = window.share()
        return out

    def _dm_matrix(self):
        """DMCreateMatrix of the space (what create_matrix replaced for AIJ): its time, and
        whether its nonzero pattern and local-to-global map equal create_matrix's."""
        ref, wall, cpu = self.clock.run(self.space.dm.createMatrix)
        ai, aj, _ = self.mat.getValuesCSR()
        ri, rj, _ = ref.getValuesCSR()
        same = (np.array_equal(ai, ri) and np.array_equal(aj, rj) and np.array_equal(
            self.mat.getLGMap()[0].getIndices(), ref.getLGMap()[0].getIndices()))
        ref.destroy()
        return {"s": wall, "cpu_s": cpu, "create_matrix_s": self.setup["matrix_s"],
                "create_matrix_cpu_s": self.setup_cpu["matrix_s"],
                "same_pattern": bool(self.comm.allreduce(same, op=MPI.LAND))}

    def _local(self, mat):
        """One assembly through plexem's compiled loop calling MatSetValuesLocal per cell."""
        mat.zeroEntries()
        if self.form._jac(*self.args, mat.handle):
            raise RuntimeError("MatSetValuesLocal failed")
        mat.assemble()

    def _csr_compute_only(self):
        """A callable running plexem's direct-CSR loop with every row marked constrained, so
        it computes every element matrix and inserts nothing (None if plexem has no such
        loop, or its arguments changed)."""
        jac = getattr(self.form, "_jac_aij", None)
        if jac is None or not hasattr(loops, "INSERT_CSR"):
            return None
        it = PETSc.IntType
        nloc = self.space.create_local_vec().getSize()
        rowl = np.full(nloc, loops.ROW_CONSTRAINED, dtype=it)
        cold = np.full(nloc, -1, dtype=it)
        colo = np.full(nloc, loops.COL_CONSTRAINED, dtype=it)
        ia, a = np.zeros(0, dtype=it), np.zeros(0)
        ghost = np.empty(len(self.form.cells), dtype=np.int64)
        args = (*self.args, loops.INSERT_CSR, self.mat.handle, rowl, cold, colo, ia, ia, a,
                ia, ia, a, ghost, loops.NO_MAP)

        def run():
            if jac(*args) != 0:
                raise RuntimeError("the CSR loop inserted or found ghost rows")

        try:
            run()
        except Exception:  # plexem internals changed: measure without this loop
            return None
        return run

    def _dropping_matrix(self):
        """An empty AIJ matrix whose local-to-global map sends every local dof to -1, so
        MatSetValuesLocal drops every entry: assembling into it times plexem's element loop
        (and the calls) without any insertion."""
        nloc = self.space.create_local_vec().getSize()
        lgmap = PETSc.LGMap().create(-np.ones(nloc, dtype=PETSc.IntType),
                                     comm=self.mat.getComm())
        mat = PETSc.Mat().createAIJ(self.mat.getSizes(), nnz=1, comm=self.mat.getComm())
        mat.setLGMap(lgmap, lgmap)
        mat.setUp()
        mat.assemble()
        lgmap.destroy()
        return mat

    def _batched(self, batch, insert, chunk, how):
        """One assembly: chunks of element matrices, inserted by petsc4py's setValuesLocalRCV
        (how='rcv') or a compiled MatSetValuesLocal loop ('numba'); returns the part times."""
        mat, rows = self.mat, self.space.cell_dofs
        ncells, nd = rows.shape
        buf = np.empty((min(chunk, max(ncells, 1)), nd, nd))
        cells = self.form.cells
        args = self.args
        add = PETSc.InsertMode.ADD_VALUES
        t_compute = np.zeros(2)
        t0 = now()
        mat.zeroEntries()
        for s in range(0, ncells, chunk):
            e = min(s + chunk, ncells)
            t1 = now()
            batch(cells[s:e], *args[1:], buf)
            t_compute += now() - t1
            if how == "rcv":
                mat.setValuesLocalRCV(rows[s:e], rows[s:e], buf[:e - s], addv=add)
            elif insert(rows[s:e], buf[:e - s], mat.handle):
                raise RuntimeError("MatSetValuesLocal failed")
        mat.assemble()
        total = now() - t0
        out = split({}, "assembly_s", total)
        split(out, "compute_s", t_compute)
        return split(out, "insert_s", total - t_compute)

    def _coo(self, batch, repeats, probe):
        """MatSetValuesCOO into an AIJ matrix preallocated from the element-matrix pattern."""
        coo = CooBinding()
        rows = self.space.cell_dofs
        ncells, nd = rows.shape
        mat = PETSc.Mat().create(comm=self.mat.getComm())
        mat.setSizes(self.mat.getSizes(), bsize=self.mat.getBlockSize())
        mat.setType(PETSc.Mat.Type.AIJ)
        mat.setLGMap(*self.mat.getLGMap())

        def prealloc():
            ci = np.ascontiguousarray(np.repeat(rows, nd, axis=1))
            cj = np.ascontiguousarray(np.tile(rows, (1, nd)))
            coo.preallocate(mat, ci, cj)

        _, setup_s, _ = self.clock.run(prealloc)
        values = np.empty((ncells, nd, nd))
        insert_mode = PETSc.InsertMode.INSERT_VALUES

        def once():
            t0 = now()
            batch(self.form.cells, *self.args[1:], values)
            t1 = now()
            coo.set_values(mat, values, insert_mode)
            mat.assemble()
            t2 = now()
            out = split({}, "assembly_s", t2 - t0)
            split(out, "compute_s", t1 - t0)
            return split(out, "insert_s", t2 - t1)

        res = self.clock.parts(once, repeats)
        res["cells_per_s"] = self.mesh.num_global_cells / res["assembly_s"]
        res["cells_per_s_cpu"] = self.mesh.num_global_cells / res["assembly_cpu_s"]
        res["setup_s"] = setup_s
        res["value_array_mb"] = values.nbytes / 2**20
        res["max_rel_diff"] = probe.difference(mat)
        mat.destroy()
        return res

    def _baij(self, blocked, repeats, probe):
        """The production loop with blocked insertion into a BAIJ matrix from the DM."""
        space = self.space
        nc = self.ncomp
        node = space.cell_dofs[:, ::nc]
        expect = node[:, :, None] + np.arange(nc)[None, None, :]
        if np.any(node % nc) or not np.array_equal(
                expect.reshape(space.cell_dofs.shape), space.cell_dofs):
            return {"skipped": "cell dofs are not node-interleaved blocks"}
        node_dofs = np.ascontiguousarray(node // nc, dtype=space.cell_dofs.dtype)
        dm = space.dm
        old = dm.getMatType() if hasattr(dm, "getMatType") else None
        dm.setMatType(PETSc.Mat.Type.BAIJ)
        mat, setup_s, _ = self.clock.run(dm.createMatrix)
        dm.setMatType(old or PETSc.Mat.Type.AIJ)
        mat.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        args = self.args

        def once():
            mat.zeroEntries()
            if blocked(*args, node_dofs, mat.handle):
                raise RuntimeError("MatSetValuesBlockedLocal failed")
            mat.assemble()

        once()
        t = self.clock.repeat(once, repeats)
        mm, mm_cpu = matmult_time(self.clock, mat, 20)
        cells = self.mesh.num_global_cells
        res = {"assembly_s": t["s"], "assembly_cpu_s": t["cpu_s"],
               "assembly_min_s": t["min_s"], "assembly_min_cpu_s": t["min_cpu_s"],
               "cells_per_s": cells / t["s"], "cells_per_s_cpu": cells / t["cpu_s"],
               "matrix_s": setup_s, "matrix_type": mat.getType(),
               "matmult_s": mm, "matmult_cpu_s": mm_cpu,
               "max_rel_diff": probe.difference(mat)}
        mat.destroy()
        return res

    def destroy(self):
        self.mat.destroy()
        self.u.destroy()


# -- driver ----------------------------------------------------------------------------------
def read_options():
    """The benchmark's options (module docstring), checked."""
    cases = options.get_string("bench_cases", "scalar,vector").split(",")
    bad = [c for c in cases if c not in CASES]
    if bad:
        raise options.OptionError(f"-bench_cases: unknown case(s) {bad} (known: scalar, vector)")
    alts = options.get_string("bench_alternatives", ",".join(ALTERNATIVES))
    alts = [] if alts in ("none", "0") else alts.split(",")
    bad = [a for a in alts if a not in ALTERNATIVES]
    if bad:
        raise options.OptionError(f"-bench_alternatives: unknown {bad} "
                                  f"(known: {', '.join(ALTERNATIVES)}, or none / 0)")
    return {"n": options.get_int("n", 64, minimum=1),
            "output_dir": options.get_string("output_dir", "output/bench_assembly"),
            "repeats": options.get_int("bench_repeats", 7, minimum=1),
            "matmults": options.get_int("bench_matmults", 50, minimum=1),
            "chunk": options.get_int("bench_chunk", 8192, minimum=1),
            "cases": cases, "alternatives": alts}


def _fmt(value, spec, width):
    """``value`` formatted with ``spec``, right-aligned in ``width`` (blank if None)."""
    return format("" if value is None else format(value, spec), f">{width}")


def print_table(result):
    """The short summary tables (rank 0): wall times, CPU times in the (cpu) columns, and
    ``others``: the share of the machine's CPU time other processes used meanwhile."""
    print(f"\nplexem assembly: {result['n']}^3 hexahedra, {result['ranks']} rank(s), load "
          f"average {result['loadavg_start'][0]:.1f} -> {result['loadavg_end'][0]:.1f} "
          f"on {result['cpus']} cpus")
    print(f"{'case':7} {'cells':>7} {'dofs':>7} {'setup_s':>7} {'asm_s':>6} {'(cpu)':>6} "
          f"{'cells/s':>8} {'(cpu)':>8} {'target':>8} {'mm_s':>7} {'(cpu)':>7} {'asm/mm':>6} "
          f"{'(cpu)':>6} {'rss_mb':>6} {'others':>6}")
    for name in result["cases"]:
        r = result[name]
        print(f"{name:7} {r['cells']:7d} {r['dofs']:7d} {r['setup_s']:7.1f} "
              f"{r['assembly_s']:6.3f} {r['assembly_cpu_s']:6.3f} {r['cells_per_s']:8.3g} "
              f"{r['cells_per_s_cpu']:8.3g} {r['target_cells_per_s']:8.3g} "
              f"{r['matmult_s']:7.4f} {r['matmult_cpu_s']:7.4f} "
              f"{r['assemblies_per_matmult']:6.1f} {r['assemblies_per_matmult_cpu']:6.1f} "
              f"{r['peak_rss_mb']:6.0f} {r['others_cpu_share']:6.2f}")
    if not result.get("insertion"):
        return
    print(f"\n{'insertion strategy':31} {'asm_s':>6} {'(cpu)':>6} {'compute':>7} {'insert':>7} "
          f"{'cells/s':>8} {'(cpu)':>8} {'proj.':>8} {'rel_diff':>8}")
    for name in result["cases"]:
        for strategy, r in result["insertion"].get(name, {}).items():
            if not isinstance(r, dict) or "skipped" in r or strategy == "dmcreatematrix":
                continue
            print(f"{name + ' ' + strategy:31} {_fmt(r.get('assembly_s'), '.3f', 6)} "
                  f"{_fmt(r.get('assembly_cpu_s'), '.3f', 6)} "
                  f"{_fmt(r.get('compute_cpu_s', r.get('cpu_s')), '.3f', 7)} "
                  f"{_fmt(r.get('insert_cpu_s'), '.3f', 7)} "
                  f"{_fmt(r.get('cells_per_s'), '.3g', 8)} "
                  f"{_fmt(r.get('cells_per_s_cpu'), '.3g', 8)} "
                  f"{_fmt(r.get('projected_cells_per_s_cpu'), '.3g', 8)} "
                  f"{_fmt(r.get('max_rel_diff'), '.1e', 8)}")
    print("(compute, insert: CPU s; proj.: cells/s (CPU) of plexem's element loop plus that "
          "insertion)")
    for name in result["cases"]:
        r = result["insertion"].get(name, {}).get("dmcreatematrix")
        if r:
            print(f"{name}: create_matrix {r['create_matrix_s']:.2f} s (cpu "
                  f"{r['create_matrix_cpu_s']:.2f}), DMCreateMatrix {r['s']:.2f} s (cpu "
                  f"{r['cpu_s']:.2f}), same pattern and map: {r['same_pattern']}")


def main():
    """Run the cases, write DIR/bench.json and print the tables (rank 0); returns the exit
    status (2 for a bad option)."""
    comm = MPI.COMM_WORLD
    try:
        opts = read_options()
    except options.OptionError as exc:
        if comm.rank == 0:
            print(f"bench_assembly: error: {exc}", file=sys.stderr, flush=True)
        return 2
    clock = Clock(comm)
    load0 = list(os.getloadavg())
    n = opts["n"]
    mesh, mesh_s, _ = clock.run(create_box, (n, n, n), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    result = {"benchmark": "assembly", "n": n, "ranks": comm.size,
              "cells": mesh.num_global_cells, "cases": opts["cases"],
              "repeats": opts["repeats"], "matmults": opts["matmults"],
              "petsc": ".".join(map(str, PETSc.Sys.getVersion())), "numba": numba.__version__,
              "cpus": os.cpu_count(), "loadavg_start": load0, "mesh_s": mesh_s,
              "plexem_source_digest": SOURCE_DIGEST,
              "insertion": {}}
    for name in opts["cases"]:
        case = Case(name, CASES[name], mesh, clock)
        result[name] = case.measure(mesh_s, opts["repeats"], opts["matmults"])
        if opts["alternatives"]:
            result["insertion"][name] = case.alternatives(
                opts["alternatives"], opts["repeats"], opts["chunk"], result[name])
        case.destroy()
        del case
    result["loadavg_end"] = list(os.getloadavg())
    result["peak_rss_mb_end"], result["peak_rss_mb_end_per_rank"] = peak_rss_mb(comm)
    result["fenics_same_run"] = {
        "available": False,
        "reason": "python3-dolfin is not installed; apt-get -s install python3-dolfin would "
                  "upgrade installed packages (curl, libcurl4, libcurl3-gnutls, libcurl3-nss), "
                  "so it was not installed (the reference figures FENICS are used)"}
    if comm.rank == 0:
        os.makedirs(opts["output_dir"], exist_ok=True)
        path = os.path.join(opts["output_dir"], "bench.json")
        with open(path, "w") as f:
            json.dump(result, f, indent=1)
        print_table(result)
        print(f"\nwritten {path}", flush=True)
    try:  # after writing: a misspelt option should not cost the measurements
        options.check_unused()
    except options.OptionError as exc:
        if comm.rank == 0:
            print(f"bench_assembly: error: {exc}", file=sys.stderr, flush=True)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
