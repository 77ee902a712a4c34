"""The estimators against independent references: the steady-state gain is the
limit of the Riccati recursion, the vectorised update is the per-sample filter,
NEES and NIS are consistent (chi-square 95 % bounds over seeded runs on the
analytic linear plant), the offset estimate converges at the stated time
constant, and the complementary filter follows its closed form."""

import control
import numpy as np
import pytest
from scipy import stats

from twsbr_mj import sensing
from twsbr_mj.estimators import make
from twsbr_mj.estimators.complementary import ComplementaryFilter
from twsbr_mj.estimators.kalman import KalmanFilter, TimeVaryingKalman
from twsbr_mj.robot.params import RobotParams

P = RobotParams()
NXT = sensing.load("nxt")


def test_make_by_name():
  assert make("KF", P, NXT).name == "kf"
  assert make("complementary", P, NXT).name == "complementary"
  assert make("none", P, NXT) is None
  with pytest.raises(ValueError, match="estimator must be one of kf, complementary, none"):
    make("ekf", P, NXT)
  with pytest.raises(ValueError, match="needs sensors"):
    make("kf", P, sensing.IDEAL)


def test_steady_state_gain_is_the_riccati_limit():
  """dlqe's DARE solution = the time-varying filter's covariance after many samples."""
  kf = KalmanFilter(P, NXT)
  tv = TimeVaryingKalman(P, NXT, initial_std=[0.1] * 6)
  tv.reset()
  for _ in range(4000):
    tv.predict(np.zeros(2))
    tv.correct(np.zeros(3))
  np.testing.assert_allclose(tv.P, kf.P, rtol=1e-6, atol=1e-14)
  # the gain from the limit covariance, computed again here
  Pm = kf.A @ tv.P @ kf.A.T + kf.Q
  K = Pm @ kf.C.T @ np.linalg.inv(kf.C @ Pm @ kf.C.T + kf.R)
  np.testing.assert_allclose(kf.K, K, rtol=1e-6, atol=1e-10)
  # a stable filter: every pole of (I - K C) A inside the unit circle
  assert np.abs(np.linalg.eigvals(kf.F)).max() < 1


@pytest.mark.parametrize("cls", [KalmanFilter, ComplementaryFilter])
def test_vectorised_update_is_the_per_sample_filter(cls):
  f = cls(P, NXT)
  rng = np.random.default_rng(1)
  x0 = np.array([0.1, 0.02, -0.3, 0.1, 0.2, -0.05])
  y = rng.normal(size=(25, 3)) * [0.1, 0.1, 0.05]
  u = rng.normal(size=(25, 2))
  f.reset(x0)
  xv, info = f.update(y, u)
  g = cls(P, NXT)
  g.reset(x0)
  for j in range(25):
    g.step(y[j], u[j])
  np.testing.assert_allclose(xv, g.estimate, rtol=1e-12, atol=1e-13)
  assert info.bias == pytest.approx(g.z[g.bias_index], rel=1e-12, abs=1e-15)


# --- consistency on the analytic linear plant -------------------------------------

RUNS, STEPS = 60, 400


def _lqr_gain(kf):
  """A stabilising state feedback at the sample rate (the plant is open-loop
  unstable; the estimation error does not depend on the input)."""
  K, _, _ = control.dlqr(kf.A[:6, :6], kf.B[:6], np.eye(6), np.eye(2))
  return np.asarray(K)


