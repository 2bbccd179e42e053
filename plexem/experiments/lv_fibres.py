"""Rule-based fibres on the idealised left ventricle (paper section 4.5, Figure 8).

Options: the mesh (-mesh_type ellipsoid by default, -ellipsoid_preset paper|benchmark,
-mesh_size h, -ellipsoid_*; plexem.mesh.options), the fibre rule and its solver
(-fib_method mixed|q1, -fib_theta_endo 60, -fib_theta_epi -50, -fib_centreline, the KSP
under -fib_; plexem.solvers.fibres), -fib_line_points N (samples on the transmural line),
-fib_compare (also run the other method and report the angle between the two f0 fields),
-fib_png (default true).
Output: lv_fibres.xdmf (+ .h5) with f0, s0, n0, phi, zeta per vertex and f0_cell, s0_cell,
n0_cell, phi_cell, zeta_cell per cell (ParaView: Glyph filter on f0); lv_fibres.png (fibres
on the equatorial cut and on the epicardium); summary.json with the mesh (cells, quality,
dimensions, cavity volume), the helix angle along the transmural line at the equator
(``helix_angle_deg`` against ``transmural_depth``), phi's range, the frames'
orthonormality error and timings.
"""

import os
import time

import numpy as np

from plexem import options
from plexem.io.summary import write_summary
from plexem.mesh.ellipsoid import cavity_volume
from plexem.mesh.options import mesh_from_options
from plexem.mesh.quality import quality_report
from plexem.solvers.fibres import METHODS, compute_fibres, fibres_from_options, transmural_helix

FIELDS = ("f0", "s0", "n0")


def run(output_dir, comm):
    npts = options.get_int("fib_line_points", 21, minimum=2)
    compare = options.get_bool("fib_compare", False)
    png = options.get_bool("fib_png", True)
    t0 = time.perf_counter()
    mesh = mesh_from_options(default_type="ellipsoid")
    t_mesh = time.perf_counter() - t0
    if getattr(mesh, "shell", None) is None:
        raise options.OptionError("lv_fibres needs -mesh_type ellipsoid")
    t0 = time.perf_counter()
    fibres = fibres_from_options(mesh)
    t_fibres = time.perf_counter() - t0
    depth, helix, phi_line = transmural_helix(mesh, fibres, npts)
    shell = mesh.shell
    pot = fibres.potential
    summary = {
        "experiment": "lv_fibres", "ranks": comm.size, "method": pot.method,
        "theta_endo_deg": fibres.theta_endo, "theta_epi_deg": fibres.theta_epi,
        "centreline": fibres.k0.tolist(),
        "mesh": {"endo": list(shell.endo), "epi": list(shell.epi), "base": shell.base,
                 "axis": shell.axis, "size": shell.size, "layers": shell.num_layers(),
                 **quality_report(mesh), "cavity_volume": cavity_volume(mesh),
                 **mesh.identity()},
        "transmural_depth": depth.tolist(), "helix_angle_deg": helix.tolist(),
        "phi_on_line": phi_line.tolist(),
        "phi_min": _global(comm, pot.phi_node.min(), min),
        "phi_max": _global(comm, pot.phi_node.max(), max),
        "orthonormality_error": max(_orthonormality(comm, fibres.node),
                                    _orthonormality(comm, fibres.cell)),
        "ksp_iterations": pot.iterations,
        "time_mesh_s": t_mesh, "time_fibres_s": t_fibres,
    }
    if compare:
        other = [m for m in METHODS if m != pot.method][0]
        alt = compute_fibres(mesh, other, fibres.theta_endo, fibres.theta_epi, fibres.k0)
        summary["comparison"] = {"method": other,
                                 **_angle_statistics(comm, fibres.cell, alt.cell)}
        summary["comparison"]["helix_angle_deg"] = transmural_helix(mesh, alt, npts)[1].tolist()
    _write_fields(output_dir, mesh, fibres)
    if png:
        _plot(os.path.join(output_dir, "lv_fibres.png"), mesh, fibres, depth, helix, comm)
    write_summary(output_dir, summary, comm)
    if comm.rank == 0:
        print(f"[lv_fibres] {mesh.num_global_cells} cells, method {pot.method}: helix angle "
              f"{helix[0]:.1f} (endo) to {helix[-1]:.1f} (epi) degrees; mesh "
              f"{t_mesh:.2f} s, fibres {t_fibres:.2f} s", flush=True)
    return summary


def _global(comm, value, op):
    from mpi4py import MPI

    return float(comm.allreduce(float(value), op=MPI.MIN if op is min else MPI.MAX))


def _orthonormality(comm, frames):
    """max |F F^T - I| over the local frames, global."""
    f = frames.reshape(-1, 3, 3)
    local = float(np.abs(np.einsum("cij,ckj->cik", f, f) - np.eye(3)).max()) if len(f) else 0
    return _global(comm, local, max)


