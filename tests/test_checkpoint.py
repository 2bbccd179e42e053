"""Checkpoints (plexem.io.checkpoint): round trip on any rank count, refusal of another mesh,
and a writer killed in the middle of a write leaving the previous checkpoint readable."""

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np
import pytest
from helpers import ROOT

from plexem.io.checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from plexem.mesh.build import create_box


@pytest.fixture(scope="module")
def mesh():
    return create_box((4, 3, 2), lower=(0.0, -1.0, 0.5), upper=(1.5, 1.0, 2.5))


@pytest.fixture
def shared_dir(mesh):
    comm = mesh.comm
    path = comm.bcast(tempfile.mkdtemp(prefix="plexem-ck-") if comm.rank == 0 else None)
    yield path
    comm.barrier()
    if comm.rank == 0:
        shutil.rmtree(path, ignore_errors=True)


def vertex_values(x):
    return np.column_stack([x[:, 0] + 2 * x[:, 1], x[:, 2] ** 2, np.sin(x[:, 0])])


def cell_values(c):
    return c[:, 0] * c[:, 1] - c[:, 2]


@pytest.mark.parallel
def test_round_trip(mesh, shared_dir):
    centroids = mesh.coordinates[mesh.cell_vertices].mean(axis=1)
    values = vertex_values(mesh.coordinates)
    values[~np.asarray(mesh.vertex_owned)] = np.nan  # ghosts are not stored
    write_checkpoint(shared_dir, mesh, 17, 3.25, vertex={"u": values},
                     cell={"p": cell_values(centroids)},
                     data={"history": np.arange(5.0)}, meta={"options": {"dt": "0.03"}})
    ck = read_checkpoint(shared_dir, mesh)
    assert (ck.step, ck.time) == (17, 3.25)
    assert ck.meta == {"options": {"dt": "0.03"}}
    np.testing.assert_array_equal(ck.data["history"], np.arange(5.0))
    # Every local vertex and cell, ghosts included, gets its own value back.
    np.testing.assert_array_equal(ck.vertex["u"], vertex_values(mesh.coordinates))
    np.testing.assert_array_equal(ck.cell["p"][:, 0], cell_values(centroids))


@pytest.mark.parallel
def test_another_mesh_or_none_is_refused(mesh, shared_dir):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        read_checkpoint(shared_dir, mesh)
    write_checkpoint(shared_dir, mesh, 1, 0.1)
    with pytest.raises(CheckpointError, match="another mesh"):
        read_checkpoint(shared_dir, create_box((4, 3, 3)))


WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    import plexem
    from plexem.io.checkpoint import write_checkpoint
    from plexem.mesh.build import create_box
    mesh = create_box((4, 3, 2), lower=(0.0, -1.0, 0.5), upper=(1.5, 1.0, 2.5))
    print("ready", flush=True)
    # Large enough that the write takes a while, so it is killed in the middle of it.
    write_checkpoint(sys.argv[1], mesh, 2, 0.2, data={"big": np.random.rand(60_000_000)})
""")


def test_a_writer_killed_while_writing_leaves_the_previous_checkpoint(mesh, tmp_path):
    if mesh.comm.size > 1:
        pytest.skip("one writer process")
    write_checkpoint(str(tmp_path), mesh, 1, 0.1, vertex={"u": vertex_values(mesh.coordinates)})
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    deadline = time.time() + 120
    while not any(name.endswith(".tmp") for name in os.listdir(tmp_path)):
        assert time.time() < deadline and proc.poll() is None, "the writer never started"
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    ck = read_checkpoint(str(tmp_path), mesh)
    assert (ck.step, ck.time) == (1, 0.1)
    np.testing.assert_array_equal(ck.vertex["u"], vertex_values(mesh.coordinates))