def _consistency(filter_R_scale=1.0, seed=0):
  """NEES (7 states) and NIS (3 measurements) per sample, averaged over RUNS
  seeded runs of the linear plant with exactly the filter's noise model."""
  truth = TimeVaryingKalman(P, NXT, initial_std=[1e-3, 1e-3, 1e-2, 1e-2, 1e-3, 1e-2])
  kf = TimeVaryingKalman(P, NXT, initial_std=[1e-3, 1e-3, 1e-2, 1e-2, 1e-3, 1e-2])
  kf.R = kf.R * filter_R_scale
  Kc = _lqr_gain(truth)
  rng = np.random.default_rng(seed)
  Lq, Lr, L0 = (np.linalg.cholesky(M) for M in (truth.Q, truth.R, truth.P0))
  nees = np.zeros((RUNS, STEPS))
  nis = np.zeros((RUNS, STEPS))
  for r in range(RUNS):
    z = L0 @ rng.standard_normal(7)  # the true state, drawn from the prior
    kf.reset()  # the filter starts at the prior mean, 0
    for j in range(STEPS):
      u = -Kc @ kf.z[:6]
      z = truth.A @ z + truth.B @ u + Lq @ rng.standard_normal(7)
      y = truth.C @ z + Lr @ rng.standard_normal(3)
      kf.predict(u)
      nu, S = kf.correct(y)
      e = z - kf.z
      nees[r, j] = e @ np.linalg.solve(kf.P, e)
      nis[r, j] = nu @ np.linalg.solve(S, nu)
  return nees.mean(axis=0), nis.mean(axis=0)


def _inside(avg, dim):
  lo, hi = stats.chi2.ppf([0.025, 0.975], RUNS * dim) / RUNS
  return np.mean((avg >= lo) & (avg <= hi))


@pytest.fixture(scope="module")
def consistent():
  return _consistency()


def test_nees_within_chi_square_bounds(consistent):
  nees, _ = consistent
  # each sample's average over the runs is inside its 95 % bounds about 95 % of the time
  assert _inside(nees, 7) >= 0.90
  assert abs(nees.mean() / 7 - 1) < 0.05


def test_nis_within_chi_square_bounds(consistent):
  _, nis = consistent
  assert _inside(nis, 3) >= 0.90
  assert abs(nis.mean() / 3 - 1) < 0.05


def test_a_mistuned_filter_fails_the_same_check():
  """The check can fail: a filter that trusts its sensors 10x too much is
  inconsistent (NEES far above its bounds)."""
  nees, nis = _consistency(filter_R_scale=0.1, seed=1)
  assert _inside(nees, 7) < 0.5 and _inside(nis, 3) < 0.5


def test_offset_estimate_converges_at_the_stated_time_constant():
  """Noise-free linear plant with a constant gyro offset the filter does not
  know: the offset error decays within an envelope exp(-t / tau), tau =
  bias_time_constant() from the eigenvalues of (I - K C) A (about 1.1 s for
  nxt; the slowest mode is a lightly oscillating pair, so the error dips
  below zero once before it settles)."""
  kf = KalmanFilter(P, NXT)
  tau = kf.bias_time_constant()
  assert 0.5 < tau < 2.0
  b = 0.01  # rad/s
  z = np.zeros(7)
  z[6] = b
  kf.reset(np.zeros(6))
  n = int(8 * tau / kf.h)
  err = np.empty(n)
  for j in range(n):
    z = kf.A @ z  # at rest, no input
    kf.step(kf.C @ z, np.zeros(2))
    err[j] = abs(b - kf.z[6])
  t = kf.h * np.arange(1, n + 1)
  # |err| e^{t/tau} is the envelope's amplitude: the same over 3..5 tau and 5..8 tau
  # (a decay rate off by 20 % would change it by e^{0.2 * 3} = 1.8x between them)
  amp = err * np.exp(t / tau)
  early = amp[(t > 3 * tau) & (t < 5 * tau)].max()
  late = amp[(t > 5 * tau) & (t < 8 * tau)].max()
  assert late / early == pytest.approx(1.0, abs=0.3)
  assert err[t > 4.0].max() < 0.02 * b  # within 2 % of the offset after 4 s


# --- the complementary filter's closed form ------------------------------------------


