"""Single-cell (0D) thermo-electric Karma model with cell shortening (paper Figure 1).

The reaction laws of the tissue model (plexem.physics.cell_model.KARMA_ACTIVATION) at one
point, integrated by plexem.solvers.single_cell (a PETSc TS of prefix -cell_):

    dv/dt  = f(v, n) / tau_v(T) + I_ext(t)
    dn/dt  = g(v, n) / tau_n(T)
    dxi/dt = l(xi, n) / tau_xi(T),      v = n = xi = 0 at t = 0 (the resting state)
with I_ext the sum of the pulses of -stimuli (plexem.solvers.stimulus; a pulse's region is
meaningless in 0D and ignored: every pulse acts on the cell).

Options (besides the stimuli and the -cell_ts_* options of the TS):
  -temperature T                 degC, default 37 (= T0: all thermal factors 1)
  -single_cell_temperatures a,b  also run these temperatures (Figure 1 bottom) and report
                                 them under "by_temperature" in summary.json
  -single_cell_threshold 1       the v level of the APD (default v_n = 1)
  -single_cell_csv_stride 10     every how many steps a CSV row is written
  -karma_<name>, -activation_<name>   the model constants (plexem.physics.karma.KARMA,
                                 plexem.physics.activation.ACTIVATION; paper defaults)

The time integrator's defaults and why (classical RK4, fixed step 0.01 ms) are in
plexem.solvers.single_cell; the options file or command line override them.  At
dt = 0.01 ms the APDs agree with a ten times smaller step to about 1e-3 ms; v_max, a brief
spike sampled at the steps, moves by about 1e-3 with dt.

Observables per run: APD per beat at v = threshold (time from an upward crossing to the
next downward one, each crossing time linearly interpolated within its step), the peaks
of v and n and the minima of xi and gamma_f = g0 xi per beat and over the run, and the
final state.  Files: summary.json, single_cell.csv (time series), single_cell.png (v, n on
the left axis, xi, gamma_f on the right: the paper's Figure 1 top); with
-single_cell_temperatures also single_cell_T<T>.csv per temperature and
single_cell_temperatures.png (the second cycle of v, n and gamma_f per temperature, the
paper's Figure 1 bottom).

The integration is serial and cheap: with several ranks, rank 0 integrates and the other
ranks wait for its summary (every rank reads and checks the same options, so input errors
are reported collectively).
"""

import pathlib

import numpy as np

from plexem import options
from plexem.io.summary import write_summary, write_text_atomic
from plexem.physics import activation, karma
from plexem.physics.cell_model import KARMA_ACTIVATION
from plexem.solvers import single_cell as cell_solver
from plexem.solvers.stimulus import pulses_from_options

MODEL = KARMA_ACTIVATION
# Parameters that must be positive for the model to make sense (time scales, Q10 bases).
POSITIVE = {"tau_v0", "tau_n0", "mu", "tau_xi0", "mut"}


# ----------------------------------------------------------------------------- options


def _check_known(pset):
    """Options -<prefix>X with X not a parameter of ``pset`` are an error listing the known
    names (found now, not only by the unused-options check at the end of the run)."""
    known = {n.lower() for n in pset.names}
    for name in options.PETSc.Options().getAll():
        low = name.lower()
        if low.startswith(pset.prefix) and low[len(pset.prefix):] not in known:
            raise options.OptionError(f"-{name}: unknown parameter (known -{pset.prefix}"
                                      f"<name>: {', '.join(pset.names)})")


def read_parameters(pset):
    """{name: value} of every parameter of ``pset`` from -<prefix><name> (paper defaults)."""
    _check_known(pset)
    return {n: options.get_real(pset.prefix + n, d, positive=n in POSITIVE)
            for n, d in pset.defaults.items()}


def _temperature_key(t):
    return f"{t:g}"


def read_temperatures():
    """(T of the main run, list of the extra temperatures of -single_cell_temperatures)."""
    main = options.get_real("temperature", 37.0)
    extra = options.get_real_list("single_cell_temperatures") or []
    out = []
    for t in extra:
        if all(_temperature_key(t) != _temperature_key(s) for s in out):
            out.append(t)
    return main, out


def _check_temperature(t, kk, ka):
    """tau_v(T) must be positive: 1 + beta (T - T0) > 0."""
    if not 1.0 + kk[karma.I_BETA] * (t - kk[karma.I_T0]) > 0.0:
        raise options.OptionError(f"temperature {t:g} degC: 1 + beta (T - T0) <= 0, tau_v(T) "
                                  f"would not be positive (-temperature, -karma_beta)")
    for name, t0 in (("karma", kk[karma.I_T0]), ("activation", ka[activation.I_T0])):
        if abs(t - t0) > 10.0:
            print(f"[single_cell] note: T = {t:g} degC is more than 10 degC from "
                  f"-{name}_T0 = {t0:g}, outside the range of the Q10 laws", flush=True)


