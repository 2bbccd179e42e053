"""External stimuli I_ext(x, t): any number of rectangular pulses, each on a region.

Options (for each name in ``-stimuli s1,s2,...``):
  -s1_amplitude A      (dimensionless rate added to dv/dt; default 2)
  -s1_start t0 -s1_duration d   (ms; on for t0 <= t < t0 + d)
  -s1_region all|box|ball|label|octant
  -s1_box x0,x1,y0,y1,z0,z1     (box: closed intervals, cm)
  -s1_center x,y,z -s1_radius r (ball)
  -s1_label NAME                (the closure of the faces of a boundary label)
  -s1_octant sx,sy,sz           (octant of the mesh's bounding box: each - or + for the
                                 lower or upper half along that axis)
A region that holds no node of the mesh is an error (the stimulus would do nothing).
"""

import numpy as np

from plexem import options

REGIONS = ("all", "box", "ball", "label", "octant")


class Pulse:
    """One pulse: amplitude on [start, start + duration) on a nodal mask."""

    def __init__(self, name, amplitude, start, duration, region="all", box=None, center=None,
                 radius=None, label=None, octant=None):
        if duration <= 0:
            raise options.OptionError(f"-{name}_duration must be positive, got {duration}")
        if region not in REGIONS:
            raise options.OptionError(f"-{name}_region: '{region}' is not one of "
                                      f"{', '.join(REGIONS)}")
        self.name, self.amplitude, self.start, self.duration = name, amplitude, start, duration
        self.region, self.box, self.center, self.radius = region, box, center, radius
        self.label, self.octant = label, octant

    def active(self, t):
        return self.start <= t < self.start + self.duration

    def mask(self, mesh):
        """Boolean mask over the mesh's local vertices (checked non-empty globally)."""
        x = mesh.coordinates
        tol = 1e-12 * max(1.0, float(np.abs(x).max()) if len(x) else 1.0)
        if self.region == "all":
            m = np.ones(len(x), dtype=bool)
        elif self.region == "box":
            b = np.asarray(self.box, dtype=float).reshape(3, 2)
            m = np.all((x >= b[:, 0] - tol) & (x <= b[:, 1] + tol), axis=1)
        elif self.region == "ball":
            m = np.linalg.norm(x - np.asarray(self.center, dtype=float), axis=1) \
                <= self.radius + tol
        elif self.region == "label":
            from plexem.petsc.plex import stratum

            mesh.require_label(self.label, f"-{self.name}_label")
            m = np.zeros(len(x), dtype=bool)
            for p in stratum(mesh.dm, self.label):
                cl = mesh.dm.getTransitiveClosure(int(p))[0]
                v = cl[(cl >= mesh.vstart) & (cl < mesh.vend)] - mesh.vstart
                m[v] = True
        else:
            lo, hi = mesh.bounding_box()
            mid = (lo + hi) / 2
            m = np.ones(len(x), dtype=bool)
            for d, s in enumerate(self.octant):
                m &= (x[:, d] <= mid[d] + tol) if s == "-" else (x[:, d] >= mid[d] - tol)
        if mesh.comm.allreduce(int(m.sum())) == 0:
            raise options.OptionError(f"stimulus {self.name}: its {self.region} region "
                                      f"contains no node of the mesh ({self.describe()})")
        return m

    def describe(self):
        where = {"all": "everywhere", "box": f"box {self.box}",
                 "ball": f"ball at {self.center} radius {self.radius}",
                 "label": f"label {self.label}", "octant": f"octant {self.octant}"}
        return (f"{self.name}: amplitude {self.amplitude:g} for {self.duration:g} ms from "
                f"t = {self.start:g} ms, {where[self.region]}")


def pulses_from_options(default_names=""):
    """The pulses named by -stimuli (each configured by its -NAME_* options)."""
    names = [n for n in options.get_string("stimuli", default_names).split(",") if n]
    out = []
    for n in names:
        region = options.get_string(f"{n}_region", "all", choices=REGIONS)
        kw = {}
        if region == "box":
            kw["box"] = options.get_real_list(f"{n}_box", length=6)
            if kw["box"] is None:
                raise options.OptionError(f"-{n}_region box needs -{n}_box x0,x1,y0,y1,z0,z1")
        elif region == "ball":
            kw["center"] = options.get_real_list(f"{n}_center", length=3)
            kw["radius"] = options.get_real(f"{n}_radius", positive=True)
            if kw["center"] is None or kw["radius"] is None:
                raise options.OptionError(f"-{n}_region ball needs -{n}_center and -{n}_radius")
        elif region == "label":
            kw["label"] = options.get_string(f"{n}_label")
            if not kw["label"]:
                raise options.OptionError(f"-{n}_region label needs -{n}_label NAME")
        elif region == "octant":
            octant = options.get_string(f"{n}_octant", "-,-,-").split(",")
            if len(octant) != 3 or any(s not in "-+" or not s for s in octant):
                raise options.OptionError(f"-{n}_octant: expected three signs like -,-,-")
            kw["octant"] = octant
        out.append(Pulse(n, options.get_real(f"{n}_amplitude", 2.0),
                         options.get_real(f"{n}_start", 0.0, nonnegative=True),
                         options.get_real(f"{n}_duration", 2.0, positive=True), region, **kw))
    return out
