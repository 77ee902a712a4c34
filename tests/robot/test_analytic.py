"""The analytic model against independent references.

* An independent derivation of the same bodies with
  sympy.physics.mechanics.KanesMethod, the rolling constraints imposed as
  non-holonomic velocity constraints computed from the wheels' contact points
  (no slip, no lateral skid), not substituted by hand.
* Central finite differences of ``analytic.dynamics`` for the closed-form A, B.
* Yamamoto's closed-form linear model (E, F, G, H and the yaw equation of his
  NXTway-GS report), typed in here from the report, and his published poles.
* scipy's matrix exponential of the augmented matrix for the ZOH model.

Conventions checked along the way (analytic.py, DESIGN.md): x forward, axle
along y with the left wheel at +y, psi > 0 leans forward (a rotation about
+y), phi > 0 counter-clockwise seen from above, theta_l = theta - W/(2R) phi.
"""

import numpy as np
import pytest
import scipy.linalg

from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams, sagittal_det

# Parameter sets: the NXTway-GS defaults and one where every term is "on"
# (wheel-floor friction, a gearbox, different geometry), so that no
# coincidence of the default numbers can hide a wrong coefficient.
PARAM_SETS = {
  "nxtway": RobotParams(),
  "perturbed": RobotParams(
    m=0.05,
    R=0.05,
    M=0.9,
    W=0.2,
    D=0.05,
    H=0.2,
    J_m=3e-5,
    n=2.5,
    f_m=0.01,
    f_w=0.013,
    K_t=0.25,
    K_b=0.5,
    R_m=4.0,
    g=9.7,
  ),
}


