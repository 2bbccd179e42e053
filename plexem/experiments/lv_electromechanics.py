"""Electromechanics of the idealised left ventricle (the paper's section 4.3, experiment 5):
run/lv_37.opts, run/lv_coldspot.opts, run/lv_39.opts.

The paper's ventricle (-ellipsoid_preset paper; coarse 13,824 hexahedra, -mesh_size 0.1325
for 86,490), its rule-based fibres (-fib_*: 60 / -50 degrees) for the EP (f0) and the
mechanics (f0, s0), the EP of plexem.experiments.ep_setup (temperature, stimuli, -ep_*), the
mechanics (-mech_*; Holzapfel-Ogden with active strain by default), coupled by
plexem.solvers.coupled.  Boundary conditions: u . n = 0 on the base; the follower pressure
p_N(t) of plexem.physics.cavity_pressure on the endocardium; Robin springs on the epicardium
with eta linear along the long axis from -lv_robin_eta_apex at the epicardial apex to
-lv_robin_eta_base at the base plane.

Options besides those:
  -dt, -t_end (ms)                      time step, final time
  -lv_pressure_ed, -lv_pressure_sys     p_N's filling and peak systolic values (kPa)
  -lv_fill_time, -lv_systole_time       its filling ramp and systolic bump (ms)
  -lv_beats t1,t2,...                   the start of each systolic bump (ms)
  -lv_robin_eta_apex, -lv_robin_eta_base  (kPa/cm)
  -lv_record_every N                    the ventricle's figures every N-th mechanics solve
  -coupling_ep_refine k                 the EP on the mechanics mesh refined k times (each
                                        hexahedron into 8, not snapped: the wave needs the
                                        finer cells, the mechanics does not); default 0
  -output_every N                       an XDMF step every N-th mechanics solve (0: the last
                                        step only)
  -activation_threshold v               (default 1)
  -progress_every K, -png 1|0
  -checkpoint_every M                   the whole state to checkpoint.h5 every M EP steps
  -restart DIR                          continue from DIR's checkpoint (the same mesh and
                                        options; -t_end may be larger); output to -output_dir
Output: summary.json with, over time (``series``), t, p_N, the cavity volume
(plexem.mesh.ellipsoid.cavity_volume), the deformed endocardial and epicardial apex, the
base centroid, the largest displacement of a base vertex out of its plane (``base_lift``),
the wall thickness in the base plane (the equator of this shell) and halfway between base
and apex (``mid_wall_thickness``), and their thickening, the torsion (rotation of the base
about the long axis minus that of the apical ring); activation times; cost per simulated
ms.  lv.xdmf (+ .h5) with v, xi, activation time, T, u (ParaView: "Warp By Vector" with u
shows the deformed configuration), p, J; PNGs of the volume and pressure against time and
of the pressure-volume loop.  A run that a solver failure stops still writes its summary
(``complete`` false, ``failure`` with the step, time and message; the series to the last
record), its plots and its fields to the last output, then ends with the error.
"""

import math
import os
import time

import numpy as np
from mpi4py import MPI

from plexem import options
from plexem.experiments.common import ventricle_frames
from plexem.experiments.coupled_checkpoint import (
    completion,
    restore_coupled_checkpoint,
    run_to_end_or_failure,
    write_coupled_checkpoint,
)
from plexem.experiments.ep_setup import ep_from_options, temperature_from_options
from plexem.fem.probes import Probes
from plexem.io.summary import write_summary
from plexem.mesh.ellipsoid import AXES, apex_points, cavity_volume
from plexem.mesh.options import mesh_from_options
from plexem.mesh.refine import refine_mesh
from plexem.physics.cavity_pressure import cavity_pressure
from plexem.solvers.coupled import CoupledSolver, MechanicsOnRefinedMesh
from plexem.solvers.ep_observables import ActivationTimes
from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver

# The apical ring of the torsion: epicardial vertices within half a cell of this fraction of
# the height above the apex.
APICAL_RING_HEIGHT = 0.2
# The mid-wall bands of the second wall thickness: on each surface, the vertices within half a
# cell of this fraction of that surface's depth below the base.
MID_BAND_DEPTH = 0.5


