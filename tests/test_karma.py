"""The thermo-electric Karma model, the activation law and the temperature fields against
the formulas of docs/model.md ("Electrophysiology", "Active strain", "Temperature fields"),
written out again here with the math module and the paper's constants as literals."""

import math

import numpy as np
import pytest

from plexem.physics import activation, cell_model, karma, temperature
from plexem.physics.activation import ACTIVATION
from plexem.physics.karma import KARMA

# The paper's table (docs/model.md), independent of the ParameterSet defaults.
VSTAR, VN, VS, MU, TAU_V0, BETA, TAU_N0, L, M, T0 = 3.0, 1.0, 1.5415, 1.5, 2.5, 0.008, \
    250.0, 0.9, 9.0, 37.0
MUT, K0, K1, K2, TAU_XI0, G0 = 3.9, 5.0, 3.5, 0.035, 0.5, 0.9

KK = KARMA.array(KARMA.defaults)
KA = ACTIVATION.array(ACTIVATION.defaults)


def f_hand(v, n):
    return -v + (VS - n ** M) * (1.0 - math.tanh(v - VSTAR)) * v * v / 2.0


def r_hand(n):
    return (1.0 - (1.0 - math.exp(-L)) * n) / (1.0 - math.exp(-L))


def g_hand(v, n):
    h = 1.0 if v - VN > 0.0 else 0.0
    return r_hand(n) * h - (1.0 - h) * n


def l_hand(xi, n):
    return K1 * xi ** 2 / (1.0 + n) - K2 * n


def test_defaults_are_the_papers_table():
    expect_k = {"vstar": VSTAR, "vs": VS, "vn": VN, "tau_v0": TAU_V0, "tau_n0": TAU_N0,
                "beta": BETA, "mu": MU, "L": L, "M": M, "T0": T0}
    expect_a = {"K0": K0, "K1": K1, "K2": K2, "tau_xi0": TAU_XI0, "mut": MUT, "gamma0": G0,
                "T0": T0}
    assert KARMA.defaults == expect_k
    assert ACTIVATION.defaults == expect_a


@pytest.mark.parametrize("v,n", [(0.0, 0.0), (0.3, 0.1), (1.0, 0.5), (2.0, 0.5),
                                 (3.8, 0.2), (4.5, 1.02), (-0.5, 0.7), (5.0, 1.3)])
def test_reaction(v, n):
    assert karma.reaction(v, n, KK) == pytest.approx(f_hand(v, n), rel=1e-14, abs=1e-14)


def test_reaction_values_by_hand():
    # f(2, 0.5) = -2 + (1.5415 - 0.5^9)(1 - tanh(-1)) * 2
    assert karma.reaction(2.0, 0.5, KK) == pytest.approx(
        -2.0 + (1.5415 - 0.001953125) * (1.0 + math.tanh(1.0)) * 2.0, rel=1e-14)
    assert karma.reaction(0.0, 0.3, KK) == 0.0  # v = 0 is a rest point for every n
    # above v* (tanh term ~ 0 far above v_star) f tends to -v
    assert karma.reaction(20.0, 0.0, KK) == pytest.approx(-20.0 + VS * (1 - math.tanh(17)) * 200)


def test_restitution():
    e = 1.0 - math.exp(-0.9)
    assert karma.restitution(0.0, KK) == pytest.approx(1.0 / e, rel=1e-14)
    assert karma.restitution(1.0 / e, KK) == pytest.approx(0.0, abs=1e-14)
    for n in (0.2, 0.7, 1.1):
        assert karma.restitution(n, KK) == pytest.approx(r_hand(n), rel=1e-14)


@pytest.mark.parametrize("n", [0.0, 0.4, 1.0, 1.5])
def test_recovery_both_branches(n):
    # excited branch v > v_n: g = R(n); resting branch v < v_n: g = -n
    assert karma.recovery(1.5, n, KK) == pytest.approx(r_hand(n), rel=1e-14)
    assert karma.recovery(1.0 + 1e-12, n, KK) == pytest.approx(r_hand(n), rel=1e-14)
    assert karma.recovery(0.5, n, KK) == pytest.approx(-n, abs=1e-15)
    assert karma.recovery(1.5, n, KK) == pytest.approx(g_hand(1.5, n), rel=1e-14)
    assert karma.recovery(0.5, n, KK) == pytest.approx(g_hand(0.5, n), abs=1e-15)
    # H(0) = 0: exactly at the threshold the cell is on the resting branch
    assert karma.recovery(1.0, n, KK) == pytest.approx(-n, abs=1e-15)


def test_heaviside_convention():
    assert karma.heaviside(0.0) == 0.0
    assert karma.heaviside(-1e-300) == 0.0
    assert karma.heaviside(1e-300) == 1.0
    assert karma.heaviside(3.0) == 1.0


@pytest.mark.parametrize("xi,n", [(0.0, 0.0), (-0.1, 0.5), (-0.14, 1.02), (0.05, 0.0),
                                  (-0.3, 0.1)])