def _angle_statistics(comm, a, b):
    """Angle (degrees) between two fibre fields (lines: f0 and -f0 are the same fibre)
    per cell: median, 90th percentile and maximum over all cells."""
    cos = np.abs(np.einsum("ci,ci->c", a[:, :3], b[:, :3]))
    angles = np.concatenate(comm.allgather(np.degrees(np.arccos(np.clip(cos, 0, 1)))))
    return {"angle_median_deg": float(np.median(angles)),
            "angle_p90_deg": float(np.percentile(angles, 90)),
            "angle_max_deg": float(angles.max())}


def _write_fields(output_dir, mesh, fibres):
    from plexem.io.xdmf import XDMFWriter

    pot = fibres.potential
    fields = {"phi": ("vertex", pot.phi_node), "zeta": ("vertex", pot.zeta_node),
              "phi_cell": ("cell", pot.phi_cell), "zeta_cell": ("cell", pot.zeta_cell)}
    for k, name in enumerate(FIELDS):
        fields[name] = ("vertex", fibres.node[:, 3 * k:3 * k + 3])
        fields[name + "_cell"] = ("cell", fibres.cell[:, 3 * k:3 * k + 3])
    with XDMFWriter(os.path.join(output_dir, "lv_fibres.xdmf"), mesh) as out:
        out.write(0.0, fields)


def _plot(path, mesh, fibres, depth, helix, comm):
    """Fibres on the equatorial cut (cells within half a cell of the plane) and on the
    epicardium (its vertices), coloured by theta(phi), and the transmural helix profile."""
    from plexem.physics.fibres import fibre_angle

    shell = mesh.shell
    rot = shell.rotation()
    cent = mesh.coordinates[mesh.cell_vertices].mean(axis=1) @ rot  # local frame
    z_eq = min(0.0, shell.base)
    cut = np.abs(cent[:, 2] - z_eq) < 0.5 * shell.size
    if shell.base <= 0.0:  # the cut is the base plane: the cells next to it
        cut = cent[:, 2] > z_eq - shell.size
    epi = mesh.label_vertices("epi")
    epi = epi[mesh.vertex_owned[epi]]
    theta = np.degrees(np.vectorize(fibre_angle)(fibres.potential.phi_cell, fibres.theta_endo,
                                                 fibres.theta_epi))
    theta_node = np.degrees(np.vectorize(fibre_angle)(fibres.potential.phi_node,
                                                      fibres.theta_endo, fibres.theta_epi))
    parts = comm.gather((cent[cut], fibres.cell[cut, :3] @ rot, theta[cut],
                         mesh.coordinates[epi] @ rot, fibres.node[epi, :3] @ rot,
                         theta_node[epi]), root=0)
    if comm.rank != 0:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    xc, fc, tc, xe, fe, te = (np.concatenate([p[k] for p in parts]) for k in range(6))
    fig = plt.figure(figsize=(15, 5))
    ax = fig.add_subplot(1, 3, 1)
    seg = 0.4 * shell.size
    ax.quiver(xc[:, 0], xc[:, 1], fc[:, 0], fc[:, 1], tc, cmap="coolwarm", pivot="mid",
              headwidth=0, headlength=0, headaxislength=0, scale=1 / seg, scale_units="xy",
              width=0.003)
    ax.set_aspect("equal")
    ax.set_title(f"f0 on the equatorial cut (in-plane part), {len(xc)} cells")
    ax3 = fig.add_subplot(1, 3, 2, projection="3d")
    step = max(1, len(xe) // 4000)
    xe, fe, te = xe[::step], fe[::step], te[::step]
    lines = np.stack([xe - seg * fe, xe + seg * fe], axis=1)
    norm = plt.Normalize(min(fibres.theta_endo, fibres.theta_epi),
                         max(fibres.theta_endo, fibres.theta_epi))
    coll = Line3DCollection(lines, cmap="coolwarm", norm=norm, linewidths=0.8)
    coll.set_array(te)
    ax3.add_collection(coll)
    lim = max(shell.epi)
    ax3.set_xlim(-lim, lim)
    ax3.set_ylim(-lim, lim)
    ax3.set_zlim(-shell.epi[1], shell.base)
    ax3.set_box_aspect((1, 1, (shell.base + shell.epi[1]) / (2 * lim)))
    ax3.set_title("f0 on the epicardium (local frame, long axis up)")
    fig.colorbar(coll, ax=ax3, label="theta(phi) (degrees)", shrink=0.6)
    axh = fig.add_subplot(1, 3, 3)
    axh.plot(depth, helix, "o-")
    axh.set_xlabel("transmural depth (0 endo, 1 epi)")
    axh.set_ylabel("helix angle (degrees)")
    axh.set_title("helix angle at the equator")
    axh.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
