"""Shared test utilities: options set for one block, plexem run as a subprocess, solutions
gathered over ranks by coordinates."""

import contextlib
import json
import os
import subprocess
import sys

import numpy as np
from petsc4py import PETSc

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@contextlib.contextmanager
def petsc_options(**values):
    """Set options (name=value, value None for a flag) for the block, then remove them."""
    db = PETSc.Options()
    for k, v in values.items():
        db.setValue(k, "" if v is None else str(v))
    try:
        yield db
    finally:
        for k in values:
            db.delValue(k)


def options_from_file(path):
    """The options of a PETSc options file as a dict (comments and blanks skipped)."""
    out = {}
    with open(path) as fh:
        for line in fh:
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            name, _, value = line.partition(" ")
            out[name.lstrip("-")] = value.strip() or None
    return out


def run_plexem(args, ranks=1, timeout=900):
    """Run the plexem CLI (under mpirun for ranks > 1); returns the CompletedProcess."""
    cmd = [sys.executable, "-m", "plexem", *args]
    if ranks > 1:
        cmd = ["mpirun", "-n", str(ranks), *cmd]
    env = dict(os.environ)
    # A pytest run under MPI must not leak its singleton MPI state into the child.
    for key in list(env):
        if key.startswith(("OMPI_COMM_WORLD", "PMIX_", "OMPI_MCA_ess", "OMPI_FILE_LOCATION")):
            env.pop(key)
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def summary(output_dir):
    with open(os.path.join(output_dir, "summary.json")) as fh:
        return json.load(fh)


def by_coordinates(ms):
    """(nodal displacements, cell pressures) of all ranks, sorted by vertex coordinates and
    cell centroids: two distributions of the same mesh may place and order them
    differently."""
    mesh = ms.mesh
    comm = mesh.comm
    centroids = mesh.coordinates[mesh.cell_vertices].mean(axis=1)
    out = []
    for x, v in ((mesh.coordinates, ms.displacement()), (centroids, ms.pressure())):
        x = np.concatenate(comm.allgather(np.round(x, 9)))
        v = np.concatenate(comm.allgather(v))
        x, first = np.unique(x, axis=0, return_index=True)
        out.append(v[first])
    return out