def test_shortening_rate(xi, n):
    assert activation.shortening_rate(xi, n, KA) == pytest.approx(l_hand(xi, n), rel=1e-14,
                                                                  abs=1e-15)


def test_shortening_drives_contraction():
    # at xi = 0 a positive n gives dxi/dt = -K2 n < 0: xi < 0 during contraction
    assert activation.shortening_rate(0.0, 0.8, KA) == pytest.approx(-0.035 * 0.8)
    # quasi-steady xi at fixed n: K1 xi^2 = K2 n (1 + n)
    n = 1.0
    xi = -math.sqrt(0.035 * n * (1 + n) / 3.5)
    assert activation.shortening_rate(xi, n, KA) == pytest.approx(0.0, abs=1e-15)


def test_thermal_factors_at_reference():
    assert karma.tau_v(37.0, KK) == pytest.approx(2.5, rel=1e-15)
    assert karma.tau_n(37.0, KK) == pytest.approx(250.0, rel=1e-15)
    assert activation.tau_xi(37.0, KA) == pytest.approx(0.5, rel=1e-15)


@pytest.mark.parametrize("dt", [10.0, -10.0, 4.0, -2.5])
def test_thermal_factors_q10_and_moore(dt):
    t = T0 + dt
    # Moore: tau_v linear in T in the denominator
    assert karma.tau_v(t, KK) == pytest.approx(TAU_V0 / (1 + BETA * dt), rel=1e-14)
    # Q10 laws: one Q10 base per 10 degC
    assert karma.tau_n(t, KK) == pytest.approx(TAU_N0 * MU ** (-dt / 10), rel=1e-14)
    assert activation.tau_xi(t, KA) == pytest.approx(TAU_XI0 * MUT ** (-dt / 10), rel=1e-14)


def test_thermal_factors_ten_degrees():
    assert karma.tau_n(47.0, KK) == pytest.approx(250.0 / 1.5, rel=1e-14)
    assert karma.tau_n(27.0, KK) == pytest.approx(375.0, rel=1e-14)
    assert activation.tau_xi(47.0, KA) == pytest.approx(0.5 / 3.9, rel=1e-14)
    assert activation.tau_xi(27.0, KA) == pytest.approx(1.95, rel=1e-14)
    assert karma.tau_v(47.0, KK) == pytest.approx(2.5 / 1.08, rel=1e-14)
    assert karma.tau_v(27.0, KK) == pytest.approx(2.5 / 0.92, rel=1e-14)
    # warmer is faster for all three
    assert karma.tau_v(41, KK) < karma.tau_v(37, KK) < karma.tau_v(33, KK)
    assert karma.tau_n(41, KK) < karma.tau_n(37, KK) < karma.tau_n(33, KK)
    assert activation.tau_xi(41, KA) < activation.tau_xi(37, KA) < activation.tau_xi(33, KA)


@pytest.mark.parametrize("v,n,xi,t", [(0.0, 0.0, 0.0, 37.0), (2.0, 0.5, -0.1, 33.0),
                                      (0.8, 1.0, -0.14, 41.0), (4.0, 0.3, -0.02, 39.5)])
def test_cell_rhs(v, n, xi, t):
    model = cell_model.KARMA_ACTIVATION
    consts = model.constants()
    out = model.rhs(np.array([[v, n, xi]]), model.rates([t], consts), consts, np.empty((1, 3)))
    tv = TAU_V0 / (1 + BETA * (t - T0))
    tn = TAU_N0 * MU ** (-(t - T0) / 10)
    tx = TAU_XI0 * MUT ** (-(t - T0) / 10)
    assert out[0, 0] == pytest.approx(f_hand(v, n) / tv, rel=1e-13, abs=1e-15)
    assert out[0, 1] == pytest.approx(g_hand(v, n) / tn, rel=1e-13, abs=1e-15)
    assert out[0, 2] == pytest.approx(l_hand(xi, n) / tx, rel=1e-13, abs=1e-15)


def test_the_karma_model_interface():
    model = cell_model.KARMA_ACTIVATION
    assert model.states == ("v", "n", "xi") and model.active_strain_state == "xi"
    assert model.index("xi") == 2
    assert model.parameter_sets == (KARMA, ACTIVATION)
    kk, ka = model.constants([{"tau_n0": 300.0}, None])
    assert kk[karma.I_TAU_N0] == 300.0 and np.array_equal(ka, KA)
    with pytest.raises(KeyError, match="tau_x"):
        model.constants([{"tau_x": 1.0}, None])
    rates = model.rates([T0, T0 + 10.0], model.constants())
    assert np.allclose(rates[0], [1 / TAU_V0, 1 / TAU_N0, 1 / TAU_XI0], rtol=1e-15)
    assert np.allclose(rates[1], [(1 + 10 * BETA) / TAU_V0, MU / TAU_N0, MUT / TAU_XI0],
                       rtol=1e-14)


