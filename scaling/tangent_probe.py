"""The pointwise law's tangent chain (frame, law, stress, tangent) over 106,480 random F,
plexem's kirchhoff_tangent against the earlier p-innermost form kept here for comparison
(a probe; scaling/README.md, "Session 8").

    python scaling/tangent_probe.py
"""

import time

import numba
import numpy as np

from plexem.physics.hyperelasticity import (
    PAIRS,
    elastic_components,
    frame_matrix_of,
    kirchhoff_stress,
    kirchhoff_tangent,
    push_forward,
    scaled_frame,
)
from plexem.physics.materials import guccione, holzapfel_ogden


@numba.njit(cache=True, inline="always")
def tangent_p_innermost(W, E, FS, d2psi, M, U, H, DB, dG):
    """The tangent as plexem computed it before session 8: H_p and DB_p stored, then
    summed over p innermost."""
    active = 0
    for p in range(6):
        nz = False
        for q in range(6):
            if d2psi[p, q] != 0.0:
                nz = True
        if not nz:
            continue
        frame_matrix_of(d2psi[p], M)
        for j in range(3):
            for L in range(3):
                U[j, L] = M[j, 0] * E[0, L] + M[j, 1] * E[1, L] + M[j, 2] * E[2, L]
        for kc in range(3):
            for L in range(3):
                DB[active, kc, L] = 4.0 * (
                    W[0, kc] * U[0, L] + W[1, kc] * U[1, L] + W[2, kc] * U[2, L]
                )
        i = PAIRS[p, 0]
        j = PAIRS[p, 1]
        for r in range(3):
            for t in range(3):
                H[active, r, t] = 0.5 * (W[i, r] * W[j, t] + W[j, r] * W[i, t])
        active += 1
    for i in range(3):
        for m in range(i, 3):
            for kc in range(3):
                for L in range(3):
                    v = 0.0
                    for p in range(active):
                        v += H[p, i, m] * DB[p, kc, L]
                    if i == kc:
                        v += FS[m, L]
                    if m == kc:
                        v += FS[i, L]
                    dG[i, m, kc, L] = v
                    dG[m, i, kc, L] = v


def make(energy, new):
    @numba.njit(fastmath={"contract"})
    def run(Fs, frame, prm, out):
        g = np.ones(3)
        E = np.empty((3, 3))
        W = np.empty((3, 3))
        c = np.empty(6)
        dpsi = np.empty(6)
        d2 = np.empty((6, 6))
        P = np.empty((3, 3))
        T = np.empty((3, 3))
        G = np.empty((3, 3))
        FS = np.empty((3, 3))
        M = np.empty((3, 3))
        U = np.empty((3, 3))
        H = np.empty((6, 3, 3))
        DB = np.empty((6, 3, 3))
        dG = np.empty((3, 3, 3, 3))
        s = 0.0
        for n in range(Fs.shape[0]):
            scaled_frame(frame, g, E)
            push_forward(Fs[n], E, W)
            elastic_components(W, c)
            energy(c, prm, dpsi, d2)
            kirchhoff_stress(W, E, dpsi, P, T, G, FS)
            if new:
                kirchhoff_tangent(W, E, FS, d2, M, U, DB[0], dG)
            else:
                tangent_p_innermost(W, E, FS, d2, M, U, H, DB, dG)
            s += dG[0, 1, 2, 0]
            if n < out.shape[0]:
                out[n] = dG
        return s

    return run


rng = np.random.default_rng(0)
npts = 106480
Fs = np.eye(3) + 0.1 * rng.standard_normal((npts, 3, 3))
frame = np.eye(3)
for name, mod, prm in (
    ("guccione", guccione, np.array([2.0, 8.0, 2.0, 4.0])),
    ("HO", holzapfel_ogden, None),
):
    if prm is None:
        prm = np.array(list(mod.PARAMETERS.defaults.values()))
        if prm is None:
            continue
    old, new = make(mod.energy, False), make(mod.energy, True)
    o1 = np.zeros((50, 3, 3, 3, 3))
    o2 = np.zeros((50, 3, 3, 3, 3))
    old(Fs[:50], frame, prm, o1)
    new(Fs[:50], frame, prm, o2)
    print(name, "max diff", np.abs(o1 - o2).max(), "scale", np.abs(o1).max())
    for _ in range(4):
        for f, lab in ((old, "old"), (new, "new")):
            t = time.perf_counter()
            f(Fs, frame, prm, o1[:0])
            dt = time.perf_counter() - t
            print(name, lab, f"{dt * 1e3:.1f} ms, {dt / npts * 1e9:.0f} ns/pt")