def integrate(temperature, kk, ka, pulses):
    """Integrate the cell from rest at ``temperature``; returns (t, state (n x 3), info)."""
    return cell_solver.integrate(MODEL, temperature, (kk, ka), pulses)


# ----------------------------------------------------------------------------- observables


def crossings(t, v, threshold):
    """(upward, downward) crossing times of v = threshold, linearly interpolated.

    Upward: v[i] <= thr < v[i+1] (H(v - thr) switches on); downward: v[i] > thr >= v[i+1].
    """
    a, b = v[:-1], v[1:]
    up = np.nonzero((a <= threshold) & (b > threshold))[0]
    down = np.nonzero((a > threshold) & (b <= threshold))[0]

    def interp(i):
        return t[i] + (threshold - v[i]) / (v[i + 1] - v[i]) * (t[i + 1] - t[i])

    return interp(up), interp(down)


def beats(t, v, threshold):
    """[(upstroke time, repolarisation time or None)] per beat."""
    up, down = crossings(t, v, threshold)
    out = []
    for k, tu in enumerate(up):
        nxt = up[k + 1] if k + 1 < len(up) else np.inf
        later = down[(down > tu) & (down <= nxt)]
        out.append((float(tu), float(later[0]) if len(later) else None))
    return out


def observables(t, state, ka, threshold):
    """The summary entries of one run (lists per beat and extremes over the run)."""
    v, n, xi = state[:, 0], state[:, 1], state[:, 2]
    gf, gs, gn = activation.active_strains_numpy(xi, ka)
    bt = beats(t, v, threshold)
    complete = [(a, b) for a, b in bt if b is not None]
    per_beat = {"v_max_per_beat": [], "n_max_per_beat": [], "xi_min_per_beat": [],
                "gamma_f_min_per_beat": [], "time_of_xi_min_per_beat_ms": []}
    for k, (tu, _) in enumerate(bt):
        t_end = bt[k + 1][0] if k + 1 < len(bt) else np.inf
        w = (t >= tu) & (t < t_end)
        if k == 0:
            w |= t < tu  # the resting part before the first beat belongs to it
        per_beat["v_max_per_beat"].append(float(v[w].max()))
        per_beat["n_max_per_beat"].append(float(n[w].max()))
        per_beat["xi_min_per_beat"].append(float(xi[w].min()))
        per_beat["gamma_f_min_per_beat"].append(float(gf[w].min()))
        per_beat["time_of_xi_min_per_beat_ms"].append(float(t[w][np.argmin(xi[w])]))
    out = {
        "apd_ms": [b - a for a, b in complete],
        "beats": len(complete),
        "incomplete_beats": len(bt) - len(complete),
        "upstroke_times_ms": [a for a, _ in bt],
        "repolarisation_times_ms": [b for _, b in complete],
        "threshold": threshold,
        "v_max": float(v.max()), "v_min": float(v.min()),
        "n_max": float(n.max()), "xi_min": float(xi.min()), "xi_max": float(xi.max()),
        "gamma_f_min": float(gf.min()), "gamma_n_min": float(gn.min()),
        "gamma_s_max": float(gs.max()),
        "final_state": {"t": float(t[-1]), "v": float(v[-1]), "n": float(n[-1]),
                        "xi": float(xi[-1])},
    }
    out.update(per_beat)
    return out


# ----------------------------------------------------------------------------- output


