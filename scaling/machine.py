"""What the benchmarks record about the machine while they run (imported by the scripts of
this directory, which Python puts on sys.path)."""

import os
import time

import numpy as np


class CPUWindow:
    """Share of the machine's CPU time other processes used over a window: busy time of all
    CPUs (/proc/stat) minus this job's CPU time (all ranks), over wall time x CPUs
    (0: idle apart from us, 1: all CPUs busy)."""

    def __init__(self, comm):
        self.comm = comm
        self.start = self._sample()

    def _sample(self):
        try:
            with open("/proc/stat") as f:
                fields = [int(v) for v in f.readline().split()[1:]]
            busy = (sum(fields) - fields[3] - fields[4]) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError):
            busy = float("nan")
        own = self.comm.allreduce(time.process_time())
        return np.array([time.perf_counter(), busy, own])

    def share(self):
        """Others' CPU share since construction."""
        wall, busy, own = self._sample() - self.start
        return float(max(busy - own, 0.0) / (wall * (os.cpu_count() or 1)))


def openblas_core():
    """The kernel set OpenBLAS uses in this process (e.g. "SkylakeX"; run/env.sh names it
    from the CPU flags, since on virtual machines with a generic CPU model OpenBLAS's own
    choice is its SSE3 fallback "Prescott"), or None if OpenBLAS is not loaded."""
    import ctypes
    try:
        lib = ctypes.CDLL("libopenblas.so.0", mode=os.RTLD_NOLOAD)
        name = lib.openblas_get_corename
    except (OSError, AttributeError):
        return None
    name.restype = ctypes.c_char_p
    return name().decode()


def dgemm_gflops(n=1000, repeats=5):
    """The machine's dense floating-point speed now, as the benchmarks see it: the best of
    ``repeats`` n x n numpy matrix products (OpenBLAS, with the threads run/env.sh sets),
    in GFlop/s.  On a virtual machine the same code's timings can move by up to 2x over
    hours; recording this beside them says which speed they were taken at."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n))
    b = rng.standard_normal((n, n))
    a @ b  # warm-up
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2.0 * n ** 3 / best / 1e9
