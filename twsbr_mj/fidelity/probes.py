"""Probes of the MuJoCo robot on the floor: linearisations, mass matrix, step cost.

The contact-free twin (:mod:`twsbr_mj.fidelity.twin`) compares exactly with the
analytic model; these probes measure the real model, whose rolling constraint
is a soft contact, so that ``twsbr validate`` can say how close it comes:

* :func:`transition_at_rest`: ``mjd_transitionFD`` at upright rest;
* :func:`contact_jacobian`: the continuous-time Jacobian recovered from it;
* :func:`period_map`: the map over n physics steps (one control period);
* :func:`state_maps`: the derivatives of the state map between the six
  analytic states and MuJoCo's tangent space;
* :func:`constrained_mass_matrix`: MuJoCo's mass matrix and the velocity map
  of the rolling robot at a pose;
* :func:`step_cost_us`: the wall time of one ``mj_step``.

Tangent-space states are [dqpos (nv), qvel (nv)] (``mj_differentiatePos``),
the layout of ``mjd_transitionFD``; the analytic state is
x = [theta, psi, theta', psi', phi, phi'].
"""

from __future__ import annotations

import copy
import time

import mujoco
import numpy as np

from twsbr_mj.robot.mjmodel import RobotModel

FD_EPS = 1e-6  # finite-difference step: error ~1e-10 relative on these models


def constrained_mass_matrix(
  robot: RobotModel, d: mujoco.MjData, psi: float, phi: float
) -> tuple[np.ndarray, np.ndarray]:
  """MuJoCo's full mass matrix Mq (nv, nv) at pitch ``psi``, yaw ``phi`` [rad],
  and T (nv, 3) with qvel = T [theta', psi', phi'].

  T ^T Mq T is then the mass matrix of the rolling robot, D(q) if the bodies
  are right. ``d`` is scratch data of ``robot`` (overwritten).
  """
  m = robot.model
  rates = (2, 3, 5)  # theta', psi', phi' in x
  T = np.zeros((m.nv, 3))
  for j, i in enumerate(rates):
    x = np.array([0.0, psi, 0.0, 0.0, phi, 0.0])
    x[i] = 1.0
    robot.set_state(d, x)  # qvel is linear in the rates
    T[:, j] = d.qvel
  robot.set_state(d, np.array([0.0, psi, 0.0, 0.0, phi, 0.0]))
  Mq = np.zeros((m.nv, m.nv))
  mujoco.mj_fullM(m, d, Mq)
  return Mq, T


def transition_at_rest(
  robot: RobotModel, *, model: mujoco.MjModel | None = None, eps: float = FD_EPS
) -> tuple[np.ndarray, np.ndarray]:
  """``mjd_transitionFD`` (centered) at upright rest, 0 V.

  Args:
    robot: gives the rest pose (and the model, unless ``model`` is given).
    model: a variant of ``robot.model`` to differentiate instead (e.g. another
      integrator); it is copied, never changed.
  Returns A (2nv+na, 2nv+na), B (2nv+na, nu) in tangent space: the one-step map.
  """
  m = copy.copy(robot.model if model is None else model)
  # the constraint solver otherwise stops at its tolerance, and the finite
  # differences would see its early-exit noise instead of the dynamics
  m.opt.tolerance = 0.0
  rest = robot.make_data()
  robot.set_state(rest, np.zeros(6))
  d = mujoco.MjData(m)
  d.qpos[:] = rest.qpos
  d.qvel[:] = rest.qvel
  d.ctrl[:] = 0.0
  mujoco.mj_forward(m, d)
  n = 2 * m.nv + m.na
  A = np.zeros((n, n))
  B = np.zeros((n, m.nu))
  mujoco.mjd_transitionFD(m, d, eps, True, A, B, None, None)
  return A, B


def contact_jacobian(robot: RobotModel) -> np.ndarray:
  """Continuous-time Jacobian (2nv, 2nv) of the contact model at upright rest.

  mjd_transitionFD on a copy integrated by explicit Euler (its implicit joint
  damping disabled): then v+ = v + dt a(q, v) and q+ = q + dt v+ exactly, so
  the one-step A gives da/dq and da/dv without any integrator error. The
  constrained dynamics themselves do not depend on the integrator.
  """
  m = copy.copy(robot.model)
  m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
  m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
  A, _ = transition_at_rest(robot, model=m)
  nv, dt = m.nv, m.opt.timestep
  J = np.zeros((2 * nv, 2 * nv))
  J[:nv, nv:] = np.eye(nv)
  J[nv:, :nv] = A[nv:, :nv] / dt
  J[nv:, nv:] = (A[nv:, nv:] - np.eye(nv)) / dt
  return J


