"""Test set-up: PETSc is initialised once, without pytest's arguments, before any test
imports plexem's PETSc-using modules.  Tests run serially and under mpirun -n 2."""

import os
import sys

import pytest

import plexem  # noqa: F401  (configures numba's cache before numba is imported)
from plexem.petsc import init

init([sys.argv[0]])

from mpi4py import MPI  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def comm():
    return MPI.COMM_WORLD


@pytest.fixture
def shared_tmp(tmp_path):
    """A temporary directory that every rank agrees on (rank 0's tmp_path)."""
    return pathlib_bcast(tmp_path)


def pathlib_bcast(path):
    import pathlib

    return pathlib.Path(MPI.COMM_WORLD.bcast(str(path)))
