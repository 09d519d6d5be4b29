"""The paper's AKF: weight recursion by hand and against the batch equations; reduction to the KF."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wingguard.estimation.akf import COUPLINGS, AdaptiveKalmanFilter, WeightLayer
from wingguard.estimation.kf import KalmanFilter
from wingguard.estimation.models import q_paper

T = 0.1


def test_weight_recursion_two_steps_by_hand():
    # M = 2, scalar state (dim 1), xi = 1, P0 = I, lambda = 1, W0 = [1, 0].
    layer = WeightLayer(order=2, xi_min=1.0, forgetting=1.0, p0=1.0, dim=1)
    layer.update([1.0])  # history fills: B = [1]
    layer.update([2.0])  # history fills: B = [2, 1] (most recent first)
    # step 1: X = 4, B = [2, 1]
    #   nu = 4 - (2*1 + 1*0) = 2
    #   P B = [2, 1], B'PB + xi = 5 + 1 = 6, K = [1/3, 1/6]
    #   W = [1, 0] + 2 * [1/3, 1/6] = [5/3, 1/3]
    #   P = I - K (PB)' = [[1 - 2/3, -1/3], [-1/3, 1 - 1/6]] = [[1/3, -1/3], [-1/3, 5/6]]
    eps = layer.update([4.0])
    assert layer.nu == pytest.approx((2.0,))
    assert eps == pytest.approx(4.0 / 6.0)
    assert layer.w == pytest.approx([5 / 3, 1 / 3])
    assert np.allclose(layer.Pw, [[1 / 3, -1 / 3], [-1 / 3, 5 / 6]])
    # step 2: X = 8, B = [4, 2]
    #   nu = 8 - (4*5/3 + 2*1/3) = 8 - 22/3 = 2/3
    #   P B = [4/3 - 2/3, -4/3 + 5/3] = [2/3, 1/3]; B'PB = 8/3 + 2/3 = 10/3; s = 13/3
    #   K = [2/13, 1/13]; W = [5/3 + 4/39, 1/3 + 2/39] = [69/39, 15/39]
    #   P = P - K (PB)' = [[1/3 - 4/39, -1/3 - 2/39], [-1/3 - 2/39, 5/6 - 1/39]]
    eps = layer.update([8.0])
    assert layer.nu == pytest.approx((2 / 3,))
    assert eps == pytest.approx((4 / 9) / (13 / 3))
    assert layer.w == pytest.approx([69 / 39, 15 / 39])
    assert np.allclose(layer.Pw, [[1 / 3 - 4 / 39, -1 / 3 - 2 / 39], [-1 / 3 - 2 / 39, 5 / 6 - 1 / 39]])


def _batch_reference(xs, M, xi, lam):
    """The paper's equations verbatim with numpy: 3-vector X, M x 3 matrix B, 3x3 inverse."""
    W = np.zeros(M)
    W[0] = 1.0
    P = np.eye(M)
    hist = []
    out = []
    for x in xs:
        x = np.asarray(x, float)
        if len(hist) < M:
            hist.insert(0, x)
            continue
        B = np.array(hist)  # row j = X_{k-j}
        P = P / lam
        nu = x - B.T @ W
        K = P @ B @ np.linalg.inv(B.T @ P @ B + xi * np.eye(3))
        eps = nu @ np.linalg.inv(B.T @ P @ B + xi * np.eye(3)) @ nu
        W = W + K @ nu
        P = P - K @ B.T @ P
        hist.insert(0, x)
        hist.pop()
        out.append((nu.copy(), W.copy(), P.copy(), eps))
    return out


