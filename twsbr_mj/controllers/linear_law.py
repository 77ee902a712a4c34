"""A controller's unconstrained law as a linear system, and its closed loop on a robot.

Each controller, with no bound active and a zero reference, is a linear
system from the state it is given to the input it returns:

    xi(k+1) = Ac xi(k) + Bc x(k),   u(k) = Cc xi(k) + Dc x(k)

(:func:`realisation`): a static gain has no xi; the MPC's xi = [x(k-1),
u(k-1)] (its unconstrained minimiser is linear in them), with an explicit
disturbance model the estimate too; the tube's xi = [z, planner's xi], with
its observer the observer's memory too; the delay predictor adds the held input. Closing it
around a robot's ZOH model at Ts, with a delay d (the held input enters
over d), gives the closed loop whose spectral radius
(:func:`spectral_radius`) tells whether the law is linearly stable on that
robot: > 1 is a fall or a limit cycle, whatever the bounds do.
"""

from __future__ import annotations

import functools

import numpy as np

from twsbr_mj.controllers.delay import zoh
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

NX, NU = analytic.NX, analytic.NU


def _static(K: np.ndarray):
  return np.zeros((0, 0)), np.zeros((0, NX)), np.zeros((NU, 0)), -np.asarray(K, dtype=float)


def _mpc_gains(ctrl):
  """(Gx, Gxp, Gu): the unconstrained first move du = Gx x + Gxp x_prev + Gu u_prev,
  x_prev what the velocity form is given as x(k-1)."""
  qp = ctrl.hard_qp if ctrl.hard_qp is not None else ctrl.qp
  nv = qp.nv
  G = -np.linalg.solve(qp.P[:nv, :nv], qp.Gq[:nv])  # v* = G w, bounds inactive
  if qp.formulation == "prestabilised":
    L = qp.M0 + qp.Mv @ G  # the first move
  else:
    L = G[:NU]
  lay = qp.layout
  return L[:, lay.x], L[:, lay.x_prev], L[:, lay.u_prev]


def _mpc(ctrl):
  """The MPC's unconstrained law: du = Gx x + Gxp x_prev + Gu u_prev, u = u_prev + du.

  xi = [x(k-1) (6), u(k-1) (2)], with the observer d_hat (2) too; with an
  explicit disturbance model x_prev is the observer's
  (:meth:`~.disturbance.InputDisturbanceObserver.linear`).
  """
  Gx, Gxp, Gu = _mpc_gains(ctrl)
  obs = ctrl.observer
  if obs is None:  # x_prev = x(k-1)
    Ac = np.zeros((NX + NU, NX + NU))
    Ac[NX:, :NX] = Gxp
    Ac[NX:, NX:] = np.eye(NU) + Gu
    Bc = np.vstack([np.eye(NX), Gx])
    Cc = np.hstack([Gxp, np.eye(NU) + Gu])
    return Ac, Bc, Cc, Gx
  (D_xi, D_x), (P_xi, P_x) = obs.linear()  # over [x(k-1), u(k-1), d_hat(k-1)]
  # disturbance = "none": d_hat = 0 throughout, not a state (its pole would be at 1)
  n = NX + 2 * NU if obs.estimate else NX + NU
  P_xi = P_xi[:, :n]
  E_u = np.zeros((NU, n))
  E_u[:, NX : NX + NU] = np.eye(NU)
  U_xi = E_u + Gxp @ P_xi + Gu @ E_u  # u = U_xi xi + U_x x
  U_x = Gx + Gxp @ P_x
  Ac = np.vstack([np.zeros((NX, n)), U_xi])
  Bc = np.vstack([np.eye(NX), U_x])
  if obs.estimate:
    Ac, Bc = np.vstack([Ac, D_xi]), np.vstack([Bc, D_x])
  return Ac, Bc, U_xi, U_x


def _tube(ctrl):
  """xi = [z, planner xi]: v = Cp xp + Dp z, z+ = A0 z + B0 v, u = v - K (x - z)."""
  if ctrl.observer is not None:
    return _tube_observed(ctrl)
  Ap, Bp, Cp, Dp = realisation(ctrl.planner)
  A0, B0, K = ctrl.Ad, ctrl.Bd, ctrl.K
  npl = Ap.shape[0]
  n = NX + npl
  Ac = np.zeros((n, n))
  Ac[:NX, :NX] = A0 + B0 @ Dp
  Ac[:NX, NX:] = B0 @ Cp
  Ac[NX:, :NX] = Bp
  Ac[NX:, NX:] = Ap
  Bc = np.zeros((n, NX))
  Cc = np.hstack([Dp + K, Cp])
  return Ac, Bc, Cc, -K


