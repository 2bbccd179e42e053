"""Single-cell (0D) mode (plexem.experiments.single_cell, run/single_cell.opts): two paced
beats, restitution, contraction, the temperature trend, and bad input.

Closed forms used below (docs/model.md "Electrophysiology"): while v > v_n = 1 the recovery
variable obeys dn/dt = R(n)/tau_n = (1/E - n)/tau_n with E = 1 - e^-L, and while v <= 1
dn/dt = -n/tau_n; both are linear, so the n at the end of each phase follows from the
crossing times alone.  xi relaxes within tau_xi (< 1 ms) to K1 xi^2 = K2 n (1 + n).
"""

import csv
import math

import numpy as np
import pytest
from helpers import petsc_options, run_plexem, summary

from plexem import options
from plexem.experiments import single_cell
from plexem.physics.activation import ACTIVATION
from plexem.physics.karma import KARMA

OPTS = "run/single_cell.opts"
E = 1.0 - math.exp(-0.9)  # 1 - e^-L
K1, K2, G0 = 3.5, 0.035, 0.9
DT = 0.01  # run/single_cell.opts: RK4 at a fixed step of 0.01 ms
S1_S2 = ((1.0, 3.0, 2.0), (330.0, 332.0, 2.0))  # (start, end, amplitude), run/single_cell.opts


def tau_n(t):
    return 250.0 * 1.5 ** (-(t - 37.0) / 10.0)


def reference_cell(temperature, h, t_end, pulses=S1_S2):
    """The cell integrated here, independently of plexem: classical RK4 at the fixed step h
    on the formulas of docs/model.md with the paper's constants as literals.  Returns the
    upward and downward crossing times of v = 1 (linearly interpolated), max v, max n."""
    tv = 2.5 / (1.0 + 0.008 * (temperature - 37.0))
    tn = tau_n(temperature)
    tx = 0.5 * 3.9 ** (-(temperature - 37.0) / 10.0)

    def rates(t, v, n, xi):
        stim = sum(a for t0, t1, a in pulses if t0 <= t < t1)
        dv = (-v + (1.5415 - n ** 9) * (1.0 - math.tanh(v - 3.0)) * v * v / 2.0) / tv + stim
        dn = ((1.0 - E * n) / E if v > 1.0 else -n) / tn
        return dv, dn, (K1 * xi * xi / (1.0 + n) - K2 * n) / tx

    v = n = xi = 0.0
    vmax = nmax = 0.0
    ups, downs = [], []
    for i in range(int(round(t_end / h))):
        t = i * h
        a = rates(t, v, n, xi)
        b = rates(t + h / 2, v + h / 2 * a[0], n + h / 2 * a[1], xi + h / 2 * a[2])
        c = rates(t + h / 2, v + h / 2 * b[0], n + h / 2 * b[1], xi + h / 2 * b[2])
        d = rates(t + h, v + h * c[0], n + h * c[1], xi + h * c[2])
        new = v + h / 6 * (a[0] + 2 * b[0] + 2 * c[0] + d[0])
        n += h / 6 * (a[1] + 2 * b[1] + 2 * c[1] + d[1])
        xi += h / 6 * (a[2] + 2 * b[2] + 2 * c[2] + d[2])
        if (v <= 1.0 < new) or (v > 1.0 >= new):
            (ups if new > v else downs).append(t + (1.0 - v) / (new - v) * h)
        v = new
        vmax, nmax = max(vmax, v), max(nmax, n)
    return ups, downs, vmax, nmax


def assert_matches_reference(res, temperature, dt, h, ups, downs, vmax, nmax):
    """Both integrators resolve the discontinuities (the pulse edges, the switch of g at
    v = v_n = 1) to within one of their steps: a crossing time is off by at most dt + h;
    one step more or less of stimulus moves v by at most amplitude (dt + h) and n by
    (dt + h) times the jump of dn/dt at v = 1, R(n)/tau_n + n/tau_n = 1/(E tau_n).  That
    error in n moves the end of the action potential, where n grows at
    (1/E - n_max)/tau_n, by (dt + h) / (1 - E n_max): the APDs' tolerance."""
    step = dt + h
    assert res["upstroke_times_ms"] == pytest.approx(ups, abs=step)
    assert res["repolarisation_times_ms"] == pytest.approx(downs, abs=step)
    apd_tol = step / (1.0 - E * nmax) + step
    assert res["apd_ms"] == pytest.approx(np.subtract(downs, ups), abs=apd_tol)
    assert res["v_max"] == pytest.approx(vmax, abs=2.0 * step)
    assert res["n_max"] == pytest.approx(nmax, abs=step / (E * tau_n(temperature)))


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """The default run (37 degC) plus 33 and 41 degC, in one process (about 3 x 2 s)."""
    out = tmp_path_factory.mktemp("single_cell")
    r = run_plexem(["-options_file", OPTS, "-output_dir", str(out),
                    "-single_cell_temperatures", "33,37,41"])
    assert r.returncode == 0, r.stderr
    return out, summary(out)


def _fails(args, *needles):
    r = run_plexem(["-options_file", OPTS, *args])
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    for n in needles:
        assert n in r.stderr, r.stderr
    return r


