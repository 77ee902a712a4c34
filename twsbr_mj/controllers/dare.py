"""The discrete algebraic Riccati equation on a model's controllable subspace.

Wang's velocity form (x_a = [dx_m; y], 3 outputs, 2 inputs) has more outputs
than inputs, and its augmented model has an uncontrollable mode at exactly 1:
a left eigenvector v with v' A = v' and v' B = 0 (for this robot
v' x_a = y_psi - 0.506 dpsi - 0.069 d(theta') - 0.145 d(psi'), a quantity no
input sequence changes). The DARE on the full model then has no stabilising
solution (scipy's ``solve_discrete_are`` and python-control's ``dlqr`` both
fail on it), although every controllable direction can be regulated.

:func:`controllable_dare` splits the state space into the controllable
subspace (an orthonormal basis of the range of the controllability matrix)
and its complement, solves the DARE on the controllable part and lifts the
solution back: K = Kc Tc', P = Tc Pc Tc'. P is the optimal cost-to-go for
every initial state in the controllable subspace; the uncontrollable
direction carries no weight (it is not regulated and costs nothing the input
could change).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twsbr_mj.controllers.base import DesignError
from twsbr_mj.core import diskcache

# singular values of the controllability matrix below this fraction of the
# largest are taken as zero (the uncontrollable mode of the velocity form sits
# at 1e-16 of it; the smallest controllable one of the robot near 1e-3)
RANK_TOL = 1e-10


@dataclasses.dataclass(frozen=True)
class DARESolution:
  """The LQR of x(k+1) = A x + B u with cost sum x'Qx + u'Ru on its controllable part.

  Attributes:
    P: (n, n) cost-to-go x' P x from a state in the controllable subspace.
    K: (nu, n) optimal feedback u = -K x (zero on the uncontrollable directions).
    basis: (n, nc) orthonormal basis Tc of the controllable subspace.
    n_uncontrollable: n - nc.
    radius: spectral radius of the closed loop on the controllable subspace
      (< 1: the feedback stabilises every controllable mode).
  """

  P: np.ndarray
  K: np.ndarray
  basis: np.ndarray
  n_uncontrollable: int
  radius: float


def controllable_basis(A: np.ndarray, B: np.ndarray, *, tol: float = RANK_TOL) -> np.ndarray:
  """An orthonormal basis (n, nc) of the controllable subspace of (A, B).

  The range of [B, A B, ..., A^(n-1) B], each block normalised so that an
  unstable A does not drown the early blocks, by SVD with relative
  threshold ``tol``.
  """
  n = A.shape[0]
  blocks, blk = [], B
  for _ in range(n):
    scale = np.linalg.norm(blk)
    blocks.append(blk / scale if scale > 0 else blk)
    blk = A @ blk
  U, s, _ = np.linalg.svd(np.hstack(blocks))
  rank = int(np.sum(s > tol * s[0])) if s.size and s[0] > 0 else 0
  return U[:, :rank]


def controllable_dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> DARESolution:
  """Solve the DARE of (A, B, Q, R) on the controllable subspace (module docstring).

  A (n, n), B (n, nu), Q (n, n) symmetric PSD, R (nu, nu) positive definite.
  Raises :class:`DesignError` if the restricted problem has no stabilising
  solution (an unobservable, unstable controllable mode).
  """
  Tc = controllable_basis(A, B)
  nc = Tc.shape[1]
  if nc == 0:
    raise DesignError("the model has no controllable direction: no LQR can be designed")
  Ac, Bc, Qc = Tc.T @ A @ Tc, Tc.T @ B, Tc.T @ Q @ Tc
  Qc = (Qc + Qc.T) / 2
  try:
    (Pc,) = diskcache.arrays(
      "dare.solve_discrete_are", (Ac, Bc, Qc, R), lambda: (_scipy().solve_discrete_are(Ac, Bc, Qc, R),)
    )
  except (np.linalg.LinAlgError, ValueError) as e:
    raise DesignError(
      f"the Riccati equation on the controllable subspace has no stabilising solution ({e})"
    ) from None
  Pc = (Pc + Pc.T) / 2
  Kc = np.linalg.solve(R + Bc.T @ Pc @ Bc, Bc.T @ Pc @ Ac)
  radius = float(np.abs(np.linalg.eigvals(Ac - Bc @ Kc)).max())
  if not np.isfinite(radius) or radius >= 1.0:
    raise DesignError(
      f"the Riccati solution on the controllable subspace does not stabilise "
      f"it (closed-loop spectral radius {radius:.4g})"
    )
  return DARESolution(
    P=Tc @ Pc @ Tc.T, K=Kc @ Tc.T, basis=Tc, n_uncontrollable=A.shape[0] - nc, radius=radius
  )


# --- python-control's LQR/LQE entry points, without python-control --------------------
# python-control costs ~1 s to import (scipy.signal, matplotlib) and, without slycot, its
# dlqr/lqr/dlqe are these SciPy calls: the same operations in the same order give the
# same floats (tests/controllers/test_dare.py checks them against python-control).
# scipy.linalg itself costs ~0.3 s to import: a process's first design of each kind may
# come from the disk, the floats a previous process computed (twsbr_mj.core.diskcache).


def _scipy():
  """scipy.linalg, imported when a design has to be computed."""
  import scipy.linalg

  return scipy.linalg


def dlqr(
  A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Discrete LQR of x(k+1) = A x + B u, cost sum x'Qx + u'Ru: (K (m, n), S (n, n), E (n,)).

  u = -K x; S the Riccati solution; E the closed-loop eigenvalues of A - B K.
  python-control's ``dlqr(A, B, Q, R)`` (a zero cross weight). SciPy's
  errors (ValueError, LinAlgError) pass through.
  """
  A, B, Q, R = (np.array(M, ndmin=2, dtype=float) for M in (A, B, Q, R))
  return _dare(A, B, Q, R, np.zeros((Q.shape[0], R.shape[1])))


