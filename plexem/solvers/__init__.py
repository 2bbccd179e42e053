"""Solvers: each composes physics kernels with fem assembly and owns its PETSc objects
under an options prefix; none of them writes files."""
