"""The ventricle's electromechanics (plexem.experiments.lv_electromechanics) on a coarse
ventricle: with the whole wall stimulated and no cavity pressure, the contraction empties the
cavity, thickens the wall and twists it, and the base stays in its plane (u . n = 0)."""

import numpy as np
import pytest
from helpers import run_plexem, summary

# 450 hexahedra (h = 0.8 cm instead of 0.255), dt 0.1 ms, 10 ms; S1 on every node (a ball
# of 10 cm around the apex), p_N = 0.
SHORT = ("-mesh_size", "0.8", "-dt", "0.1", "-t_end", "10", "-s1_radius", "10",
         "-lv_pressure_ed", "0", "-lv_pressure_sys", "0", "-output_every", "50")


@pytest.fixture(scope="module", params=[1, 2], ids=["np1", "np2"])
def contraction(tmp_path_factory, request):
    out = tmp_path_factory.mktemp("lv")
    r = run_plexem(["-options_file", "run/lv_37.opts", *SHORT, "-output_dir", str(out)],
                   ranks=request.param)
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
    return out, summary(out)


def test_contraction_empties_the_cavity_and_thickens_the_wall(contraction):
    _, s = contraction
    series = s["series"]
    t = np.asarray(series["time"])
    volume = np.asarray(series["cavity_volume"])
    thickening = np.asarray(series["wall_thickening"])
    assert s["activation_time"]["activated_fraction"] == 1.0
    # Once the wall contracts (xi < 0 a few ms after the stimulus) the volume falls at every
    # record and the wall thickens; both by more than round-off by the end.
    late = t >= 4.0
    assert np.all(np.diff(volume[late]) < 0), volume
    assert np.all(np.diff(thickening[late]) > 0), thickening
    assert volume[-1] < 0.95 * volume[0]
    assert thickening[-1] > 0.01
    mid = np.asarray(series["mid_wall_thickening"])
    assert np.all(np.diff(mid[late]) > 0) and mid[-1] > 0.01, mid
    # The helical fibres twist the base against the apical ring.
    assert abs(series["torsion_deg"][-1]) > 0.1
    # The apex moves towards the base, and the base stays in its plane.
    apex_y = [a[1] for a in series["apex_epi"]]
    assert apex_y[-1] > apex_y[0] + 0.05
    assert max(series["base_lift"]) < 1e-9
    assert max(abs(c[1]) for c in series["base_centroid"]) < 1e-9


def test_outputs(contraction):
    out, s = contraction
    for name in ("lv.xdmf", "volume_pressure.png", "pv_loop.png"):
        assert (out / name).exists(), name
    n = len(s["series"]["time"])
    assert n == s["mechanics_solves"] + 1
    assert all(len(v) == n for v in s["series"].values())
    assert np.isfinite(s["wall_seconds_per_ms"]) and s["cells"] == 450
    assert s["complete"] is True and s["failure"] is None


def test_a_run_stopped_by_a_failure_keeps_its_summary_and_plots(tmp_path):
    """Newton capped at 2 iterations and no step cut: a mechanics solve fails mid-run; the
    run ends with the error (naming its EP step and time), after writing its summary.json
    (incomplete, the failure, the series to the last record) and its plots."""
    out = tmp_path / "failed"
    r = run_plexem(["-options_file", "run/lv_37.opts", *SHORT, "-mech_snes_max_it", "2",
                    "-mech_max_step_cuts", "0", "-output_dir", str(out)])
    assert r.returncode != 0
    s = summary(out)
    assert s["complete"] is False
    failure = s["failure"]
    assert failure["step"] > 5 and failure["message"] in r.stderr + r.stdout
    assert f"mechanics failed after EP step {failure['step']}," in failure["message"]
    assert np.isclose(failure["time"], failure["step"] * s["dt"])
    t = s["series"]["time"]
    assert len(t) >= 2 and t[-1] < failure["time"] and s["t_end"] < failure["time"]
    for name in ("lv.xdmf", "volume_pressure.png", "pv_loop.png"):
        assert (out / name).exists(), name


def test_a_restart_continues_bit_for_bit(tmp_path):
    """A run with checkpoints every 40 EP steps, restarted from its last one (step 80 of
    100), ends with the same series of figures, bit for bit, and says where it started."""
    whole, rest = tmp_path / "whole", tmp_path / "rest"
    for out, extra in ((whole, []), (rest, ["-restart", str(whole)])):
        r = run_plexem(["-options_file", "run/lv_37.opts", *SHORT, "-png", "0",
                        "-checkpoint_every", "40", *extra, "-output_dir", str(out)])
        assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
    a, b = summary(whole), summary(rest)
    assert b["restarted_from"]["step"] == 80 and a["restarted_from"] is None
    assert b["steps"] == a["steps"] == 100
    assert b["series"] == a["series"]
    assert b["mechanics_solves"] == a["mechanics_solves"]
    r = run_plexem(["-options_file", "run/lv_37.opts", *SHORT, "-lv_robin_eta_base", "0.5",
                    "-restart", str(whole), "-output_dir", str(tmp_path / "other")])
    assert r.returncode == 2 and "lv_robin_eta_base" in r.stderr, r.stderr[-2000:]


def test_the_ep_on_a_refined_mesh_drives_the_same_mechanics(contraction, tmp_path, request):
    """-coupling_ep_refine 1: the EP on the mechanics mesh refined once (8 times the cells,
    nested, not snapped).  With the whole wall stimulated at once the EP state is uniform on
    both meshes, so the mechanics sees the same activation: the same cavity volumes and long
    axis at every record (to round-off) on the same reference geometry, the same wall
    thickening."""
    ranks = 2 if request.node.callspec.id.endswith("np2") else 1
    # Newton to far below the shipped |F|_inf < 1e-7 in both runs: at that test the two
    # EP meshes' round-off can end a mechanics solve one iteration apart (measured 1.3e-9
    # relative in the volume once), which is not what this test is about.
    runs = []
    for name, extra in (("same", []), ("refined", ["-coupling_ep_refine", "1"])):
        out = tmp_path / name
        r = run_plexem(["-options_file", "run/lv_37.opts", *SHORT, "-png", "0",
                        "-mech_snes_linf_atol", "1e-10", *extra, "-output_dir", str(out)],
                       ranks=ranks)
        assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
        runs.append(summary(out))
    same, s = runs
    assert s["cells"] == 8 * s["mechanics_mesh"]["cells"] == 8 * same["cells"]
    for key in ("cavity_volume", "long_axis_length"):
        a, b = np.asarray(same["series"][key]), np.asarray(s["series"][key])
        assert a.shape == b.shape and np.abs(a - b).max() < 1e-9 * np.abs(a).max(), key
    # The rim's radii are also averaged over the fine rim's midpoint vertices (on the
    # coarse chords): the thickness differs by that sampling, its relative change by
    # about 1e-8.
    a, b = (np.asarray(x["series"]["wall_thickening"]) for x in (same, s))
    assert np.abs(a - b).max() < 1e-6 * np.abs(a).max()
    assert s["series"]["cavity_volume"][-1] < 0.95 * s["series"]["cavity_volume"][0]
    assert max(s["series"]["base_lift"]) < 1e-9