def _random_states(seed: int, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
  """(x, u) pairs with large pitch, fast turning and all rates nonzero."""
  rng = np.random.default_rng(seed)
  out = []
  for _ in range(n):
    x = rng.uniform(-1, 1, 6) * [10.0, 1.3, 8.0, 6.0, 7.0, 6.0]
    u = rng.uniform(-8, 8, 2)
    out.append((x, u))
  return out


# --- the independent derivation ---------------------------------------------


class KaneModel:
  """Kane's equations of the robot, derived with sympy and lambdified.

  Configuration q = (x, y, phi, psi, theta_l, theta_r): axle midpoint on the
  floor, yaw, pitch and the wheels' absolute angles (about the axle, measured
  in the yaw frame). Speeds: independent (theta', psi', phi') with
  theta = (theta_l + theta_r)/2, dependent (x', y', delta') with
  theta_l,r' = theta' -+ delta'. The contact-point velocities (along the
  heading and sideways) give three velocity constraints.
  """

  def __init__(self):
    import sympy as sm
    import sympy.physics.mechanics as me

    x, y, phi, psi, thl, thr = me.dynamicsymbols("x y phi psi theta_l theta_r")
    uth, ups, uph, ux, uy, ud = me.dynamicsymbols("u_theta u_psi u_phi u_x u_y u_delta")
    sym = sm.symbols("g m R M W L J_w J_wd J_roll J_psi J_phi J_rot alpha beta f_w", real=True)
    g, m, R, M, W, L, Jw, Jwd, Jroll, Jpsi, Jphi, Jrot, alpha, beta, fw = sym
    vl, vr = sm.symbols("v_l v_r", real=True)

    N = me.ReferenceFrame("N")  # world: z up
    Y = N.orientnew("Y", "Axis", [phi, N.z])  # yaw frame: x heading, y axle
    B = Y.orientnew("B", "Axis", [psi, Y.y])  # pitched body
    Wl = Y.orientnew("Wl", "Axis", [thl, Y.y])  # wheels
    Wr = Y.orientnew("Wr", "Axis", [thr, Y.y])
    # The rotors: kinetic energy 1/2 n^2 J_m (theta_i' - psi')^2, i.e. an
    # inertia on the wheel's angle relative to the body, as MuJoCo's joint
    # armature. A massless body whose spin about the axle is that relative
    # angle, with inertia n^2 J_m about the axle only, has exactly that energy.
    Rl = Y.orientnew("Rl", "Axis", [thl - psi, Y.y])
    Rr = Y.orientnew("Rr", "Axis", [thr - psi, Y.y])

    origin = me.Point("origin")
    origin.set_vel(N, 0)
    O = origin.locatenew("O", x * N.x + y * N.y + R * N.z)  # axle midpoint
    G = O.locatenew("G", L * B.z)  # body COM
    Pl = O.locatenew("Pl", W / 2 * Y.y)  # left wheel at +y
    Pr = O.locatenew("Pr", -W / 2 * Y.y)
    for P in (O, G, Pl, Pr):
      P.set_vel(N, P.pos_from(origin).dt(N))
    Cl = Pl.locatenew("Cl", -R * N.z)  # contact points
    Cr = Pr.locatenew("Cr", -R * N.z)
    Cl.v2pt_theory(Pl, N, Wl)  # material points of the wheels
    Cr.v2pt_theory(Pr, N, Wr)

    q = [x, y, phi, psi, thl, thr]
    kd = [
      x.diff() - ux,
      y.diff() - uy,
      phi.diff() - uph,
      psi.diff() - ups,
      thl.diff() - (uth - ud),
      thr.diff() - (uth + ud),
    ]
    qdot_map = sm.solve(kd, [c.diff() for c in q], dict=True)[0]
    # rolling without slip (along the heading) and without lateral skid
    constraints = [
      me.msubs(e, qdot_map) for e in (Cl.vel(N).dot(Y.x), Cl.vel(N).dot(Y.y), Cr.vel(N).dot(Y.x))
    ]

    bodies = [
      me.RigidBody("body", G, B, M, (me.inertia(B, Jroll, Jpsi, Jphi), G)),
      me.RigidBody("wheel_l", Pl, Wl, m, (me.inertia(Wl, Jwd, Jw, Jwd), Pl)),
      me.RigidBody("wheel_r", Pr, Wr, m, (me.inertia(Wr, Jwd, Jw, Jwd), Pr)),
      me.RigidBody("rotor_l", Pl, Rl, 0, (Jrot * me.outer(Y.y, Y.y), Pl)),
      me.RigidBody("rotor_r", Pr, Rr, 0, (Jrot * me.outer(Y.y, Y.y), Pr)),
    ]
    # motor torque between body and wheel, on the wheel about +y
    rate_l, rate_r = uth - ud, uth + ud  # absolute wheel rates
    tau_l = alpha * vl - beta * (rate_l - ups)  # relative rate theta_i' - psi'
    tau_r = alpha * vr - beta * (rate_r - ups)
    loads = [
      (G, -M * g * N.z),
      (Pl, -m * g * N.z),
      (Pr, -m * g * N.z),
      (Wl, (tau_l - fw * rate_l) * Y.y),
      (B, -tau_l * Y.y),
      (Wr, (tau_r - fw * rate_r) * Y.y),
      (B, -tau_r * Y.y),
    ]

    kane = me.KanesMethod(
      N, q_ind=q, u_ind=[uth, ups, uph], u_dependent=[ux, uy, ud], kd_eqs=kd, velocity_constraints=constraints
    )
    fr, _ = kane.kanes_equations(bodies, loads)
    args = [q, [uth, ups, uph, ux, uy, ud], [vl, vr], list(sym)]
    # mass matrix and forcing of all six speeds: the p = 3 Kane equations
    # stacked on the m = 3 differentiated constraints
    self._full_M = sm.lambdify(args, kane.mass_matrix, cse=True)
    self._full_F = sm.lambdify(args, kane.forcing, cse=True)
    # rows of the Kane equations (3 x 6) and u_dep = Ars u_ind
    self._kd = sm.lambdify(args, kane._k_d, cse=True)
    self._ars = sm.lambdify(args, kane._Ars, cse=True)
    self._W = sm.lambdify(args, fr.jacobian([vl, vr]), cse=True)

  @staticmethod
  def _values(p: RobotParams) -> list[float]:
    # written from the bodies' definitions, not from RobotParams' properties
    L = p.H / 2
    return [
      p.g,
      p.m,
      p.R,
      p.M,
      p.W,
      L,
      p.m * p.R**2 / 2,
      p.m * p.R**2 / 4,  # disk wheel
      p.M * (p.W**2 + p.H**2) / 12,
      p.M * L**2 / 3,
      p.M * (p.W**2 + p.D**2) / 12,
      p.n**2 * p.J_m,
      p.n * p.K_t / p.R_m,
      p.n**2 * p.K_t * p.K_b / p.R_m + p.f_m,
      p.f_w,
    ]

  def _args(self, p, x, u):
    th, ps, dth, dps, ph, dph = x
    k = p.W / (2 * p.R)
    q = [0.3, -0.2, ph, ps, th - k * ph, th + k * ph]
    ind = [dth, dps, dph]
    pv = self._values(p)
    dep = np.asarray(self._ars(q, ind + [0.0] * 3, u, pv), dtype=float) @ ind
    return q, ind + list(dep), list(u), pv

  def dependent_speeds(self, p, x):
    """(x', y', delta') implied by the constraints, (3,)."""
    return np.array(self._args(p, x, [0.0, 0.0])[1][3:])

  def mass_matrix(self, p, x):
    """Mass matrix of the independent speeds (theta', psi', phi'), (3, 3)."""
    a = self._args(p, x, [0.0, 0.0])
    kd = np.asarray(self._kd(*a), dtype=float)
    ars = np.asarray(self._ars(*a), dtype=float)
    return kd[:, :3] + kd[:, 3:] @ ars

  def input_matrix(self, p, x):
    return np.asarray(self._W(*self._args(p, x, [0.0, 0.0])), dtype=float)

  def accelerations(self, p, x, u):
    """(theta'', psi'', phi''), (3,)."""
    a = self._args(p, x, u)
    full = np.linalg.solve(
      np.asarray(self._full_M(*a), dtype=float), np.asarray(self._full_F(*a), dtype=float).ravel()
    )
    return full[:3]


@pytest.fixture(scope="module")
def kane() -> KaneModel:
  return KaneModel()


def _rel(a, b) -> float:
  a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
  return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


# --- non-linear model against Kane's method ----------------------------------


@pytest.mark.parametrize("pname", list(PARAM_SETS))
def test_mass_matrix_equals_kane(kane, pname):
  p = PARAM_SETS[pname]
  for x, _ in _random_states(1, 8):
    D = analytic.mass_matrix(p, x[1])
    Dk = kane.mass_matrix(p, x)
    assert _rel(D, Dk) <= 1e-10, (x, D, Dk)
    assert np.allclose(D, D.T, rtol=0, atol=0)
    assert np.min(np.linalg.eigvalsh(D)) > 0


@pytest.mark.parametrize("pname", list(PARAM_SETS))
def test_input_matrix_equals_kane(kane, pname):
  p = PARAM_SETS[pname]
  for x, _ in _random_states(2, 3):
    assert _rel(analytic.input_matrix(p), kane.input_matrix(p, x)) <= 1e-12


@pytest.mark.parametrize("pname", list(PARAM_SETS))
def test_dynamics_equal_kane(kane, pname):
  p = PARAM_SETS[pname]
  for x, u in _random_states(3, 12):
    dx = analytic.dynamics(p, x, u)
    acc = kane.accelerations(p, x, u)
    np.testing.assert_array_equal(dx[[0, 1, 4]], x[[2, 3, 5]])
    # each acceleration to 1e-10 of its own size (they range over decades)
    for i, (a, b) in enumerate(zip(dx[[2, 3, 5]], acc)):
      assert abs(a - b) <= 1e-10 * abs(b) + 1e-12, (i, x, u, a, b)
    # and the paper's form: h = W u - D q''
    h_kane = kane.input_matrix(p, x) @ u - kane.mass_matrix(p, x) @ acc
    h = analytic.bias(p, x[[0, 1, 4]], x[[2, 3, 5]])
    assert _rel(h, h_kane) <= 1e-10


def test_position_rates_equal_rolling_constraint(kane):
  p = PARAM_SETS["perturbed"]
  for x, u in _random_states(4, 4):
    z = np.concatenate([x, [0.3, -0.2]])
    dz = analytic.dynamics_with_position(p, z, u)
    ux, uy, ud = kane.dependent_speeds(p, x)
    assert _rel(dz[6:], [ux, uy]) <= 1e-12
    # the wheels' rate difference is the yaw rate: theta_l,r' = theta' -+ W/(2R) phi'
    assert ud == pytest.approx(p.W / (2 * p.R) * x[5], rel=1e-12)


def _yamamoto_nonlinear(p: RobotParams, x, u) -> np.ndarray:
  """Yamamoto's non-linear equations (report section 3.3), (theta'', psi'', phi'')."""
  th, ps, dth, dps, ph, dph = x
  vl, vr = u
  L, Jw, Jpsi = p.H / 2, p.m * p.R**2 / 2, p.M * (p.H / 2) ** 2 / 3
  Jphi = p.M * (p.W**2 + p.D**2) / 12
  a = p.n * p.K_t / p.R_m
  b = p.n**2 * p.K_t * p.K_b / p.R_m + p.f_m
  s, c = np.sin(ps), np.cos(ps)
  Jm2 = 2 * p.n**2 * p.J_m
  F_th = a * (vl + vr) - 2 * (b + p.f_w) * dth + 2 * b * dps
  F_ps = -a * (vl + vr) + 2 * b * dth - 2 * b * dps
  F_ph = p.W / (2 * p.R) * a * (vr - vl) - p.W**2 / (2 * p.R**2) * (b + p.f_w) * dph
  E = np.array(
    [
      [(2 * p.m + p.M) * p.R**2 + 2 * Jw + Jm2, p.M * L * p.R * c - Jm2],
      [p.M * L * p.R * c - Jm2, p.M * L**2 + Jpsi + Jm2],
    ]
  )
  rhs = np.array([F_th + p.M * L * p.R * dps**2 * s, F_ps + p.M * p.g * L * s + p.M * L**2 * dph**2 * s * c])
  ddth, ddps = np.linalg.solve(E, rhs)
  I = 0.5 * p.m * p.W**2 + Jphi + p.W**2 / (2 * p.R**2) * (Jw + p.n**2 * p.J_m) + p.M * L**2 * s**2
  ddph = (F_ph - 2 * p.M * L**2 * dps * dph * s * c) / I
  return np.array([ddth, ddps, ddph])


@pytest.mark.parametrize("pname", list(PARAM_SETS))
def test_sagittal_rows_equal_yamamoto_without_turning(pname):
  # with phi' = 0 the terms Yamamoto drops vanish: his theta and psi rows are exact
  p = PARAM_SETS[pname]
  for x, u in _random_states(5, 8):
    x = x.copy()
    x[5] = 0.0
    acc = analytic.dynamics(p, x, u)[[2, 3]]
    assert _rel(acc, _yamamoto_nonlinear(p, x, u)[:2]) <= 1e-12


def test_kane_comparison_can_tell_yamamoto_apart(kane):
  # the comparison above is not vacuous: while turning, Yamamoto's equations
  # (no non-holonomic terms, no J_wd, no roll inertia) are measurably off
  p = PARAM_SETS["nxtway"]
  x = np.array([0.0, 0.3, 2.0, 1.0, 0.0, 3.0])
  u = np.array([1.0, -0.5])
  acc = kane.accelerations(p, x, u)
  yam = _yamamoto_nonlinear(p, x, u)
  assert abs(yam[0] - acc[0]) > 1e-2 * abs(acc[0])
  assert abs(yam[2] - acc[2]) > 1e-2 * abs(acc[2])
  # Kane's h against Yamamoto's h, row by row: exactly the terms his
  # substitution of the rolling constraints into the Lagrangian drops
  _, ps, dth, dps, _, dph = x
  s, c = np.sin(ps), np.cos(ps)
  L = p.H / 2
  J_roll, J_phi = p.M * (p.W**2 + p.H**2) / 12, p.M * (p.W**2 + p.D**2) / 12
  b = p.n**2 * p.K_t * p.K_b / p.R_m + p.f_m
  h_kane = kane.input_matrix(p, x) @ u - kane.mass_matrix(p, x) @ acc
  h_yam_theta = -p.M * L * p.R * dps**2 * s + 2 * (b + p.f_w) * dth - 2 * b * dps
  h_yam_psi = -p.M * p.g * L * s - p.M * L**2 * dph**2 * s * c - 2 * b * dth + 2 * b * dps
  # theta row: the centripetal term of the body COM swinging around the turn
  assert h_kane[0] - h_yam_theta == pytest.approx(-p.M * L * p.R * s * dph**2, rel=1e-9)
  # psi row: the body's roll/yaw inertia difference in the gyroscopic term
  assert h_kane[1] - h_yam_psi == pytest.approx(-(J_roll - J_phi) * s * c * dph**2, rel=1e-9)


def test_upright_rest_is_an_equilibrium():
  for p in PARAM_SETS.values():
    assert np.all(analytic.dynamics(p, np.zeros(6), np.zeros(2)) == 0.0)
    # a forward lean accelerates the pitch forward (psi > 0 leans forward)
    assert analytic.dynamics(p, [0, 0.01, 0, 0, 0, 0], [0, 0])[3] > 0


def test_sign_conventions():
  p = PARAM_SETS["nxtway"]
  # equal positive voltages push the wheels forward (theta'' > 0), the body back
  dx = analytic.dynamics(p, np.zeros(6), [1.0, 1.0])
  assert dx[2] > 0 and dx[3] < 0 and dx[5] == 0
  # right faster than left turns counter-clockwise (left wheel at +y)
  assert analytic.dynamics(p, np.zeros(6), [0.0, 1.0])[5] > 0


# --- the linear model ---------------------------------------------------------


def _fd_jacobians(p, h=1e-5):
  A = np.zeros((6, 6))
  B = np.zeros((6, 2))
  for j in range(6):
    e = np.zeros(6)
    e[j] = h
    A[:, j] = (analytic.dynamics(p, e, np.zeros(2)) - analytic.dynamics(p, -e, np.zeros(2))) / (2 * h)
  for j in range(2):
    e = np.zeros(2)
    e[j] = h
    B[:, j] = (analytic.dynamics(p, np.zeros(6), e) - analytic.dynamics(p, np.zeros(6), -e)) / (2 * h)
  return A, B


@pytest.mark.parametrize("pname", list(PARAM_SETS))
def test_linearize_equals_finite_differences(pname):
  p = PARAM_SETS[pname]
  A, B, C = analytic.linearize(p)
  Af, Bf = _fd_jacobians(p)
  assert A.shape == (6, 6) and B.shape == (6, 2) and C.shape == (3, 6)
  for M, Mf in ((A, Af), (B, Bf)):
    nz = M != 0
    assert np.all(np.abs(Mf[~nz]) <= 1e-9 * np.abs(M).max())
    assert np.max(np.abs(Mf[nz] - M[nz]) / np.abs(M[nz])) <= 1e-6


def _yamamoto_linear(p: RobotParams, *, with_wheel_diametral_inertia: bool = True):
  """Yamamoto's closed form: E q'' + F q' + G q = H u (sagittal), I phi'' + J phi' = K (v_r - v_l)."""
  L = p.H / 2
  Jw = p.m * p.R**2 / 2
  Jpsi = p.M * L**2 / 3
  Jphi = p.M * (p.W**2 + p.D**2) / 12
  alpha = p.n * p.K_t / p.R_m
  beta = p.n**2 * p.K_t * p.K_b / p.R_m + p.f_m
  rot = 2 * p.n**2 * p.J_m
  E = np.array(
    [
      [(2 * p.m + p.M) * p.R**2 + 2 * Jw + rot, p.M * L * p.R - rot],
      [p.M * L * p.R - rot, p.M * L**2 + Jpsi + rot],
    ]
  )
  F = 2 * np.array([[beta + p.f_w, -beta], [-beta, beta]])
  G = np.array([[0.0, 0.0], [0.0, -p.M * p.g * L]])
  H = alpha * np.array([[1.0, 1.0], [-1.0, -1.0]])
  I = 0.5 * p.m * p.W**2 + Jphi + p.W**2 / (2 * p.R**2) * (Jw + p.n**2 * p.J_m)
  if with_wheel_diametral_inertia:
    I += 2 * p.m * p.R**2 / 4  # the disk wheels' diametral inertia this model adds
  J = p.W**2 / (2 * p.R**2) * (beta + p.f_w)
  K = p.W / (2 * p.R) * alpha
  return E, F, G, H, I, J, K


@pytest.mark.parametrize("pname", list(PARAM_SETS))
def test_linear_model_equals_yamamotos_closed_form(pname):
  p = PARAM_SETS[pname]
  A, B, _ = analytic.linearize(p)
  E, F, G, H, I, J, K = _yamamoto_linear(p)
  Einv = np.linalg.inv(E)
  # sagittal x_s = [theta, psi, theta', psi']
  A_s = np.block([[np.zeros((2, 2)), np.eye(2)], [-Einv @ G, -Einv @ F]])
  B_s = np.vstack([np.zeros((2, 2)), Einv @ H])
  s = [0, 1, 2, 3]
  assert _rel(A[np.ix_(s, s)], A_s) <= 1e-12
  assert _rel(B[s], B_s) <= 1e-12
  # yaw x_y = [phi, phi']
  yv = [4, 5]
  assert _rel(A[np.ix_(yv, yv)], [[0, 1], [0, -J / I]]) <= 1e-12
  assert _rel(B[yv], [[0, 0], [-K / I, K / I]]) <= 1e-12
  # decoupled at upright
  assert np.all(A[np.ix_(s, yv)] == 0) and np.all(A[np.ix_(yv, s)] == 0)
  # the linearisation at psi = phi' = 0 agrees with the mass matrix there
  E_model = analytic.mass_matrix(p, 0.0)
  assert _rel(E_model[:2, :2], E) <= 1e-12 and E_model[2, 2] == pytest.approx(I, rel=1e-12)


def test_nxtway_poles():
  p = PARAM_SETS["nxtway"]
  A, _, _ = analytic.linearize(p)
  sag = np.sort(np.linalg.eigvals(A[:4, :4]).real)
  # Yamamoto's NXTway-GS: 0 (theta), +7.44, -6.52, -241 rad/s; all real
  assert np.all(np.abs(np.linalg.eigvals(A[:4, :4]).imag) < 1e-9)
  expected = [-241.0, -6.52, 0.0, 7.44]
  for got, want in zip(sag, expected):
    if want == 0.0:
      assert abs(got) < 1e-9
    else:
      assert float(f"{got:.3g}") == want, (got, want)
  # yaw: 0 and -J/I; Yamamoto's -95.6 without the wheels' diametral inertia,
  # -94.1 with it (what this model and MuJoCo have)
  yaw = np.sort(np.linalg.eigvals(A[4:, 4:]).real)
  assert abs(yaw[1]) < 1e-12
  assert float(f"{yaw[0]:.3g}") == -94.1
  _, _, _, _, I0, J0, _ = _yamamoto_linear(p, with_wheel_diametral_inertia=False)
  assert float(f"{-J0 / I0:.3g}") == -95.6


def test_output_matrix_picks_theta_psi_phi():
  C = analytic.output_matrix()
  x = np.arange(6.0) + 1
  np.testing.assert_array_equal(C @ x, [1.0, 2.0, 5.0])


@pytest.mark.parametrize("Ts", [0.1, 0.01, 0.004])
def test_discretize_equals_expm(Ts):
  p = PARAM_SETS["nxtway"]
  A, B, C = analytic.linearize(p)
  aug = np.zeros((8, 8))
  aug[:6, :6] = A
  aug[:6, 6:] = B
  ex = scipy.linalg.expm(aug * Ts)
  Ad, Bd, Cd = analytic.discretize(p, Ts)
  assert _rel(Ad, ex[:6, :6]) <= 1e-10
  assert _rel(Bd, ex[:6, 6:]) <= 1e-10
  np.testing.assert_array_equal(Cd, C)


def test_discretized_unstable_pole():
  # SEED_NOTES: at Ts = 0.1 s the unstable pole maps to exp(7.44 * 0.1) = 2.10
  Ad, _, _ = analytic.discretize(PARAM_SETS["nxtway"], 0.1)
  assert float(f"{np.max(np.abs(np.linalg.eigvals(Ad))):.3g}") == 2.10


@pytest.mark.parametrize("Ts", [0.0, -0.1, float("nan"), float("inf"), "0.1", True])
def test_discretize_refuses_bad_period(Ts):
  with pytest.raises(InputError, match="Ts"):
    analytic.discretize(PARAM_SETS["nxtway"], Ts)


@pytest.mark.parametrize("n", [1.0, 1e4, 1e8, 1e12])
def test_sagittal_determinant_keeps_its_precision_with_heavy_rotors(n):
  # det(D_s) = (a + r)(c + r) - (b - r)^2 cancels to noise once the rotors'
  # r = 2 n^2 J_m dwarf the body; params.sagittal_det expands it into
  # positive terms. Reference: exact rational arithmetic on the fields.
  from fractions import Fraction as F

  p = RobotParams(n=n)
  m, R, M, L, Jm, nn = (F(v) for v in (p.m, p.R, p.M, p.H, p.J_m, p.n))
  L = L / 2
  r = 2 * nn**2 * Jm
  a = (2 * m + M) * R**2 + 2 * (m * R**2 / 2) + r
  c = M * L**2 + M * L**2 / 3 + r
  b = M * L * R - r
  exact = a * c - b * b
  assert abs(F(sagittal_det(p)) - exact) / exact < 1e-14
  # the linear model built on it stays finite and consistent with the dynamics
  A, B, _ = analytic.linearize(p)
  assert np.all(np.isfinite(A)) and np.all(np.isfinite(B))


@pytest.mark.filterwarnings("error")
def test_discretize_names_ts_when_the_zoh_model_overflows():
  with pytest.raises(InputError) as e:
    analytic.discretize(PARAM_SETS["nxtway"], 1e6)
  assert "Ts = 1e+06 s" in str(e.value) and "7.44" in str(e.value)
  with pytest.raises(InputError) as e:
    analytic.discretize(RobotParams(K_t=1e300), 0.1)
  assert "'K_t' = 1e+300" in str(e.value) and "fastest pole" in str(e.value)