def n_step_fd(robot: RobotModel, n: int, *, eps: float = FD_EPS) -> tuple[np.ndarray, np.ndarray]:
  """Centered differences of ``n`` mj_steps at upright rest, in tangent space.

  For integrators mjd_transitionFD refuses (RK4). Returns A (2nv, 2nv),
  B (2nv, nu) of the map over the n steps.
  """
  m = copy.copy(robot.model)
  m.opt.tolerance = 0.0
  nv, nu = m.nv, m.nu
  rest = robot.make_data()
  robot.set_state(rest, np.zeros(6))
  d = mujoco.MjData(m)

  def run(dz: np.ndarray, du: np.ndarray) -> np.ndarray:
    mujoco.mj_resetData(m, d)
    d.qpos[:] = rest.qpos
    mujoco.mj_integratePos(m, d.qpos, dz[:nv], 1.0)
    d.qvel[:] = rest.qvel + dz[nv:]
    d.ctrl[:] = du
    mujoco.mj_step(m, d, nstep=n)
    out = np.zeros(2 * nv)
    mujoco.mj_differentiatePos(m, out[:nv], 1.0, rest.qpos, d.qpos)
    out[nv:] = d.qvel
    return out

  A = np.zeros((2 * nv, 2 * nv))
  B = np.zeros((2 * nv, nu))
  zero_u = np.zeros(nu)
  for j in range(2 * nv):
    dz = np.zeros(2 * nv)
    dz[j] = eps
    A[:, j] = (run(dz, zero_u) - run(-dz, zero_u)) / (2 * eps)
  for j in range(nu):
    du = np.zeros(nu)
    du[j] = eps
    B[:, j] = (run(np.zeros(2 * nv), du) - run(np.zeros(2 * nv), -du)) / (2 * eps)
  return A, B


def period_map(robot: RobotModel, n: int) -> tuple[np.ndarray, np.ndarray, str]:
  """The map over ``n`` physics steps at upright rest, inputs held.

  Returns A (2nv, 2nv), B (2nv, nu) in tangent space and how they were
  obtained: the one-step map of mjd_transitionFD composed n times, or, under
  RK4 (which mjd_transitionFD refuses), centered differences of n mj_steps.
  """
  if robot.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
    A, B = n_step_fd(robot, n)
    return A, B, f"centered differences of {n} mj_steps"
  A1, B1 = transition_at_rest(robot)
  AN = np.linalg.matrix_power(A1, n)
  BN = np.zeros_like(B1)
  Ak = np.eye(A1.shape[0])
  for _ in range(n):  # BN = sum_k A1^k B1
    BN += Ak @ B1
    Ak = A1 @ Ak
  return AN, BN, f"(mjd_transitionFD one-step map)^{n}"


def state_maps(robot: RobotModel, *, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
  """E (2nv, 6): analytic x -> MuJoCo tangent state; P (6, 2nv): back.

  Centered differences (step ``h``) of RobotModel.set_state and
  RobotModel.states at upright rest.
  """
  m = robot.model
  nv = m.nv
  d = robot.make_data()
  E = np.zeros((2 * nv, 6))
  for j in range(6):
    ends = []
    for s in (1.0, -1.0):
      x = np.zeros(6)
      x[j] = s * h
      robot.set_state(d, x)
      ends.append((d.qpos.copy(), d.qvel.copy()))
    (qp, vp), (qm, vm) = ends
    dq = np.zeros(nv)
    mujoco.mj_differentiatePos(m, dq, 2 * h, qm, qp)
    E[:nv, j] = dq
    E[nv:, j] = (vp - vm) / (2 * h)
  robot.set_state(d, np.zeros(6))
  q0, v0 = d.qpos.copy(), d.qvel.copy()
  P = np.zeros((6, 2 * nv))
  for j in range(nv):
    cols = []
    for s in (1.0, -1.0):
      dq = np.zeros(nv)
      dq[j] = s * h
      q = q0.copy()
      mujoco.mj_integratePos(m, q, dq, 1.0)
      cols.append(robot.states(q[None], v0[None])[0])
    P[:, j] = (cols[0] - cols[1]) / (2 * h)
    cols = []
    for s in (1.0, -1.0):
      v = v0.copy()
      v[j] += s * h
      cols.append(robot.states(q0[None], v[None])[0])
    P[:, nv + j] = (cols[0] - cols[1]) / (2 * h)
  return E, P


def step_cost_us(robot: RobotModel, *, steps: int = 2000, repeats: int = 3) -> float:
  """Best-of-``repeats`` wall time of one mj_step [us] while balancing near upright."""
  m = robot.model
  d = robot.make_data()
  best = float("inf")
  for _ in range(repeats):
    robot.set_state(d, np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.3]))
    d.ctrl[:] = [0.2, -0.2]
    t0 = time.perf_counter()
    mujoco.mj_step(m, d, nstep=steps)
    best = min(best, (time.perf_counter() - t0) / steps * 1e6)
  return best