def test_two_beats_two_apds(sweep):
    _, s = sweep
    assert s["temperature"] == 37.0
    assert s["beats"] == 2 and s["incomplete_beats"] == 0
    assert len(s["apd_ms"]) == 2 and s["v_min"] > -1.0
    assert s["v_max_per_beat"][0] == s["v_max"]  # the first beat's overshoot is the highest
    assert max(s["n_max_per_beat"]) == s["n_max"]


@pytest.mark.parametrize("temperature", ["33", "37", "41"])
def test_beats_match_an_independent_integration(sweep, temperature):
    """Upstroke and repolarisation times, APDs and peaks of both beats against RK4 written
    in the test at half plexem's step (tolerances: assert_matches_reference)."""
    _, s = sweep
    res = s["by_temperature"][temperature]
    assert len(res["apd_ms"]) == 2
    assert_matches_reference(res, float(temperature), DT, DT / 2,
                             *reference_cell(float(temperature), DT / 2, 660.0))


def test_second_beat_is_shortened_by_restitution(sweep):
    """The second APD is far shorter than the first: with the paper's constants and S2 at
    330 ms, APD1 = 234 ms, so the diastolic interval before S2 is only ~95 ms, far shorter
    than tau_n = 250 ms; S2 finds n ~ 0.70 instead of 0, and the AP ends when n reaches the
    same level (~1.024) as in beat 1, so APD2 ~ 100 ms (Karma's restitution, by design of
    R(n)).  Check that this is exactly what the n equation predicts from the crossing
    times."""
    _, s = sweep
    (up1, up2), (down1, down2) = s["upstroke_times_ms"], s["repolarisation_times_ms"]
    assert s["apd_ms"] == pytest.approx([down1 - up1, down2 - up2], rel=1e-12)
    n1, n2 = s["n_max_per_beat"]
    tn = tau_n(37.0)
    # every AP ends at the same n: the level where f(v, n) loses its excited fixed point
    assert n2 == pytest.approx(n1, abs=1e-4)
    # beat 1 starts from n = 0
    assert s["apd_ms"][0] == pytest.approx(tn * math.log(1.0 / (1.0 - E * n1)), abs=0.05)
    # n decays over the diastolic interval, then grows towards 1/E again
    n_up2 = n1 * math.exp(-(up2 - down1) / tn)
    assert 0.6 < n_up2 < 0.8
    assert s["apd_ms"][1] == pytest.approx(tn * math.log((1 / E - n_up2) / (1 / E - n2)),
                                           abs=0.05)
    assert s["apd_ms"][1] < 0.5 * s["apd_ms"][0]


def test_recovered_cell_repeats_its_action_potential(tmp_path):
    """With S2 after a long recovery (1500 ms, n back to ~0.01) the second APD is close to
    the first, and shorter (n has not quite returned to 0); both as the independent RK4
    says (dt 0.05 ms to keep it fast)."""
    dt = 0.05
    r = run_plexem(["-options_file", OPTS, "-output_dir", str(tmp_path), "-s2_start", "1500",
                    "-cell_ts_max_time", "1800", "-cell_ts_dt", str(dt)])
    assert r.returncode == 0, r.stderr
    s = summary(tmp_path)
    pulses = (S1_S2[0], (1500.0, 1502.0, 2.0))
    ups, downs, vmax, nmax = reference_cell(37.0, dt / 2, 1800.0, pulses)
    assert_matches_reference(s, 37.0, dt, dt / 2, ups, downs, vmax, nmax)
    apd1, apd2 = s["apd_ms"]
    assert 0.0 < apd1 - apd2 < 0.02 * apd1, (apd1, apd2)


def test_returns_to_rest(sweep):
    out, s = sweep
    end = s["final_state"]
    assert end["t"] == pytest.approx(660.0)
    assert abs(end["v"]) < 1e-6
    # after the last AP, n decays as n_max exp(-(t - t_down)/tau_n), towards 0
    down2 = s["repolarisation_times_ms"][1]
    expect_n = s["n_max_per_beat"][1] * math.exp(-(660.0 - down2) / tau_n(37.0))
    assert end["n"] == pytest.approx(expect_n, rel=1e-3)
    # xi follows n quasi-statically (tau_xi = 0.5 ms)
    assert end["xi"] == pytest.approx(-math.sqrt(K2 * end["n"] * (1 + end["n"]) / K1),
                                      rel=1e-2)
    with open(out / "single_cell.csv") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t_ms"]) for r in rows])
    late = t > down2 + 20.0
    for key in ("v", "n"):
        x = np.array([float(r[key]) for r in rows])[late]
        assert np.all(np.diff(x) <= 0.0), key
        assert np.all(x >= 0.0), key
    xi = np.array([float(r["xi"]) for r in rows])[late]
    assert np.all(np.diff(xi) >= 0.0) and np.all(xi < 0.0)  # relaxing towards 0 from below