@pytest.mark.parametrize("M,lam", [(2, 1.0), (3, 1.0), (3, 0.98), (5, 0.95)], ids=["M2", "M3", "M3-lam", "M5-lam"])
def test_sequential_update_equals_paper_batch_form(M, lam):
    rng = np.random.default_rng(3)
    t = np.arange(60) * T
    xs = np.column_stack([15 - 0.5 * t**2 + rng.normal(0, 0.05, 60), -t + rng.normal(0, 0.05, 60),
                          -1 + rng.normal(0, 0.05, 60)])
    ref = _batch_reference(xs, M, 1e-3, lam)
    layer = WeightLayer(order=M, xi_min=1e-3, forgetting=lam)
    got = []
    for x in xs:
        eps = layer.update(x)
        if not math.isnan(eps):
            got.append((np.array(layer.nu), np.array(layer.w), np.array(layer.Pw), eps))
    assert len(got) == len(ref)
    # B'PB + xi I reaches a condition number of ~6e5 here (the rows of B are nearly
    # collinear), and the errors compound over 57 steps, so the two forms (equal
    # in exact arithmetic) agree to ~1e-7 relative, well inside 1e-5.
    for (nu, w, P, e), (nu_r, w_r, P_r, e_r) in zip(got, ref):
        np.testing.assert_allclose(nu, nu_r, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(w, w_r, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(P, P_r, rtol=1e-5, atol=1e-7)
        assert e == pytest.approx(e_r, rel=1e-5)


def test_weight_covariance_collapses_without_forgetting():
    rng = np.random.default_rng(4)
    xs = [(15 + rng.normal(0, 0.3), rng.normal(0, 0.3), rng.normal(0, 0.3)) for _ in range(3000)]
    frozen, forgetting = WeightLayer(3, 1e-3, 1.0), WeightLayer(3, 1e-3, 0.98)
    for x in xs:
        frozen.update(x)
        forgetting.update(x)
    assert np.trace(frozen.Pw) < 1e-5  # lambda = 1: the layer stops adapting
    assert np.trace(forgetting.Pw) > 10 * np.trace(frozen.Pw)


def test_adaptation_disabled_reproduces_kf_exactly():
    rng = np.random.default_rng(5)
    zs = 15 + np.cumsum(rng.normal(0, 0.1, 500)) + rng.normal(0, 1, 500)
    zs[rng.random(500) < 0.1] = np.nan
    kf = KalmanFilter(T, q_paper(), 1.0)
    akf = AdaptiveKalmanFilter(T, q_paper(), 1.0, coupling="none")
    for z in zs:
        zk = None if math.isnan(z) else float(z)
        kf.step(zk)
        akf.step(zk)
        assert akf.x == kf.x and akf.P == kf.P


@pytest.mark.parametrize("coupling", COUPLINGS)
@settings(max_examples=25, deadline=None)
@given(zs=st.lists(st.one_of(st.none(), st.floats(-500, 500)), min_size=1, max_size=200),
       R=st.floats(1e-4, 1e4), gap=st.integers(0, 600))
def test_akf_never_emits_nan_and_stays_psd(coupling, zs, R, gap):
    akf = AdaptiveKalmanFilter(T, q_paper(), R, coupling=coupling)
    for z in [15.0] * 5 + zs + [None] * gap + [15.0] * 5 + [80.0] * 8:
        akf.step(z)
        assert all(math.isfinite(v) for v in akf.estimate)
        P = akf.covariance()
        assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > -1e-9 * max(1.0, np.abs(P).max())


def test_unknown_coupling_is_refused():
    with pytest.raises(ValueError, match="coupling must be one of"):
        AdaptiveKalmanFilter(T, q_paper(), 1.0, coupling="magic")


def test_forgetting_does_not_wind_up_on_a_stationary_formation():
    layer = WeightLayer(3, 1e-3, 0.98, dim=1)
    for _ in range(100_000):  # ~3 h at 10 Hz of an unchanging range
        layer.update((15.0,))
    P = np.array(layer.Pw)
    assert np.isfinite(P).all() and np.trace(P) < 2 * layer.p_max
    assert np.isfinite(layer.w).all()


def test_inlined_hot_path_equals_general_path_bit_for_bit():
    rng = np.random.default_rng(7)
    zs = 15 + np.cumsum(rng.normal(0, 0.2, 3000)) * 0.1 + rng.normal(0, 1, 3000)
    zs[rng.random(3000) < 0.1] = np.nan
    zs[rng.random(3000) < 0.01] = 2.0  # outliers
    fast = AdaptiveKalmanFilter(T, q_paper(), 1.0, coupling="qscale", layer_states=1)
    slow = AdaptiveKalmanFilter(T, q_paper(), 1.0, coupling="qscale", layer_states=1)
    assert fast._fast
    slow._fast = False
    for z in zs:
        zk = None if math.isnan(z) else float(z)
        fast.step(zk)
        slow.step(zk)
        assert fast.x == slow.x and fast.P == slow.P and fast.q_scale == slow.q_scale
        assert fast.layer.w == slow.layer.w and fast.layer.Pw == slow.layer.Pw


@pytest.mark.parametrize("radio", [False, True])
def test_fused_step_equals_the_step_it_fuses_bit_for_bit(radio):
    """The fused step (one frame for predict, the range and speed updates and the layer) against the unfused
    KalmanFilter.step with the inlined layer, and against the general layer: gated ranges and speeds, gaps."""
    from wingguard.estimation.models import q_white_jerk

    rng = np.random.default_rng(11)
    n = 4000
    zs = 15 + np.cumsum(rng.normal(0, 0.2, n)) * 0.1 + rng.normal(0, 1, n)
    zs[rng.random(n) < 0.1] = np.nan
    zs[rng.random(n) < 0.01] = 2.0  # range outliers
    cs = rng.normal(0, 0.5, n)
    zus = rng.normal(0, 0.1, n)
    zus[rng.random(n) < 0.2] = np.nan
    zus[rng.random(n) < 0.01] = 9.0  # speed outliers
    zs[2000:2008], zus[3000:3008] = 2.0, 9.0  # runs of them: the gate lets the sixth through (max_rejects)
    kw = dict(coupling="qscale", layer_states=1, use_input=True, use_speed=True, R_u=0.01) if radio else \
        dict(coupling="qscale", layer_states=1)
    Q = q_white_jerk(0.5, T) if radio else q_paper()
    fused, unfused, general = (AdaptiveKalmanFilter(T, Q, 1.0, **kw) for _ in range(3))
    assert fused._fused
    unfused._fused = False
    general._fast = False
    for z, c, zu in zip(zs, cs, zus):
        zk = None if math.isnan(z) else float(z)
        zuk = None if math.isnan(zu) else float(zu)
        for f in (fused, unfused, general):
            f.step(zk, float(c), zuk)
        for f in (unfused, general):
            assert fused.x == f.x and fused.P == f.P and fused.q_scale == f.q_scale and fused.c == f.c
            assert (fused.rejects, fused.rejects_speed, fused.rejected) == (f.rejects, f.rejects_speed, f.rejected)
            assert fused.estimate == f.estimate
        assert fused.layer.w == general.layer.w and fused.layer.Pw == general.layer.Pw
    assert fused.rejects > 0 and (fused.rejects_speed > 0 or not radio)


def test_output_coupling_reports_the_layer_reconstruction():
    # y_k = B_k^T W_{k|k}, with B_k the M estimates before X_{k|k}
    layer = WeightLayer(order=2, xi_min=1.0, forgetting=1.0, p0=1.0, dim=1)
    for x in (1.0, 2.0, 4.0):
        layer.update([x])
    # from the hand example: W = [5/3, 1/3], B = [2, 1] -> y = 10/3 + 1/3 = 11/3
    assert layer.output() == pytest.approx((11 / 3,))