def test_complementary_offset_and_pitch_closed_form():
  """At rest with a constant gyro offset b: b_hat_n = b (1 - (1 - a)^n) and
  psi_hat_n = h sum_{j<n} (b - b_hat_j) = h b (1 - (1 - a)^n) / a, exactly."""
  cf = ComplementaryFilter(P, NXT)
  a, h, b = cf.h / cf.offset_tc, cf.h, 0.02
  cf.reset(np.zeros(6))
  n = 1000
  y = np.tile([0.0, 0.0, b], (n, 1))
  x, info = cf.update(y, np.zeros((n, 2)))
  decay = (1 - a) ** n
  assert info.bias == pytest.approx(b * (1 - decay), rel=1e-9)
  assert x[1] == pytest.approx(h * b * (1 - decay) / a, rel=1e-9)
  assert x[3] == pytest.approx(b * (1 - a) ** (n - 1), rel=1e-9)  # g - b_hat before the last update


def test_complementary_rates_and_yaw_from_encoders():
  """Encoders ramping at v_l, v_r (no pitch): theta = mean wheel angle, phi = R/W (r - l),
  and the low-passed rates converge to the slopes."""
  cf = ComplementaryFilter(P, NXT)
  h, vl, vr = cf.h, 2.0, 3.0
  n = 200
  t = h * np.arange(1, n + 1)
  y = np.column_stack([vl * t, vr * t, np.zeros(n)])
  cf.reset(np.zeros(6))
  x, _ = cf.update(y, np.zeros((n, 2)))
  k = P.R / P.W
  assert x[0] == pytest.approx(0.5 * (vl + vr) * t[-1], rel=1e-12)
  assert x[4] == pytest.approx(k * (vr - vl) * t[-1], rel=1e-12)
  assert x[2] == pytest.approx(0.5 * (vl + vr), rel=1e-9)
  assert x[5] == pytest.approx(k * (vr - vl), rel=1e-9)


def test_nees_nis_with_the_profile_sensor_models():
  """The same plant read through the nxt sensor models themselves (1 deg
  quantisation, gyro noise, drawn initial offset and its walk: the truth's
  offset is the model's). The filter models the quantisation as white noise
  of variance step^2/12; it is not white where a wheel creeps by less than a
  count, so the filter is somewhat optimistic: mean NEES 1.13-1.24 times its
  dimension over four seeds of this test (NIS 0.95-0.97); bounded here by
  [0.9, 1.35] and 10 % (a filter trusting its sensors 10x too much gives 5.5)."""
  from twsbr_mj.sensing.models import SensorSuite

  runs, steps = 30, 400
  sd = [1e-3, 1e-3, 1e-2, 1e-2, 1e-3, 1e-2]
  truth = TimeVaryingKalman(P, NXT, initial_std=sd)
  kf = TimeVaryingKalman(P, NXT, initial_std=sd)
  Kc = _lqr_gain(truth)
  rng = np.random.default_rng(0)
  Lq, L0 = np.linalg.cholesky(truth.Q[:6, :6]), np.linalg.cholesky(truth.P0[:6, :6])
  nees, nis = np.zeros((runs, steps)), np.zeros((runs, steps))
  for r in range(runs):
    suite = SensorSuite(NXT, seed=100 + r)
    x = L0 @ rng.standard_normal(6)
    kf.reset()
    for j in range(steps):
      u = -Kc @ kf.z[:6]
      x = truth.A[:6, :6] @ x + truth.B[:6] @ u + Lq @ rng.standard_normal(6)
      y = suite.read((truth.C[:, :6] @ x)[None])[0]
      kf.predict(u)
      nu, S = kf.correct(y)
      e = np.concatenate([x, [suite.offset[2]]]) - kf.z
      nees[r, j] = e @ np.linalg.solve(kf.P, e)
      nis[r, j] = nu @ np.linalg.solve(S, nu)
  assert 0.9 < nees.mean() / 7 < 1.35
  assert abs(nis.mean() / 3 - 1) < 0.10
