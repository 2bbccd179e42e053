"""Pointwise laws as numba functions of numbers and small arrays (no PETSc, no mesh)."""
