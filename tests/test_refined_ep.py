"""The EP on a refinement of the mechanics mesh (-coupling_ep_refine): the transfers of
plexem.mesh.transfer reproduce trilinear fields exactly, the EP sees the coarse F at its own
Gauss points, and a coupled run with the EP refined agrees with the same-mesh run where it
must (the EP exactly without feedback; the mechanics to its discretisation error)."""

import numpy as np
import pytest
from helpers import run_plexem, summary

from plexem.fem.reference import XI_NODES, gauss_hex, q1_basis
from plexem.mesh.build import create_box
from plexem.mesh.core import MeshError
from plexem.mesh.refine import refine_mesh
from plexem.mesh.ring import create_ring
from plexem.mesh.transfer import RefinementTransfer
from plexem.solvers.coupled import MechanicsOnRefinedMesh
from plexem.solvers.mechanics import BoundaryCondition, MechanicsSolver


def trilinear(x):
    return 1 + x[:, 0] - 2 * x[:, 1] + 3 * x[:, 2] + x[:, 0] * x[:, 1] \
        - x[:, 1] * x[:, 2] + 0.5 * x[:, 0] * x[:, 1] * x[:, 2]


def _box():
    coarse = create_box([3, 2, 2], [0, 0, 0], [1.5, 0.8, 0.6])
    return coarse, refine_mesh(coarse, 1)


@pytest.mark.parallel
def test_transfers_reproduce_trilinear_fields_and_find_the_parents():
    coarse, fine = _box()
    tr = RefinementTransfer(coarse, fine)
    fc, ff = trilinear(coarse.coordinates), trilinear(fine.coordinates)
    assert np.abs(tr.prolong(fc) - ff).max() <= 1e-13 * np.abs(ff).max()
    assert np.array_equal(tr.inject(ff), fc)
    two = np.column_stack([fc, 2 * fc])
    assert np.abs(tr.prolong(two) - np.column_stack([ff, 2 * ff])).max() <= 1e-12
    # Each fine cell lies in its parent, and every coarse cell has 8 children.
    centre = fine.coordinates[fine.cell_vertices].mean(axis=1)
    box = coarse.coordinates[coarse.cell_vertices[tr.parent]]
    assert ((centre > box.min(axis=1)) & (centre < box.max(axis=1))).all()
    assert np.array_equal(np.bincount(tr.parent, minlength=coarse.num_cells),
                          np.full(coarse.num_cells, 8))
    cells = np.arange(coarse.num_cells, dtype=float)
    assert np.array_equal(tr.restrict_cells(tr.cell_values(cells)), cells)
    assert fine.comm.allreduce(fine.num_cells) == 8 * coarse.comm.allreduce(coarse.num_cells)


def test_a_mesh_that_is_not_the_refinement_is_refused():
    coarse = create_box([3, 2, 2], [0, 0, 0], [1.5, 0.8, 0.6])
    with pytest.raises(MeshError, match="not the regular refinement"):
        RefinementTransfer(coarse, create_box([6, 4, 5], [0, 0, 0], [1.5, 0.8, 0.6]))
    from plexem.mesh.ring import ring_snap

    ring = create_ring(size=0.25)
    with pytest.raises(MeshError, match="not the regular refinement"):
        RefinementTransfer(ring, refine_mesh(ring, 1, ring_snap()))


@pytest.mark.parallel
def test_the_ep_gets_the_coarse_deformation_gradient_at_its_gauss_points():
    """F on the fine cells from MechanicsOnRefinedMesh against grad u of the coarse Q1
    field evaluated directly at the fine Gauss points (axis-parallel cells: the reference
    coordinates of a point in its parent are affine in x)."""
    coarse, fine = _box()
    frames = np.tile(np.concatenate([np.eye(3)[0], np.eye(3)[1], np.eye(3)[2]]),
                     (coarse.num_cells, 1))
    ms = MechanicsSolver(coarse, frames, [BoundaryCondition("normal", "xmin")])
    view = MechanicsOnRefinedMesh(ms, fine)
    x = coarse.coordinates
    u = np.column_stack([0.1 * np.sin(x[:, 0] + x[:, 1] * x[:, 2]), 0.05 * x[:, 0] ** 2,
                         -0.2 * x[:, 1] * x[:, 2] ** 2])
    lvec = ms.space.create_local_vec()
    lvec.zeroEntries()
    lvec.getArray()[ms.space.field_offsets(0)[:, None] + np.arange(3)] = u
    ms.space.local_to_global(lvec, ms.solution, add=False)
    u = ms.displacement()  # u.n = 0 on xmin holds
    assert np.abs(u).max() > 0.01
    F = view.deformation_gradients().reshape(fine.num_cells, -1, 3, 3)
    points, _ = gauss_hex(ms.space.quadrature.order)
    phi, _ = q1_basis(points)
    xq = np.einsum("qk,ckd->cqd", phi, fine.coordinates[fine.cell_vertices])
    parent = view.transfer.parent
    corners = coarse.coordinates[coarse.cell_vertices[parent]]  # nfine x 8 x 3
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    xi = 2 * (xq - lo[:, None]) / (hi - lo)[:, None] - 1
    f = (1 + xi[:, :, None, :] * XI_NODES[None, None]) / 2  # c q k d
    grad_ref = np.stack([XI_NODES[None, None, :, d] / 2 * np.prod(np.delete(f, d, axis=3),
                                                                    axis=3)
                         for d in range(3)], axis=3)
    grad_x = grad_ref * (2 / (hi - lo))[:, None, None, :]
    expected = np.einsum("cqkd,cki->cqid", grad_x, u[coarse.cell_vertices[parent]]) + np.eye(3)
    assert np.abs(F - expected).max() <= 1e-12
    assert np.abs(view.displacement() - view.transfer.prolong(u)).max() == 0.0
    assert view.pressure().shape == (fine.num_cells,)