def write_csv(path, t, state, ka, stride):
    gf, gs, gn = activation.active_strains_numpy(state[:, 2], ka)
    idx = np.arange(0, len(t), stride)
    if idx[-1] != len(t) - 1:
        idx = np.append(idx, len(t) - 1)
    cols = np.column_stack([t, state, gf, gs, gn])[idx]
    lines = ["t_ms,v,n,xi,gamma_f,gamma_s,gamma_n"]
    lines += [",".join(f"{x:.10g}" for x in row) for row in cols]
    write_text_atomic(path, "\n".join(lines) + "\n")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_kinetics(path, t, state, ka, temperature):
    """Figure 1 top: v, n (left axis), xi, gamma_f (right axis) against time."""
    plt = _pyplot()
    gf = activation.active_strains_numpy(state[:, 2], ka)[0]
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.plot(t, state[:, 0], color="tab:blue", label="v")
    ax.plot(t, state[:, 1], color="tab:orange", label="n")
    ax.set_xlabel("t [ms]")
    ax.set_ylabel("v, n [-]")
    ax.set_xlim(t[0], t[-1])
    right = ax.twinx()
    right.plot(t, state[:, 2], color="tab:green", label=r"$\xi$")
    right.plot(t, gf, color="tab:red", ls="--", label=r"$\gamma_f$")
    right.set_ylabel(r"$\xi$, $\gamma_f$ [-]")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = right.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper right")
    ax.set_title(f"single cell, T = {temperature:g} degC")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_temperatures(path, runs, ka, cycle_start):
    """Figure 1 bottom: v, n and gamma_f of the second cycle per temperature."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    cmap = plt.get_cmap("coolwarm")
    temps = sorted(runs)
    span = (max(temps) - min(temps)) or 1.0
    for temp in temps:
        t, state = runs[temp]
        w = t >= cycle_start
        tc = t[w] - cycle_start
        gf = activation.active_strains_numpy(state[w, 2], ka)[0]
        color = cmap((temp - min(temps)) / span)
        for ax, y in zip(axes, (state[w, 0], state[w, 1], gf)):
            ax.plot(tc, y, color=color, label=f"{temp:g} °C")
    for ax, name in zip(axes, ("v", "n", r"$\gamma_f$")):
        ax.set_xlabel(f"t - {cycle_start:g} [ms]")
        ax.set_ylabel(name)
        ax.set_title(f"{name}, second cycle")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ----------------------------------------------------------------------------- run


def run(output_dir, comm):
    kvals = read_parameters(karma.KARMA)
    avals = read_parameters(activation.ACTIVATION)
    kk, ka = karma.KARMA.array(kvals), activation.ACTIVATION.array(avals)
    temperature, temperatures = read_temperatures()
    threshold = options.get_real("single_cell_threshold", kvals["vn"])
    stride = options.get_int("single_cell_csv_stride", 10, minimum=1)
    pulses = pulses_from_options()
    for t in [temperature, *temperatures]:
        _check_temperature(t, kk, ka)
    ts = cell_solver.make_ts()  # every rank reads (and checks) the TS options
    ts.destroy()
    for p in pulses:
        if p.region != "all":
            if comm.rank == 0:
                print(f"[single_cell] note: {p.name}'s region ({p.region}) is ignored in 0D",
                      flush=True)
    if not pulses and comm.rank == 0:
        print("[single_cell] note: no -stimuli: the cell stays at rest", flush=True)

    options.check_before_solve(comm)
    summary = error = None
    if comm.rank == 0:
        try:
            summary = _solve_all(output_dir, comm, kk, ka, kvals, avals, temperature,
                                 temperatures, threshold, stride, pulses)
        except options.OptionError as exc:  # the -cell_ options' check after a first step
            error = str(exc)
    summary, error = comm.bcast((summary, error))
    if error:
        raise options.OptionError(error)
    write_summary(output_dir, summary, comm)
    return summary


def _solve_all(output_dir, comm, kk, ka, kvals, avals, temperature, temperatures, threshold,
               stride, pulses):
    out = pathlib.Path(output_dir)
    runs, results = {}, {}
    info = None
    for temp in [temperature, *temperatures]:
        key = _temperature_key(temp)
        if key in results:
            continue
        t, state, info = integrate(temp, kk, ka, pulses)
        runs[key] = (t, state)
        res = observables(t, state, ka, threshold)
        res.update(temperature=temp, tau_v_ms=float(karma.tau_v(temp, kk)),
                   tau_n_ms=float(karma.tau_n(temp, kk)),
                   tau_xi_ms=float(activation.tau_xi(temp, ka)))
        results[key] = res
        apd = ", ".join(f"{a:.2f}" for a in res["apd_ms"]) or "none"
        print(f"[single_cell] T = {temp:g} degC: APD [ms] {apd}; v_max {res['v_max']:.4f}, "
              f"n_max {res['n_max']:.4f}, xi_min {res['xi_min']:.5f}, gamma_f_min "
              f"{res['gamma_f_min']:.5f}", flush=True)
    main_key = _temperature_key(temperature)
    t, state = runs[main_key]
    files = {"csv": "single_cell.csv", "png": "single_cell.png"}
    write_csv(out / files["csv"], t, state, ka, stride)
    plot_kinetics(out / files["png"], t, state, ka, temperature)
    summary = {"experiment": "single_cell", "ranks": comm.size, **results[main_key],
               "ts": info, "stimuli": [p.describe() for p in pulses],
               "karma": kvals, "activation": avals}
    if temperatures:
        starts = sorted(p.start for p in pulses)
        cycle_start = starts[1] if len(starts) > 1 else 0.0
        by_t = {}
        for temp in temperatures:
            key = _temperature_key(temp)
            name = f"single_cell_T{key}.csv"
            write_csv(out / name, *runs[key], ka, stride)
            by_t[key] = dict(results[key])
            by_t[key]["csv"] = name
        files["temperatures_png"] = "single_cell_temperatures.png"
        plot_temperatures(out / files["temperatures_png"],
                          {s: runs[_temperature_key(s)] for s in temperatures}, ka, cycle_start)
        summary["by_temperature"] = by_t
        summary["second_cycle_start_ms"] = cycle_start
    summary["files"] = files
    return summary
