"""A tube MPC: a smooth nominal plan, and a robust gain that keeps the robot near it.

Structure (../shared/docs/ROBUST_NOTES.md, "Tube MPC"):

* **Planner.** The prestabilised MPC (:class:`~.mpc.MPCController`) with a
  smooth cost (R_du = 1000), its pitch bound tightened by a back-off (40 %)
  and its input bound tightened (4.5 V). It plans on its *own* nominal-model
  state z, which starts at the first measured state after ``reset()`` and is
  then advanced with the planner's own input, z(k+1) = Ad z(k) + Bd v(k),
  never reset from x.
* **Robot input.** u = v - K_rob (x - z), clipped at ``u_limit`` (5 V); K_rob
  the robust gain (:mod:`.robust_gain`: min-max spectral radius over the
  parameter box) or dlqr's (``gain = "dlqr"``).

With no bound active the loop is block triangular in (z, e = x - z): the
planner's loop on the nominal model, and e(k+1) = (A - B K_rob) e(k) plus
terms in z and v that vanish on the nominal robot. So the tube is linearly
stable on every robot on which A - B K_rob is (:func:`~.linear_law.spectral_radius`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from twsbr_mj.controllers import robust_gain as rg
from twsbr_mj.controllers.base import DEFAULT_TS, ControlInfo, DesignError
from twsbr_mj.controllers.disturbance import InputDisturbanceObserver, check_pole
from twsbr_mj.core import validators
from twsbr_mj.core.choices import TUBE_DISTURBANCE_MODELS, TUBE_GAINS, TUBE_OBSERVER_POLE
from twsbr_mj.robot.params import RobotParams

GAINS = TUBE_GAINS


@dataclasses.dataclass(frozen=True)
class TubeSettings:
  """The tube MPC's options (defaults: the prototype's), validated on construction.

  Attributes:
    Ts: control period [s].
    p, m: the planner's prediction and control horizons [periods] (m None: p).
    Qy: the planner's output weight (scalar, (3,) or (3, 3), as :class:`~.mpc_settings.MPCSettings`).
    R_du: the planner's move weight (1000: a smooth plan).
    terminal_cost: the planner's LQR cost-to-go at the horizon's end.
    psi_limit: the pitch bound the tube is judged by [rad] (None: no bound).
    psi_backoff: the planner keeps psi_limit (1 - psi_backoff) (0.4).
    plan_u_limit: the planner's input bound [V] (4.5: headroom for the correction).
    u_limit: the clip of the robot's input u = v - K (x - z) [V] (5).
    gain: "robust" (:func:`~.robust_gain.design_robust_gain`) or "dlqr".
    box, n_random, seed: the robust gain's design set (:class:`~.robust_gain.RobustGainSettings`).
    solver: the planner's QP solver ("auto", "daqp", "osqp").
    disturbance: "none" (the plan on the nominal model) or "observer": an
      input-disturbance observer on the robot's x and u (:mod:`.disturbance`)
      whose estimate d_hat the plan and z take into account,
      z(k+1) = Ad z + Bd (v + d_hat), so that the robot's error to z is
      offset-free: e(k+1) = (A - B K_rob) e(k) + B (d - d_hat) on the
      nominal robot with a constant input disturbance d.
    observer_pole: the observer's error pole per period, in [0, 1); default
      0.95, slower than the MPC's 0.9: at 0.95 the tube's loop is linearly
      stable on all 64 corners of the box, at 0.9 not on one
      (:data:`~twsbr_mj.core.choices.TUBE_OBSERVER_POLE`).
  """

  Ts: float = DEFAULT_TS
  p: int = 30
  m: int | None = None
  Qy: Any = 1.0
  R_du: Any = 1000.0
  terminal_cost: bool = True
  psi_limit: float | None = 0.01
  psi_backoff: float = 0.4
  plan_u_limit: float | None = 4.5
  u_limit: float | None = 5.0
  gain: str = "robust"
  box: Any = rg.DEFAULT_BOX  # ((name, spread), ...) or a mapping; stored as pairs
  n_random: int = rg.DEFAULT_N_RANDOM
  seed: int = rg.DEFAULT_SEED
  solver: str = "auto"
  disturbance: str = "none"
  observer_pole: float = TUBE_OBSERVER_POLE

  def __post_init__(self):
    put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
    put("Ts", validators.seconds("Ts", self.Ts, error=DesignError))
    put("p", validators.positive_int("p", self.p, error=DesignError))
    put("m", self.p if self.m is None else validators.positive_int("m", self.m, error=DesignError))
    put("u_limit", validators.optional_positive("u_limit", self.u_limit, unit="V", error=DesignError))
    put(
      "plan_u_limit",
      validators.optional_positive("plan_u_limit", self.plan_u_limit, unit="V", error=DesignError),
    )
    put("gain", validators.choice("gain", self.gain, GAINS, error=DesignError))
    put(
      "disturbance",
      validators.choice("disturbance", self.disturbance, TUBE_DISTURBANCE_MODELS, error=DesignError),
    )
    put("observer_pole", check_pole("observer_pole", self.observer_pole, error=DesignError))
    # the gain's own settings check box, n_random and seed (and store the box as pairs)
    gs = self.gain_settings()
    put("box", gs.box)

  def gain_settings(self) -> rg.RobustGainSettings:
    return rg.RobustGainSettings(Ts=self.Ts, box=self.box, n_random=self.n_random, seed=self.seed)

  def planner_options(self) -> dict:
    """The planner's :class:`~.mpc_settings.MPCSettings` fields."""
    return {
      "Ts": self.Ts,
      "p": self.p,
      "m": self.m,
      "formulation": "prestabilised",
      "Qy": self.Qy,
      "R_du": self.R_du,
      "terminal_cost": self.terminal_cost,
      "psi_limit": self.psi_limit,
      "psi_backoff": self.psi_backoff,
      "u_limit": self.plan_u_limit,
      "solver": self.solver,
      # with the tube's observer the planner predicts with the tube's estimate (given
      # per call); without, its velocity form on z, whose implicit disturbance is 0
      "disturbance": "none" if self.disturbance == "observer" else "implicit",
    }

  def as_dict(self) -> dict:
    out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
    out["box"] = {n: s for n, s in self.box}
    out["Qy"] = np.asarray(self.Qy, dtype=float).tolist()
    out["R_du"] = np.asarray(self.R_du, dtype=float).tolist()
    return out