# em_verify to 4.5 ms (stimulus from 1 to 3 ms), 20 x 10 x 4 cells for the EP either way.
EM = ["-options_file", "run/em_verify.opts", "-progress_every", "0", "-png", "0",
      "-t_end", "4.5", "-snapshot_times", "4.5", "-history_times", "3"]
SAME = ["-mesh_box_faces", "20,10,4"]
REFINED = ["-mesh_box_faces", "10,5,2", "-coupling_ep_refine", "1"]


def _run(args, out, ranks=1):
    r = run_plexem([*EM, *args, "-output_dir", str(out)], ranks=ranks)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return summary(out)


def test_without_feedback_the_refined_ep_is_the_same_mesh_ep(tmp_path):
    """Feedback off: the EP does not see the mechanics, so the EP on the refined 10 x 5 x 2
    mesh is the EP on 20 x 10 x 4 (to the solver tolerances: another numbering of the same
    mesh), whatever mesh the mechanics uses."""
    a = _run([*SAME, "-coupling_feedback", "0"], tmp_path / "same")
    b = _run([*REFINED, "-coupling_feedback", "0"], tmp_path / "refined", ranks=2)
    assert b["ep_refine"] == 1 and b["mesh"]["cells"] == a["mesh"]["cells"] == 800
    assert b["mechanics_mesh"]["cells"] == 100
    assert abs(a["norm_v"] - b["norm_v"]) <= 1e-6 * a["norm_v"]
    for pa, pb in zip(a["probes"], b["probes"]):
        assert abs(pa["v"] - pb["v"]) <= 1e-6 and abs(pa["xi"] - pb["xi"]) <= 1e-7


def test_with_feedback_the_coarse_mechanics_is_close_to_the_same_mesh_one(tmp_path):
    """Feedback on: the mechanics on cells twice as large against the same-mesh run at
    4.5 ms, a mesh-convergence difference, bounded at twice what was measured (norm_u 2.4 %,
    the largest |u|, at the excited corner, 7.5 %, norm_v 1e-7 relative); the EP, which sees
    the coarse F, stays within a small fraction of the excitation."""
    a = _run(SAME, tmp_path / "same")
    b = _run(REFINED, tmp_path / "refined")
    assert a["max_displacement"] > 1e-3
    assert abs(a["norm_u"] - b["norm_u"]) <= 0.05 * a["norm_u"]
    assert abs(a["max_displacement"] - b["max_displacement"]) <= 0.15 * a["max_displacement"]
    assert abs(a["norm_v"] - b["norm_v"]) <= 1e-5 * a["norm_v"]
    for pa, pb in zip(a["probes"], b["probes"]):  # the tissue shortens along x in both
        assert pa["u"][0] < 0 and pb["u"][0] < 0
    assert b["J_min"] > 1 - 1e-6 and b["J_max"] < 1 + 1e-6


@pytest.mark.parametrize("mesh", [SAME, REFINED], ids=["same_mesh", "refined"])
def test_a_restart_once_the_tissue_contracts_reproduces_the_whole_run(mesh, tmp_path):
    """A restart from a checkpoint written while the tissue contracts (step 60, 1.8 ms): the
    mechanics state (on the fine mesh for the refined run, injected back) and the EP's F,
    which must be in place before the EP's Jacobian is rebuilt.  Measured: the figures agree
    to about 1e-11 relative (the EP's norm_v bit for bit), within the 1e-10 asked for."""
    whole = _run([*mesh, "-checkpoint_every", "60"], tmp_path / "whole")
    part = tmp_path / "part"
    _run([*mesh, "-checkpoint_every", "60", "-t_end", "2.4"], part)
    s = _run([*mesh, "-checkpoint_every", "60", "-restart", str(part)], tmp_path / "rest")
    assert s["restarted_from"]["step"] == 60 and s["steps"] == whole["steps"] == 150
    assert whole["max_displacement"] > 1e-3

    def figures(x):
        rows = [x["norm_v"], x["norm_u"], x["max_displacement"]]
        for p in x["probes"]:
            rows += [p["v"], p["xi"], *p["u"], p["p"]]
        return np.array(rows)

    a, b = figures(whole), figures(s)
    assert np.abs(a - b).max() <= 1e-10 * np.abs(a).max(), np.abs(a - b).max()
    for k in ("norm_u", "max_displacement"):
        assert abs(s[k] - whole[k]) <= 1e-10 * whole[k]
