"""Named parameter sets: defaults, option names, and the constants arrays kernels read.

A model lists its parameters once, in order; kernels index the constants array with the
module-level positions (compile-time constants for numba), and experiments read every
value from the options database as ``-<prefix><name>`` (e.g. ``-karma_tau_v0``).
"""

import numpy as np


class ParameterSet:
    """Ordered (name, default, unit, description) entries with an index per name."""

    def __init__(self, prefix, entries):
        self.prefix = prefix
        self.entries = list(entries)
        self.names = [e[0] for e in self.entries]
        self.defaults = {e[0]: float(e[1]) for e in self.entries}
        self.index = {n: i for i, n in enumerate(self.names)}

    def values(self, overrides=None):
        """{name: value} from the defaults and ``overrides`` (unknown names are an error)."""
        out = dict(self.defaults)
        for k, v in (overrides or {}).items():
            if k not in out:
                raise KeyError(f"unknown {self.prefix}parameter '{k}' (known: "
                               f"{', '.join(self.names)})")
            out[k] = float(v)
        return out

    def array(self, values):
        return np.array([values[n] for n in self.names], dtype=np.float64)

    def describe(self):
        return "\n".join(f"-{self.prefix}{n} {d:g} [{u}]  {t}" for n, d, u, t in self.entries)
