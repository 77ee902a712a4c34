"""The MPC's memory, estimated before anything is built (pure arithmetic).

The condensed QP is dense and built once (:mod:`.mpc_prediction`,
:mod:`.mpc_formulation`, :mod:`.qp`); its size grows with the square of the
horizons. :func:`estimate` adds up the arrays those modules allocate, in
doubles, with n states, ny outputs, nu inputs, prediction horizon p and
control horizon m:

    na = n + ny,  nw = 2 n + p ny + nu + 1 (the parameter vector w),
    nv = m nu (decision variables),  nz = nv (+ 1 slack with a pitch bound),
    nb = nu m (velocity form) or nu p (prestabilised): rows per input or
    move bound,  nc = nb per input/move bound (+ 2 p + 1 soft pitch rows).

* the prediction, kept: (p (ny + nu) + na) (nw + nv) (outputs, moves and
  terminal error, affine in [w; v]);
* building one QP, at its peak: the stacked weights kron(I_p, Qy),
  kron(I_p, R_du), kron(I_p, R_u) and the summation matrix S, (p ny)^2 +
  3 (p nu)^2; the output errors and the input terms, p nw (ny + 3 nu) +
  p nu nv; the gradient map and its products, nv (p ny + 4 nw); then the
  constraint blocks and their stacked copies, 2 nc (nz + 2 nw) (+ 3 p nw of
  pitch-row scratch);
* the QP, kept: P nz^2, q's map nz nw, A and l's and u's maps nc (nz + 2 nw);
  with a pitch bound a second, hard-bounded QP (nz = nv, nc with p pitch
  rows) is built while the first is kept;
* the conditioning guard: 2 nv^2 (the Hessian's copies in the SVD);
* the solver: closed form nz^2 + 3 nz nw (the LU copy, the right-hand side,
  the gain); per DAQP stage its data map (nz + nc + unpaired rows) nw and the
  workspace, 1.5 nz^2 + nz nc (R^-1, the LDL' factor, the transformed
  constraints); per OSQP stage the preconditioner and its inverse 4 nz^2,
  the data maps 2 nc nw + 2 nz nw + (nz + nc + unpaired) nw, the
  preconditioned constraints dense and sparse 4 nc nz, and OSQP's own copy,
  KKT matrix and factor, 6 nc nz + nz^2 + min(nc, nz)^2.

The peak is the prediction plus the largest of the phases (building,
building the hard QP beside the soft one, the guard and the solver beside
the kept QPs). Measured against tracemalloc's peak while the controller is
built (tests/controllers/test_mpc_memory.py) it is within a factor 1.5 on
both formulations, with and without bounds, DAQP and OSQP. The dominant term
is quadratic in p: about 500 p^2 bytes without bounds at small m
(0.5 GB at p = 1000, 50 GB at p = 10000).
"""

from __future__ import annotations

from typing import NamedTuple

from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import analytic

# Default memory limit of one MPC [bytes]: a controller whose estimated peak
# exceeds it is refused before anything is built (MPCSettings.max_memory).
# 2 GiB admits the prestabilised form at N = m = 1000 without bounds
# (about 0.8 GiB) and refuses N = 10000 (about 80 GiB).
DEFAULT_MAX_MEMORY = 2 * 2**30
BYTES = 8  # a double


class MPCSizeError(InputError):
  """The MPC's estimated memory exceeds its limit (one line: the horizons, the
  size, the limit and the remedy)."""


class MemoryEstimate(NamedTuple):
  """Bytes: the peak while the controller is built and what each part keeps."""

  peak: int
  prediction: int
  qp: int
  solver: int


