"""Every options file in run/ runs to the end through the command line, as shipped but for the
options that shorten it (named per case), and with the unused-options checks on: a shipped
setting that no solver reads, or that PETSc reads only late, would stop it.

The solver-settings files (ep*.opts, mech*.opts) run through an experiment that includes
them.  Runs on 2 ranks only where no other test runs that solver set-up through the command
line on 2 ranks (the option checks are collective).
"""

import os
import shlex
from dataclasses import dataclass

import numpy as np
import pytest
from helpers import ROOT, run_plexem, summary


@dataclass
class Case:
    name: str
    files: tuple  # the options files of the case (names in run/), given in this order
    shorten: tuple = ()  # options that make it cheaper than as shipped (said per case)
    ranks: int = 1
    complete: bool = True  # the ring MMS: whether every level converges
    reference: tuple = ()  # a case run first, whose output goes to -compare_run

    def args(self):
        out = []
        for f in self.files:
            out += ["-options_file", f"run/{f}"]
        return out + list(self.shorten)


# The cantilever on 10x1x1 and 20x2x2 cells instead of 20x2x2 to 80x8x8.
COARSE_BEAM = ("-mesh_box_faces", "10,1,1", "-beam_refinements", "2")
CASES = [
    Case("beam", ("beam.opts",), COARSE_BEAM),
    Case("beam_mech_direct", ("beam.opts", "mech_direct.opts"), COARSE_BEAM),
    # The fieldsplit + GAMG mechanics, whose sub-solvers read their options at set-up; one
    # level of 10x1x1 cells.
    Case("beam_mech", ("beam.opts", "mech.opts"),
         ("-mesh_box_faces", "10,1,1", "-beam_refinements", "1"), ranks=2),
    Case("beam_mech_lagged_lu", ("beam.opts", "mech_lagged_lu.opts"), COARSE_BEAM),
    # BDDC on its MATIS, whose local solvers read their options at set-up; one level of
    # 10x1x1 cells, two subdomains.
    Case("beam_mech_scalable", ("beam.opts", "mech_scalable.opts"),
         ("-mesh_box_faces", "10,1,1", "-beam_refinements", "1"), ranks=2),
    # Its anchored variant on one subdomain (the cantilever's free end would float on two;
    # tests/test_mechanics_bddc.py solves a slab held by springs with it on 2 ranks).
    Case("beam_mech_scalable_anchored", ("beam.opts", "mech_scalable_anchored.opts"),
         ("-mesh_box_faces", "10,1,1", "-beam_refinements", "1")),
    # LDL^T needs a symmetric Jacobian: the ring MMS has no follower pressure (the
    # cantilever has); neo-Hookean and 2 levels instead of 4 make it cheap.
    Case("mms_ring_cholesky", ("mms_ring.opts", "mech_cholesky.opts"),
         ("-mech_material", "neo_hookean", "-mms_refinements", "2")),
    # 2 levels instead of 4.
    Case("mms_ring", ("mms_ring.opts",), ("-mms_refinements", "2")),
    # The paper's amplitude: a level fails to converge, the run records it and ends with
    # status 0.  Shortened: 2 levels, and no step cuts (the first failed load step fails its
    # level at once instead of after minutes of halved steps).
    Case("mms_ring_paper", ("mms_ring_paper.opts",),
         ("-mms_refinements", "2", "-mech_max_step_cuts", "0"), complete=False),
    # A 2 cm strip instead of 10, the probes near its middle.
    Case("cv_strip", ("cv_strip.opts",), ("-cv_length", "2", "-cv_points", "0.9,1.1")),
    # The paper's EP solver: fieldsplit + GAMG, set up at the first Newton iteration; the
    # 2 cm strip.
    Case("cv_strip_ep_paper", ("cv_strip.opts", "ep_paper.opts"),
         ("-cv_length", "2", "-cv_points", "0.9,1.1"), ranks=2),
    # The paper's ventricle with cells twice as large (h = 0.42 instead of 0.21).
    Case("lv_fibres", ("lv_fibres.opts",), ("-mesh_size", "0.42"), ranks=2),
    # 3 ms instead of 30 (the stimulated nodes activate) on a coarser slab.
    Case("monodomain", ("monodomain.opts",),
         ("-t_end", "3", "-mesh_box_faces", "16,16,2")),
    # 3 levels instead of 4.
    Case("poisson_mms", ("poisson_mms.opts",), ("-poisson_refinements", "3")),
    Case("poisson_ring", ("poisson_ring.opts",)),
    Case("single_cell", ("single_cell.opts",)),
    # The benchmark ventricle: one mesh of 3 mm cells (352) instead of three from 2 mm, two
    # load steps instead of 5 / 10.
    Case("land_inflation", ("land_inflation.opts",), LAND := (
        "-mesh_size", "3", "-land_refinements", "1", "-mech_load_steps", "2")),
    Case("land_active", ("land_active.opts",), LAND, ranks=2),
    # The ventricle's electromechanics: 1 ms on 450 hexahedra (h = 0.8 cm instead of
    # 0.255), dt 0.1 instead of 0.03, instead of 800 ms.
    Case("lv_37", ("lv_37.opts",), LV := ("-mesh_size", "0.8", "-dt", "0.1", "-t_end", "1")),
    Case("lv_coldspot", ("lv_coldspot.opts",), LV, ranks=2),
    Case("lv_39", ("lv_39.opts",), LV),
    # The coupled runs: 1.5 ms (the stimulus starts at 1 ms, 10 mechanics solves).
    Case("em_verify", ("em_verify.opts",), ("-t_end", "1.5", "-snapshot_times", "1.5",
                                            "-history_times", "1.5")),
    # 2 ms on 8 x 4 x 4 cells instead of 720 ms on 40 x 20 x 20.
    Case("slab_em", ("slab_em.opts",), ("-t_end", "2", "-mesh_box_faces", "8,4,4",
                                        "-snapshot_times", "1,2")),
    # 2 ms on 6 x 6 x 1 cells instead of 600 ms on 24 x 24 x 4; cases II and III compare with I.
    Case("scroll_slab_I", ("scroll_slab_I.opts",), SCROLL := (
        "-t_end", "2", "-mesh_box_faces", "6,6,1", "-snapshot_times", "1,2")),
    Case("scroll_slab_II", ("scroll_slab_II.opts",), SCROLL, ranks=2,
         reference=(("scroll_slab_I.opts",), SCROLL)),
    Case("scroll_slab_III", ("scroll_slab_III.opts",), SCROLL,
         reference=(("scroll_slab_I.opts",), SCROLL)),
]