class TubeController:
  """The tube MPC (module docstring), called once per control period.

  Args:
    params: the nominal robot (planner model and gain design).
    config: a :class:`TubeSettings`; keyword ``options`` are its fields.

  Attributes:
    planner: the :class:`~.mpc.MPCController` on the nominal state.
    K (2, 6): the correction gain; gain_design: the :class:`~.robust_gain.RobustGain` (None for dlqr).
    z: (6,) the nominal state the next call plans from (None before the first call).
  """

  def __init__(self, params: RobotParams | None = None, *, config: TubeSettings | None = None, **options):
    from twsbr_mj.controllers.lqr import design_lqr
    from twsbr_mj.controllers.mpc import MPCController

    if config is None:
      config = TubeSettings(**options)
    elif options:
      config = dataclasses.replace(config, **options)
    self.config = cfg = config
    self.params = params if params is not None else RobotParams()
    self.planner = MPCController(self.params, **cfg.planner_options())  # its InputErrors name the field
    if cfg.gain == "robust":
      self.gain_design = rg.design_robust_gain(self.params, cfg.gain_settings())
      self.K = self.gain_design.K
    else:
      self.gain_design = None
      self.K = design_lqr(self.params, Ts=cfg.Ts).K
    self.Ad, self.Bd = self.planner.Ad, self.planner.Bd
    self._u_limit = cfg.u_limit
    self.observer = (
      InputDisturbanceObserver(self.Ad, self.Bd, pole=cfg.observer_pole)
      if cfg.disturbance == "observer"
      else None
    )
    self._v_supply = float(self.params.v_supply)
    self.reset()

  Ts = property(lambda self: self.config.Ts)
  preview = property(lambda self: self.config.p)
  u_limit = property(lambda self: self.config.u_limit)
  psi_limit = property(lambda self: self.config.psi_limit)

  @property
  def name(self) -> str:
    cfg = self.config
    parts = [f"tube MPC N={cfg.p}"]
    if cfg.u_limit is not None:
      parts.append(f"|u|<={cfg.u_limit:g} V")
    if cfg.psi_limit is not None:
      parts.append(f"|psi|<={cfg.psi_limit:g} rad ({cfg.psi_backoff * 100:g}% back-off)")
    parts.append(f"{cfg.gain} gain")
    if cfg.disturbance == "observer":
      parts.append(f"disturbance observer (pole {cfg.observer_pole:g})")
    return ", ".join(parts)

  def settings(self) -> dict:
    out = {"type": "tube", **self.config.as_dict(), "K": self.K.tolist()}
    if self.gain_design is not None:
      out["worst_rho"] = self.gain_design.worst_rho
    return out

  def reset(self) -> None:
    self.planner.reset()
    self.z: np.ndarray | None = None
    # the observer's memory: x(k-1), the input the motors got at k-1, d_hat(k-1)
    self.x_prev: np.ndarray | None = None
    self.u_prev = np.zeros(self.Bd.shape[1])
    self.d_hat = np.zeros(self.Bd.shape[1])

  def __call__(self, t: float, x: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, ControlInfo]:
    z = self.z
    if z is None:
      z = np.array(x, dtype=float)  # the plan starts where the robot is, then runs on its own
    obs = self.observer
    if obs is None:
      v, info = self.planner(t, z, ref)  # info: a fresh ControlInfo of the planner's call
      self.z = np.dot(self.Ad, z) + np.dot(self.Bd, v)
    else:
      x = np.array(x, dtype=float)
      if self.x_prev is not None:
        self.d_hat = obs.update(self.d_hat, obs.residual(x, self.x_prev, self.u_prev))
      v, info = self.planner(t, z, ref, disturbance=self.d_hat)
      self.z = np.dot(self.Ad, z) + np.dot(self.Bd, v + self.d_hat)
    u = v - np.dot(self.K, x - z)
    lim = self._u_limit
    if lim is not None and (abs(u[0]) > lim or abs(u[1]) > lim):
      np.clip(u, -lim, lim, out=u)
      info.saturated = True  # also True when the plan met its own bound
    if obs is not None:  # what the motors get: u within the driver's supply clip
      self.x_prev = x
      self.u_prev = np.clip(u, -self._v_supply, self._v_supply)
    return u, info