def estimate(
  p: int,
  m: int,
  *,
  formulation: str = "velocity",
  solver: str = "auto",
  u_limit: bool = False,
  du_limit: bool = False,
  psi_limit: bool = False,
  n: int = analytic.NX,
  ny: int = analytic.NY,
  nu: int = analytic.NU,
) -> MemoryEstimate:
  """The memory of an MPC with these horizons and bounds (module docstring).

  ``solver``: "auto", "daqp" or "osqp" (the controller's setting: "auto" is
  the closed form without bounds, DAQP with them); the limits: whether each
  bound is set.
  """
  na = n + ny
  nw = 2 * n + p * ny + nu + 1
  nv = m * nu
  soft = bool(psi_limit)
  nz = nv + (1 if soft else 0)
  nb = (m if formulation == "velocity" else p) * nu
  n_box = nb * (int(bool(u_limit)) + int(bool(du_limit)))
  nc_soft = n_box + (2 * p + 1 if soft else 0)
  nc_hard = n_box + p
  unpaired = 2 * p if soft else 0  # the soft pitch rows: l and u differ beyond the constant

  pred = (p * (ny + nu) + na) * (nw + nv)
  build_locals = (p * ny) ** 2 + 3 * (p * nu) ** 2 + p * nw * (ny + 3 * nu) + p * nu * nv
  g_temps = nv * (p * ny + 3 * nw)
  pitch_scratch = 3 * p * nw if soft else 0

  def keep(nc: int, nzq: int) -> int:
    return nzq * nzq + nzq * nw + nc * (nzq + 2 * nw)

  def build(nc: int, nzq: int) -> int:
    stacking = nzq * nzq + nzq * nw + 2 * nc * (nzq + 2 * nw) + pitch_scratch
    return build_locals + nv * nw + max(g_temps, stacking)

  def stage(nc: int, nzq: int, rows_unpaired: int) -> int:
    data = (nzq + nc + rows_unpaired) * nw
    if backend == "daqp":
      return data + (3 * nzq * nzq) // 2 + nzq * nc
    return (
      data
      + 4 * nzq * nzq
      + 2 * nc * nw
      + 2 * nzq * nw
      + 4 * nc * nzq
      + 6 * nc * nzq
      + nzq * nzq
      + min(nc, nzq) ** 2
    )

  closed_form = solver == "auto" and nc_soft == 0
  backend = "daqp" if solver == "auto" else solver
  guard = 2 * nv * nv
  if closed_form:
    qp = keep(0, nz)
    solve = nz * nz + 3 * nz * nw
    phases = [build(0, nz), qp + max(guard, solve)]
  elif soft:
    qp = keep(nc_soft, nz) + keep(nc_hard, nv)
    solve = stage(nc_soft, nz, unpaired) + stage(nc_hard, nv, 0)
    phases = [build(nc_soft, nz), keep(nc_soft, nz) + build(nc_hard, nv), qp + max(guard, solve)]
  else:
    qp = keep(nc_soft, nz)
    solve = stage(nc_soft, nz, 0)
    phases = [build(nc_soft, nz), qp + max(guard, solve)]
  return MemoryEstimate(
    peak=BYTES * (pred + max(phases)),
    prediction=BYTES * pred,
    qp=BYTES * qp,
    solver=BYTES * solve,
  )


def check(
  p: int,
  m: int,
  *,
  formulation: str,
  solver: str,
  u_limit: bool,
  du_limit: bool,
  psi_limit: bool,
  max_memory: float = DEFAULT_MAX_MEMORY,
) -> MemoryEstimate:
  """:func:`estimate`, refused (:class:`MPCSizeError`) above ``max_memory`` bytes."""
  est = estimate(
    p, m, formulation=formulation, solver=solver, u_limit=u_limit, du_limit=du_limit, psi_limit=psi_limit
  )
  if not est.peak <= max_memory:
    backend = "closed form" if solver == "auto" and not (u_limit or du_limit or psi_limit) else solver
    if backend == "auto":
      backend = "daqp"
    raise MPCSizeError(
      f"MPC horizons p = {p}, m = {m} ({formulation} form, {backend}): the prediction, QP and "
      f"solver would need about {est.peak / 2**30:.3g} GiB of memory (limit "
      f"{max_memory / 2**30:.3g} GiB): shorten --horizon / --control-horizon (p, m)"
    )
  return est