# Per experiment, the summary.json entries that must be finite numbers at the end.
FIGURES = {
    "beam": ("tip_position",),
    "mms_ring": ("exact_ellipticity.min_margin",),
    "cv_strip": ("conduction_velocity",),
    "lv_fibres": ("helix_angle_deg",),
    "monodomain": ("activation_time.min", "activation_time.max", "newton_per_step"),
    "poisson_mms": ("rate_l2", "rate_h1"),
    "single_cell": ("apd_ms",),
    "lv_electromechanics": ("series.cavity_volume", "series.wall_thickness",
                            "wall_seconds_per_ms"),
    "land_ventricle": ("apex_endo", "apex_epi", "cavity_volume", "newton_per_load_step"),
    "electromechanics": ("norm_v", "norm_u", "max_displacement", "newton_per_mechanics_solve"),
}


def _included(path, seen=None):
    """The options files ``path`` names with -options_file, recursively (paths from ROOT)."""
    seen = set() if seen is None else seen
    with open(os.path.join(ROOT, path)) as fh:
        for line in fh:
            tokens = shlex.split(line.split("#", 1)[0])
            if len(tokens) > 1 and tokens[0].lower() == "-options_file" and \
                    tokens[1] not in seen:
                seen.add(tokens[1])
                _included(tokens[1], seen)
    return seen


def _experiment(path, name=None):
    """The -experiment that ``path`` sets, its included files read in place (the last
    one set wins, as in PETSc)."""
    with open(os.path.join(ROOT, path)) as fh:
        for line in fh:
            tokens = shlex.split(line.split("#", 1)[0])
            if len(tokens) == 2 and tokens[0].lower() == "-options_file":
                name = _experiment(tokens[1], name)
            elif len(tokens) == 2 and tokens[0].lower() == "-experiment":
                name = tokens[1]
    return name


def _param(case):
    return pytest.param(case, id=f"{case.name}-np{case.ranks}")


def test_every_options_file_has_a_case():
    shipped = {f for f in os.listdir(os.path.join(ROOT, "run")) if f.endswith(".opts")}
    covered = set()
    for case in CASES:
        for f in case.files:
            covered.add(f)
            if os.path.exists(os.path.join(ROOT, "run", f)):
                covered |= {os.path.basename(p) for p in _included(f"run/{f}")}
    assert shipped <= covered, f"options files without a case: {sorted(shipped - covered)}"


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_options_file_runs_to_the_end(tmp_path, case):
    out = tmp_path / case.name
    extra = []
    if case.reference:
        files, shorten = case.reference
        ref = Case("reference", files, shorten)
        r = run_plexem([*ref.args(), "-output_dir", str(tmp_path / "reference")])
        assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
        extra = ["-compare_run", str(tmp_path / "reference")]
    r = run_plexem([*case.args(), *extra, "-output_dir", str(out)], ranks=case.ranks,
                   timeout=600)
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    s = summary(out)
    assert s["experiment"] == _experiment(f"run/{case.files[0]}")
    assert s["ranks"] == case.ranks
    if s["experiment"] == "mms_ring":
        assert s["complete"] is case.complete, s
        if case.complete:
            assert len(s["h"]) >= 2 and s["failed_level"] is None, s
            assert np.all(np.isfinite([s["rate_pi_l2"], s["rate_p_l2"], s["rate_u_h1"]])), s
        else:  # the levels before the failed one are kept
            assert len(s["h"]) == s["failed_level"]["level"], s
    if case.reference:  # the difference fields at the snapshot times, and their PNGs
        assert [d["time"] for d in s["difference"]["steps"]] == [1.0, 2.0], s["difference"]
        assert os.path.exists(out / "difference.xdmf")
        assert all(os.path.exists(out / f"difference_t{t:08.2f}.png") for t in (1.0, 2.0))
    for key in FIGURES[s["experiment"]]:  # the experiment's own figures are numbers
        value = s
        for part in key.split("."):
            value = value[part]
        value = np.asarray(value, dtype=float)
        assert value.size > 0 and np.all(np.isfinite(value)), (key, value)