class VentricleFigures:
    """Cavity volume, apex and base positions, wall thickness in the base plane and halfway
    down (mid_wall_thickness), and torsion of the current displacement (collective)."""

    def __init__(self, mesh):
        self.mesh = mesh
        shell = mesh.shell
        self.k0 = shell.long_axis()
        self.apex = apex_points(mesh)
        self.probes = Probes(mesh, self.apex, name="apex points")
        x = mesh.coordinates
        owned = np.asarray(mesh.vertex_owned, dtype=bool)
        base = mesh.label_vertices("base")
        self.base = base[owned[base]]
        self.rim = {}
        for label in ("endo", "epi"):
            rim = np.intersect1d(mesh.label_vertices(label), base)
            self.rim[label] = rim[owned[rim]]
        epi = mesh.label_vertices("epi")
        epi = epi[owned[epi]]
        height = shell.base + shell.epi[1]
        level = -shell.epi[1] + APICAL_RING_HEIGHT * height
        self.apical_ring = epi[np.abs(x[epi] @ self.k0 - level) <= 0.5 * shell.size]
        if not mesh.comm.allreduce(len(self.apical_ring)):
            raise options.OptionError("the ventricle mesh has no epicardial vertices at the "
                                      "apical ring's height (mesh too coarse)")
        self.centre = self._sum(x[self.rim["endo"]]) / self._count(self.rim["endo"])
        self.band = {}
        for label, depth in (("endo", shell.endo[1]), ("epi", shell.epi[1])):
            verts = mesh.label_vertices(label)
            verts = verts[owned[verts]]
            level = shell.base - MID_BAND_DEPTH * (shell.base + depth)
            self.band[label] = verts[np.abs(x[verts] @ self.k0 - level) <= 0.5 * shell.size]
            if not self._count(self.band[label]):
                raise options.OptionError(f"the ventricle mesh has no {label} vertices at the "
                                          "mid-wall band's height (mesh too coarse)")
        zero = np.zeros_like(x)
        self.thickness0 = self.wall_thickness(zero)
        self.mid_thickness0 = self.mid_wall_thickness(zero)

    def _sum(self, values):
        acc = np.asarray(values, dtype=float).sum(axis=0)  # (n x k), n may be 0
        return self.mesh.comm.allreduce(acc, op=MPI.SUM)

    def _count(self, verts):
        return self.mesh.comm.allreduce(len(verts))

    def _in_plane(self, y):
        return y - np.outer(y @ self.k0, self.k0)

    def _mean_radius(self, y, verts, centre):
        """Mean distance of the positions y[verts] from the long axis through ``centre``."""
        r = np.linalg.norm(self._in_plane(y[verts] - centre), axis=1)
        return float(self._sum(r[:, None])[0]) / self._count(verts)

    def wall_thickness(self, u):
        """Mean distance from the rim centre of the epicardial rim minus that of the
        endocardial rim, both in the base plane (deformed)."""
        y = self.mesh.coordinates + u
        centre = self._sum(y[self.rim["endo"]]) / self._count(self.rim["endo"])
        return (self._mean_radius(y, self.rim["epi"], centre)
                - self._mean_radius(y, self.rim["endo"], centre))

    def mid_wall_thickness(self, u):
        """The mean distance from the long axis of the epicardial mid-wall band minus that
        of the endocardial one (deformed; each band about its own centroid): the wall
        thickness halfway between base and apex, where no boundary condition holds it."""
        y = self.mesh.coordinates + u
        epi, endo = self.band["epi"], self.band["endo"]
        return (self._mean_radius(y, epi, self._sum(y[epi]) / self._count(epi))
                - self._mean_radius(y, endo, self._sum(y[endo]) / self._count(endo)))

    def rotation(self, verts, u):
        """Mean rotation (degrees) of ``verts`` about the long axis through their own
        displaced centre, from the reference configuration."""
        x = self.mesh.coordinates
        n = self._count(verts)
        c0 = self._sum(x[verts]) / n
        c1 = c0 + self._sum(u[verts]) / n
        e1 = np.cross(self.k0, [1.0, 0.0, 0.0] if abs(self.k0[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(self.k0, e1)

        def angle(p):
            return np.arctan2(p @ e2, p @ e1)

        d = angle(x[verts] + u[verts] - c1) - angle(x[verts] - c0)
        d = (d + np.pi) % (2 * np.pi) - np.pi
        return math.degrees(float(self._sum(d[:, None])[0]) / n)

    def __call__(self, u):
        pos = self.probes.evaluate(u) + self.apex
        base = self.mesh.coordinates[self.base] + u[self.base]
        base_centroid = self._sum(base) / self._count(self.base)
        thickness = self.wall_thickness(u)
        mid = self.mid_wall_thickness(u)
        lift = np.abs(u[self.base] @ self.k0).max(initial=0.0)
        return {"cavity_volume": cavity_volume(self.mesh, u),
                "apex_endo": pos[0].tolist(), "apex_epi": pos[1].tolist(),
                "base_centroid": base_centroid.tolist(),
                "long_axis_length": float((base_centroid - pos[1]) @ self.k0),
                "base_lift": self.mesh.comm.allreduce(float(lift), op=MPI.MAX),
                "wall_thickness": thickness,
                "wall_thickening": thickness / self.thickness0 - 1.0,
                "mid_wall_thickness": mid,
                "mid_wall_thickening": mid / self.mid_thickness0 - 1.0,
                "torsion_deg": self.rotation(self.rim["epi"], u)
                - self.rotation(self.apical_ring, u)}


def _pressure_from_options():
    p_ed = options.get_real("lv_pressure_ed", 0.5, nonnegative=True)
    p_sys = options.get_real("lv_pressure_sys", 2.0, nonnegative=True)
    t_fill = options.get_real("lv_fill_time", 20.0, nonnegative=True)
    t_sys = options.get_real("lv_systole_time", 300.0, positive=True)
    beats = options.get_real_list("lv_beats", [1.0]) or []
    params = {"p_ed": p_ed, "p_sys": p_sys, "t_fill": t_fill, "t_sys": t_sys, "beats": beats}

    def pressure(t):
        return cavity_pressure(float(t), p_ed, p_sys, t_fill, t_sys, beats)
    return pressure, params


def mechanics_conditions(mesh, pressure):
    """u . n = 0 on the base, p_N(t) on the endocardium, eta linear along the long axis on
    the epicardium."""
    shell = mesh.shell
    eta_apex = options.get_real("lv_robin_eta_apex", 0.001, nonnegative=True)
    eta_base = options.get_real("lv_robin_eta_base", 0.6, nonnegative=True)
    axis = AXES.index(shell.axis)
    return [BoundaryCondition("normal", "base"),
            BoundaryCondition("pressure", "endo", pressure),
            BoundaryCondition("robin", "epi", eta_linear=(eta_apex, eta_base, axis,
                                                           -shell.epi[1], shell.base))]


def run(output_dir, comm):
    dt = options.get_real("dt", 0.03, positive=True)
    t_end = options.get_real("t_end", 800.0, positive=True)
    threshold = options.get_real("activation_threshold", 1.0)
    record_every = options.get_int("lv_record_every", 1, minimum=1)
    output_every = options.get_int("output_every", 0, minimum=0)
    progress_every = options.get_int("progress_every", 100, minimum=0)
    png = options.get_bool("png", True)
    checkpoint_every = options.get_int("checkpoint_every", 0, minimum=0)
    restart = options.get_string("restart", "")
    setup_start = time.perf_counter()
    mesh = mesh_from_options(default_type="ellipsoid")
    if getattr(mesh, "shell", None) is None:
        raise options.OptionError("the ventricle's electromechanics needs -mesh_type ellipsoid")
    frames, fibre_info = ventricle_frames(mesh)
    pressure, pressure_info = _pressure_from_options()
    ms = MechanicsSolver(mesh, frames, mechanics_conditions(mesh, pressure))
    mechanics_mesh = mesh
    fibres = frames[:, :3]
    for _ in range(options.get_int("coupling_ep_refine", 0, minimum=0)):
        # The EP on the mechanics mesh refined, not snapped: nested in it, with its faceted
        # geometry; the fibres interpolated to the new vertices.
        mesh = refine_mesh(mesh, 1)
        ms = MechanicsOnRefinedMesh(ms, mesh)
        fibres = ms.transfer.prolong(fibres)
        fibres /= np.linalg.norm(fibres, axis=1)[:, None]
    nq = ms.space.quadrature.points.shape[0]
    identity_f = np.tile(np.eye(3).ravel(), (mesh.num_cells, nq, 1))
    ep = ep_from_options(mesh, deformation=identity_f, fibres=np.ascontiguousarray(fibres))
    coupled = CoupledSolver(ep, ms)
    temperature = temperature_from_options(mesh)
    activation = ActivationTimes(ep, threshold)
    figures = VentricleFigures(mesh)
    series = [{"time": 0.0, "pressure": pressure(0.0), **figures(ms.displacement())}]
    solves = [0]
    t0, step0 = 0.0, 0
    if restart:
        ck = restore_coupled_checkpoint(restart, coupled, activation, "lv")
        t0, step0 = ck.time, ck.step
        series = ck.meta["series"]
        solves[0] = len(coupled.mechanics_log)
    if not t_end > t0:
        raise options.OptionError(f"-t_end {t_end:g} must exceed the start time {t0:g}")
    from plexem.io.xdmf import XDMFWriter

    writer = XDMFWriter(os.path.join(output_dir, "lv.xdmf"), mesh,
                        resume_after=t0 if restart else None)
    setup_seconds = time.perf_counter() - setup_start

    def fields():
        f = ep.local_fields()
        cf = ms.cell_fields()
        return {"v": ("vertex", f[:, 0]), "xi": ("vertex", f[:, 2]),
                "activation_time": ("vertex", activation.vertex_field()),
                "T": ("vertex", temperature), "u": ("vertex", ms.displacement()),
                "p": ("cell", ms.pressure()), "J": ("cell", cf["J"])}

    nsteps = int(round((t_end - t0) / dt))

    def observe(c, t):
        activation.update(t)
        if c.step % c.every == 0:
            solves[0] += 1
            if solves[0] % record_every == 0:
                series.append({"time": t, "pressure": pressure(t),
                               **figures(ms.displacement())})
            if output_every and solves[0] % output_every == 0:
                writer.write(t, fields())
        if checkpoint_every and c.step % checkpoint_every == 0:
            write_coupled_checkpoint(output_dir, c, activation, meta={"series": series})
        if progress_every and c.step % progress_every == 0 and comm.rank == 0:
            last = c.mechanics_log[-1] if c.mechanics_log else {"newton": 0, "ksp": 0}
            wall = time.perf_counter() - wall0
            done = c.step - step0
            eta = wall / max(1, done) * max(0, nsteps - done)
            print(f"[lv] t = {t:8.2f} ms  step {c.step:7d}  wall {wall:8.1f} s  ETA "
                  f"{eta:8.1f} s  p_N {pressure(t):.3f} kPa  V "
                  f"{series[-1]['cavity_volume']:.3f} cm^3  mechanics Newton "
                  f"{last['newton']} KSP {last['ksp']}", flush=True)
        return False

    if not restart:
        writer.write(0.0, fields())
    wall0 = time.perf_counter()
    try:
        # A run that a solver failure stops keeps what it computed: its summary and plots up
        # to the last record, marked incomplete, before the error ends it.
        t_final, failure = run_to_end_or_failure(coupled, t_end, dt, observe, t0, step0)
        if failure is None and (not output_every or solves[0] % output_every):
            writer.write(t_final, fields())
    finally:
        writer.close()
    wall = time.perf_counter() - wall0
    act = activation.vertex_field()
    owned = np.asarray(mesh.vertex_owned, dtype=bool)
    act = act[owned]
    done = act[np.isfinite(act)]
    n_act = comm.allreduce(len(done))
    act_stats = {"activated_fraction": n_act / mesh.num_global_vertices,
                 "min": comm.allreduce(float(done.min(initial=np.inf)), op=MPI.MIN),
                 "max": comm.allreduce(float(done.max(initial=-np.inf)), op=MPI.MAX)}
    act_stats = {k: (v if np.isfinite(v) else None) for k, v in act_stats.items()}
    simulated = t_final - t0
    summary = {"experiment": "lv_electromechanics", "ranks": comm.size, "t_end": t_final,
               "dt": dt, "steps": coupled.step, "fibres": fibre_info,
               "pressure_waveform": pressure_info,
               "series": {key: [s[key] for s in series] for key in series[0]},
               "activation_time": act_stats, **coupled.statistics(),
               "restarted_from": {"step": step0, "time": t0} if restart else None,
               "setup_seconds": setup_seconds, "wall_seconds": wall,
               "wall_seconds_per_ms": wall / simulated if simulated > 0 else None,
               **completion(coupled, failure), "cells": mesh.num_global_cells,
               "mesh": mesh.identity(), "mechanics_mesh": mechanics_mesh.identity()}
    write_summary(output_dir, summary, comm)
    if png and comm.rank == 0:
        _plots(output_dir, summary["series"])
    if failure is not None:
        raise failure
    if comm.rank == 0:
        v = summary["series"]["cavity_volume"]
        print(f"[lv] {coupled.step} steps to t = {t_final:g} ms in {wall:.1f} s "
              f"({wall / simulated:.2f} s per ms); cavity volume {v[0]:.3f} -> {v[-1]:.3f} "
              f"cm^3; output in {output_dir}", flush=True)
    return summary


def _plots(output_dir, series):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, p, v = (np.asarray(series[k]) for k in ("time", "pressure", "cavity_volume"))
    fig, ax = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    ax[0].plot(t, v)
    ax[0].set_ylabel("cavity volume (cm^3)")
    ax[1].plot(t, p)
    ax[1].set_ylabel("p_N (kPa)")
    ax[1].set_xlabel("t (ms)")
    for a in ax:
        a.grid(True)
    fig.tight_layout()
    fig.savefig(os.path.join(output_dir, "volume_pressure.png"), dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 4.5))
    ax.plot(v, p)
    ax.set_xlabel("cavity volume (cm^3)")
    ax.set_ylabel("p_N (kPa)")
    ax.set_title("pressure-volume loop")
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(os.path.join(output_dir, "pv_loop.png"), dpi=100)
    plt.close(fig)