def _tube_observed(ctrl):
  """The tube with its disturbance observer: xi = [z (6), z(k-1) (6), v(k-1) (2),
  x(k-1) (6), u(k-1) (2), d_hat(k-1) (2)];

      d = the tube's observer on [x(k-1), u(k-1), d_hat(k-1)] and x
      v = v(k-1) + Gx z + Gxp zp + Gu v(k-1), zp the planner's observer (no update,
          given d) on [z(k-1), v(k-1), d] and z
      z+ = A0 z + B0 (v + d),   u = v - K (x - z).

  Each quantity is a pair (its map from xi, its map from x)."""
  Gx, Gxp, Gu = _mpc_gains(ctrl.planner)
  obs, A0, B0, K = ctrl.observer, ctrl.Ad, ctrl.Bd, ctrl.K
  (D_xi, D_x), _ = obs.linear()
  _, (Q_xi, Q_x) = ctrl.planner.observer.linear()  # over [z(k-1), v(k-1), d] and z
  n = 3 * NX + 3 * NU
  iz, izp, ivp, ixp, iup, idp = 0, NX, 2 * NX, 2 * NX + NU, 3 * NX + NU, 3 * NX + 2 * NU

  def pick(start, size):
    E = np.zeros((size, n))
    E[:, start : start + size] = np.eye(size)
    return E

  Z, VP = pick(iz, NX), pick(ivp, NU)
  d = (D_xi @ pick(ixp, NX + 2 * NU), D_x)
  # the planner's memory [z(k-1), v(k-1)] and the given d, then z
  zp = (
    Q_xi[:, : NX + NU] @ np.vstack([pick(izp, NX), VP]) + Q_xi[:, NX + NU :] @ d[0] + Q_x @ Z,
    Q_xi[:, NX + NU :] @ d[1],
  )
  v = (VP + Gx @ Z + Gxp @ zp[0] + Gu @ VP, Gxp @ zp[1])
  u = (v[0] + K @ Z, v[1] - K)
  Ac = np.zeros((n, n))
  Bc = np.zeros((n, NX))
  Ac[iz:izp] = A0 @ Z + B0 @ (v[0] + d[0])
  Bc[iz:izp] = B0 @ (v[1] + d[1])
  Ac[izp:ivp] = Z
  Ac[ivp:ixp], Bc[ivp:ixp] = v
  Bc[ixp:iup] = np.eye(NX)  # x(k-1) <- x
  Ac[iup:idp], Bc[iup:idp] = u
  Ac[idp:], Bc[idp:] = d
  return Ac, Bc, u[0], u[1]


def _compensated(ctrl):
  """xi = [inner xi, u_held]: x_hat = Phi x + Gamma u_held, the inner law on x_hat."""
  Ai, Bi, Ci, Di = realisation(ctrl.inner)
  Phi, Gam = ctrl.Phi, ctrl.Gamma
  ni = Ai.shape[0]
  n = ni + NU
  Ac = np.zeros((n, n))
  Ac[:ni, :ni] = Ai
  Ac[:ni, ni:] = Bi @ Gam
  Ac[ni:, :ni] = Ci
  Ac[ni:, ni:] = Di @ Gam
  Bc = np.vstack([Bi @ Phi, Di @ Phi])
  Cc = np.hstack([Ci, Di @ Gam])
  return Ac, Bc, Cc, Di @ Phi


def realisation(ctrl):
  """(Ac, Bc, Cc, Dc) of ``ctrl``'s unconstrained law (module docstring).

  Known: the tube (``planner``), the delay predictor (``inner``), the MPC
  (``qp``), a static gain (``K``); a controller's own ``linear_law()``
  comes first. Anything else: a TypeError naming its class.
  """
  own = getattr(ctrl, "linear_law", None)
  if callable(own):
    return own()
  if hasattr(ctrl, "inner") and hasattr(ctrl, "Phi"):
    return _compensated(ctrl)
  if hasattr(ctrl, "planner"):
    return _tube(ctrl)
  if hasattr(ctrl, "qp") and hasattr(ctrl.qp, "Gq"):
    return _mpc(ctrl)
  if hasattr(ctrl, "K"):
    return _static(ctrl.K)
  raise TypeError(f"no linear law known for a {type(ctrl).__name__}")


def closed_loop(ctrl, params: RobotParams, *, delay: float = 0.0) -> np.ndarray:
  """The closed-loop matrix of ``ctrl``'s law on robot ``params`` (its ZOH model
  at the controller's Ts), the input reaching the motors ``delay`` [s] late.

  State [x (6), u_last (2), xi]; with no delay u_last is a dead state (poles at 0).
  """
  Ad, Bnew, Bold = _delayed_model(params, float(ctrl.Ts), float(delay))
  Ac, Bc, Cc, Dc = realisation(ctrl)
  nc = Ac.shape[0]
  n = NX + NU + nc
  M = np.zeros((n, n))
  # u = Cc xi + Dc x
  M[:NX, :NX] = Ad + Bnew @ Dc
  M[:NX, NX : NX + NU] = Bold
  M[:NX, NX + NU :] = Bnew @ Cc
  M[NX : NX + NU, :NX] = Dc
  M[NX : NX + NU, NX + NU :] = Cc
  M[NX + NU :, :NX] = Bc
  M[NX + NU :, NX + NU :] = Ac
  return M


@functools.lru_cache(maxsize=64)
def _delayed_model(params: RobotParams, Ts: float, d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """(Ad, B_new, B_old) of robot ``params`` over a period Ts [s] whose input
  arrives d [s] late (read only: remembered, a campaign asks once per
  controller of a robot)."""
  A, B, _ = analytic.linearize(params)
  Ad, Bnew = zoh(A, B, Ts - d)  # the new input over the rest of the period
  Phi_d, Bold_d = zoh(A, B, d)  # the held input over the first d
  out = (Ad @ Phi_d, Bnew, Ad @ Bold_d)
  for a in out:
    a.flags.writeable = False
  return out


def spectral_radius(ctrl, params: RobotParams, *, delay: float = 0.0) -> float:
  """max |eig| of :func:`closed_loop` (< 1: the unconstrained law is stable on ``params``)."""
  return float(np.abs(np.linalg.eigvals(closed_loop(ctrl, params, delay=delay))).max())