def lqr(
  A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Continuous LQR of x' = A x + B u, cost int x'Qx + u'Ru: (K (m, n), S (n, n), E (n,)).

  python-control's ``lqr(A, B, Q, R)``; SciPy's errors pass through.
  """
  A, B, Q, R = (np.array(M, ndmin=2, dtype=float) for M in (A, B, Q, R))
  K, X, E = diskcache.arrays("dare.lqr", (A, B, Q, R), lambda: _lqr(A, B, Q, R))
  return K, X, E


def _lqr(A, B, Q, R):
  X = _scipy().solve_continuous_are(A, B, Q, R)
  K = np.linalg.solve(R, B.T @ X)
  E, _ = np.linalg.eig(A - B @ K)
  return K, X, E


def dlqe(
  A: np.ndarray, G: np.ndarray, C: np.ndarray, QN: np.ndarray, RN: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Steady-state Kalman gain of x(k+1) = A x + G w, y = C x + v, cov(w) = QN,
  cov(v) = RN: (L (n, p), P (n, n) the a-priori covariance, E (n,)).

  python-control's ``dlqe(A, G, C, QN, RN)``: the DARE of the dual system.
  """
  A, G, C, QN, RN = (np.array(M, ndmin=2, dtype=float) for M in (A, G, C, QN, RN))
  LT, P, E = _dare(np.array(A.T, ndmin=2), np.array(C.T, ndmin=2), np.array(G @ QN @ G.T, ndmin=2), RN, None)
  return LT.T, P, E


def _dare(A, B, Q, R, S):
  """(G, X, L) of python-control's ``dare(A, B, Q, R, S)`` by its SciPy method."""
  G, X, L = diskcache.arrays("dare.dare", (A, B, Q, R, S), lambda: _scipy_dare(A, B, Q, R, S))
  return G, X, L


def _scipy_dare(A, B, Q, R, S):
  linalg = _scipy()
  X = linalg.solve_discrete_are(A, B, Q, R, e=None, s=S)
  rhs = B.T @ X @ A if S is None else B.T @ X @ A + S.T
  G = linalg.solve(B.T @ X @ B + R, rhs)
  L = linalg.eigvals(A - B @ G)
  return G, X, L
