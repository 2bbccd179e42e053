"""Acceptance of the FE core on Poisson with a manufactured solution: rates on
the box and the ring, and the same errors on 1 and 2 ranks."""

import numpy as np
import pytest
from helpers import ROOT, options_from_file, petsc_options, run_plexem, summary

from plexem.experiments import poisson


class ConvergenceCase:
    """Expected rates of the Q1 element (fitted by least squares over the refinements)."""

    rate_l2 = 2.0
    rate_h1 = 1.0
    eps = 0.1
    options = {}

    def run(self, tmp):
        opts = options_from_file(f"{ROOT}/run/poisson_mms.opts")
        opts.update(self.options)
        opts.pop("experiment")
        from mpi4py import MPI

        with petsc_options(**opts):
            return poisson.run(str(tmp), MPI.COMM_WORLD)

    def test_rates(self, shared_tmp):
        s = self.run(shared_tmp)
        assert len(s["h"]) >= 3
        assert abs(s["rate_l2"] - self.rate_l2) < self.eps, s
        assert abs(s["rate_h1"] - self.rate_h1) < self.eps, s
        assert np.all(np.diff(s["error_l2"]) < 0) and np.all(np.diff(s["error_h1"]) < 0)


@pytest.mark.parallel
class TestBox(ConvergenceCase):
    options = {"mesh_type": "box", "mesh_box_faces": "4,4,4", "poisson_refinements": 4}


@pytest.mark.parallel
class TestRing(ConvergenceCase):
    options = {"mesh_type": "ring", "mesh_size": "0.125", "poisson_refinements": 4}


@pytest.mark.parallel
class TestNonlinearBox(ConvergenceCase):
    options = {"mesh_type": "box", "mesh_box_faces": "4,4,4", "poisson_refinements": 3,
               "poisson_problem": "nonlinear", "poisson_ksp_type": "gmres"}  # J is nonsymmetric


def _compare_ranks(tmp_path, opts, extra):
    out1, out2 = tmp_path / "np1", tmp_path / "np2"
    args = ["-options_file", opts, *extra]
    r1 = run_plexem([*args, "-output_dir", str(out1)])
    assert r1.returncode == 0, r1.stderr
    r2 = run_plexem([*args, "-output_dir", str(out2)], ranks=2)
    assert r2.returncode == 0, r2.stderr
    s1, s2 = summary(out1), summary(out2)
    assert s1["ranks"] == 1 and s2["ranks"] == 2
    for key in ("error_l2", "error_h1"):
        rel = np.abs(np.subtract(s1[key], s2[key])) / np.abs(s1[key])
        assert np.all(rel < 1e-10), (key, rel)
    assert set(s1) >= {"h", "error_l2", "error_h1", "rate_l2", "rate_h1"}


def test_same_errors_on_one_and_two_ranks_box(tmp_path):
    _compare_ranks(tmp_path, "run/poisson_mms.opts", ["-poisson_refinements", "3"])


def test_same_errors_on_one_and_two_ranks_ring(tmp_path):
    _compare_ranks(tmp_path, "run/poisson_ring.opts", ["-poisson_refinements", "3"])