def test_contraction(sweep):
    _, s = sweep
    assert s["xi_min"] < 0.0  # contraction: xi < 0, driven by -K2 n
    assert s["xi_max"] <= 0.0
    assert s["gamma_f_min"] == pytest.approx(G0 * s["xi_min"], rel=1e-12)
    # the deepest contraction is the quasi-steady xi at the peak of n, at the end of the AP
    n = s["n_max"]
    assert s["xi_min"] == pytest.approx(-math.sqrt(K2 * n * (1 + n) / K1), rel=1e-2)
    for k in range(2):
        assert s["time_of_xi_min_per_beat_ms"][k] == pytest.approx(
            s["repolarisation_times_ms"][k], abs=2.0)
    assert s["gamma_n_min"] == pytest.approx(5 * G0 * s["xi_min"], rel=1e-12)
    assert s["gamma_s_max"] > 1.0  # over 100% sheet stretch at peak (docs/model.md)


def test_temperature_trend(sweep):
    """First beat: APD falls with T (tau_n shortens, Q10 = 1.5): APD(33) > APD(37) > APD(41),
    roughly in proportion to tau_n.  Second beat (S2 at 330 ms): the order reverses.  A
    colder first AP is longer, leaves a shorter diastolic interval and more residual n, and
    the restitution in R(n) shortens the premature AP more than the slower tau_n lengthens
    it; this is the model's restitution, not a numerical effect (test above)."""
    _, s = sweep
    by_t = s["by_temperature"]
    assert set(by_t) == {"33", "37", "41"}
    assert by_t["37"]["apd_ms"] == s["apd_ms"]
    first = [by_t[k]["apd_ms"][0] for k in ("33", "37", "41")]
    second = [by_t[k]["apd_ms"][1] for k in ("33", "37", "41")]
    assert first[0] > first[1] > first[2], first
    # beat 1 starts from n = 0 and ends at n_max: APD1 = tau_n ln(1 / (1 - E n_max))
    for key, apd in zip(("33", "37", "41"), first):
        expect = tau_n(float(key)) * math.log(1.0 / (1.0 - E * by_t[key]["n_max_per_beat"][0]))
        assert apd == pytest.approx(expect, abs=0.05), key
    assert second[0] < second[1] < second[2], second
    for key in ("33", "41"):
        assert len(by_t[key]["apd_ms"]) == 2 and by_t[key]["xi_min"] < 0
        # peaks hardly depend on T: n ends every AP at ~1.02, xi follows n
        assert by_t[key]["n_max"] == pytest.approx(s["n_max"], rel=0.01)
        assert by_t[key]["v_max"] == pytest.approx(s["v_max"], rel=0.01)


def test_output_files(sweep):
    out, s = sweep
    for name in ("single_cell.png", "single_cell_temperatures.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("single_cell.csv", "single_cell_T33.csv", "single_cell_T41.csv"):
        with open(out / name) as fh:
            assert fh.readline().strip() == "t_ms,v,n,xi,gamma_f,gamma_s,gamma_n"
    assert s["files"]["temperatures_png"] == "single_cell_temperatures.png"
    assert s["ts"]["ts_type"] == "rk" and s["ts"]["dt"] == 0.01


def test_two_ranks_same_as_one(sweep, tmp_path):
    """Rank 0 integrates, the other waits; the interface -temperature T gives the sweep's."""
    r = run_plexem(["-options_file", OPTS, "-output_dir", str(tmp_path), "-temperature", "41",
                    "-cell_ts_max_time", "250"], ranks=2)
    assert r.returncode == 0, r.stderr
    s2 = summary(tmp_path)
    assert s2["ranks"] == 2 and s2["temperature"] == 41.0
    assert s2["apd_ms"] == pytest.approx(sweep[1]["by_temperature"]["41"]["apd_ms"][:1],
                                         rel=1e-12)


def test_negative_duration_is_an_error():
    _fails(["-s1_duration", "-2"], "-s1_duration", "positive")


def test_unknown_karma_option_is_an_error():
    _fails(["-karma_tau_x", "3"], "-karma_tau_x", "tau_n0")


def test_unknown_activation_option_is_an_error():
    _fails(["-activation_K3", "3"], "-activation_K3", "K2")


def test_read_parameters():
    with petsc_options(karma_tau_n0=300, activation_K2=0.05):
        k = single_cell.read_parameters(KARMA)
        a = single_cell.read_parameters(ACTIVATION)
    assert k["tau_n0"] == 300.0 and a["K2"] == 0.05
    assert k["vs"] == 1.5415 and a["tau_xi0"] == 0.5
    with petsc_options(karma_tau_v0=-1):
        with pytest.raises(options.OptionError, match="-karma_tau_v0"):
            single_cell.read_parameters(KARMA)


def test_crossings_are_interpolated():
    t = np.arange(0.0, 10.0, 1.0)
    v = np.array([0.0, 0.5, 1.5, 2.0, 2.0, 1.25, 0.75, 0.0, 1.0, 1.0])
    up, down = single_cell.crossings(t, v, 1.0)
    assert np.allclose(up, [1.5])  # 0.5 -> 1.5 crosses 1 half way; v = 1 is not above
    assert np.allclose(down, [5.5])  # 1.25 -> 0.75 half way
    assert single_cell.beats(t, v, 1.0) == [(1.5, 5.5)]