@pytest.mark.parametrize("name", sorted(cell_model.MODELS))
def test_every_model_rests_and_evaluates_per_node(name):
    """Every ionic model: v first, its resting state a fixed point at any temperature,
    positive thermal factors, and the nodal right-hand side the same as node by node."""
    model = cell_model.MODELS[name]
    ns = model.nstates
    assert model.states[0] == "v" and len(set(model.states)) == ns
    assert model.active_strain_state is None or model.active_strain_state in model.states
    consts = model.constants()
    temps = np.array([33.0, 37.0, 41.0])
    rates = model.rates(temps, consts)
    assert rates.shape == (3, ns) and np.all(rates > 0)
    rest = np.tile(model.initial_state(), (3, 1))
    assert np.array_equal(model.rhs(rest, rates, consts, np.empty((3, ns))), np.zeros((3, ns)))
    rng = np.random.default_rng(2)
    state = rest + rng.uniform(-0.2, 1.5, size=(3, ns))
    out = model.rhs(state, rates, consts, np.empty((3, ns)))
    for i in range(3):
        one = model.rhs(state[i:i + 1], rates[i:i + 1], consts, np.empty((1, ns)))
        assert np.array_equal(out[i], one[0])


@pytest.mark.parametrize("xi", [0.0, -0.02, -0.1, -0.1437, 0.03])
def test_active_strains(xi):
    gf = G0 * xi
    gn = K0 * G0 * xi
    gs = 1.0 / ((1.0 + G0 * xi) * (1.0 + K0 * G0 * xi)) - 1.0
    out = np.empty(3)
    activation.active_strains(xi, KA, out)
    assert out[0] == pytest.approx(gf, rel=1e-14, abs=1e-16)
    assert out[1] == pytest.approx(gs, rel=1e-14, abs=1e-16)
    assert out[2] == pytest.approx(gn, rel=1e-14, abs=1e-16)
    # det F_A = (1 + gf)(1 + gs)(1 + gn) = 1 (incompressible activation)
    assert (1 + out[0]) * (1 + out[1]) * (1 + out[2]) == pytest.approx(1.0, rel=1e-14)
    f_, s_, n_ = activation.active_strains_numpy(np.array([xi]), KA)
    assert np.allclose([f_[0], s_[0], n_[0]], out, rtol=1e-15, atol=0)


def test_active_strains_at_peak_contraction():
    # xi = -0.1437 (the single cell's minimum): gf ~ -13%, gn ~ -65%, gs > +100%
    gf, gs, gn = activation.active_strains_numpy([-0.1437], KA)
    assert gf[0] == pytest.approx(-0.12933)
    assert gn[0] == pytest.approx(-0.64665)
    assert gs[0] > 1.0
    assert gs[0] == pytest.approx(1 / ((1 - 0.12933) * (1 - 0.64665)) - 1)


def test_temperature_fields():
    x = np.array([[0.0, 0.0, 0.0], [1.0, 6.72, 0.3], [2.0, 3.36, 0.0]])
    assert np.allclose(temperature.sheet_gradient(x), [34.0, 40.0, 37.0], rtol=0, atol=1e-12)
    assert np.allclose(temperature.field("sheet_gradient", x), [34.0, 40.0, 37.0], atol=1e-12)
    big_r = 6.72 * math.sqrt(2.0)
    xr = np.array([[0.0, 0.0, 0.5], [6.72, 6.72, 0.0], [3.36, 3.36, 0.2], [6.72, 0.0, 0.0]])
    expect = [34.0, 40.0, 37.0, (40 * 6.72 + 34 * (big_r - 6.72)) / big_r]
    assert np.allclose(temperature.radial(xr), expect, rtol=0, atol=1e-12)
    xc = np.array([[3.0, 0.0, 0.0], [3.0, 1.0, 1.0], [30.0, 0.0, 0.0]])
    expect = [34.0, 37.0 - 3.0 * math.exp(-2.0 / 3.0), 37.0]
    assert np.allclose(temperature.cold_spot(xc), expect, rtol=0, atol=1e-12)
    assert np.allclose(temperature.field("uniform", xc, 39.0), 39.0)
    assert temperature.field("cold_spot", xc).min() == pytest.approx(34.0)


def test_unknown_temperature_field_lists_known():
    with pytest.raises(ValueError) as err:
        temperature.field("lukewarm", np.zeros((1, 3)))
    msg = str(err.value)
    assert "lukewarm" in msg
    for name in ("uniform", "sheet_gradient", "radial", "cold_spot"):
        assert name in msg


def test_unknown_parameter_lists_known():
    with pytest.raises(KeyError) as err:
        KARMA.values({"tau_x": 1.0})
    for name in KARMA.names:
        assert name in str(err.value)
    assert KARMA.values({"tau_n0": 300})["tau_n0"] == 300.0
