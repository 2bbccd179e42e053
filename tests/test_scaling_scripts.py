"""The solver-tuning script of scaling/ (docs/benchmarks.md) runs: one mechanics linear solve
with the fieldsplit of run/mech.opts on a 2^3 cube, its Krylov solve converged."""

import os
import re
import subprocess
import sys

from helpers import ROOT


def run_script(path, args, timeout=900):
    env = dict(os.environ)
    # A pytest run under MPI must not leak its singleton MPI state into the child.
    for key in list(env):
        if key.startswith(("OMPI_COMM_WORLD", "PMIX_", "OMPI_MCA_ess", "OMPI_FILE_LOCATION")):
            env.pop(key)
    return subprocess.run([sys.executable, path, *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_mech_linear_probe_runs():
    proc = run_script("scaling/mech_linear_probe.py",
                      ["-options_file", "run/mech.opts", "-sizes", "2"])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = re.search(r"n 2: dofs (\d+), (\d+) Krylov iterations, reason (-?\d+)", proc.stdout)
    assert m, proc.stdout
    assert int(m.group(1)) > 0 and int(m.group(2)) > 0
    assert int(m.group(3)) > 0, proc.stdout  # converged
