"""The run record: what one run produced, every field declared once.

:data:`COLUMNS` is the one declaration of the run's data: name, rate,
dtype, components (with their viewer names and units) and meaning. Everything
else is derived from it: the NumPy buffers of :class:`RunRecord`, the
protobuf/JSON schemas of the log's viewer channels
(:mod:`twsbr_mj.log.encoding`), the Arrow schema of the exact blocks the log
stores (:mod:`twsbr_mj.log.blocks`) and the reader's mapping back.

Two rates:

* physics rate, ``n_phys`` rows: the initial state plus one row per physics
  step; row i holds the state at ``t[i]`` and the input applied from ``t[i]``
  on (the last row repeats the held input);
* control rate, ``n_ctrl`` rows: one per controller call whose input was
  applied.

The record carries the run's settings (:class:`RunSettings`: dt, Ts, preview,
limits, scenario, controller, metric options), so that the metrics are
computed from the record alone, identically wherever it comes from (the
runner, a log read back, a benchmark).

The runner fills the record in place (:meth:`RunRecord.allocate`, then writes
into :attr:`RunRecord.buffers`); the public attributes (``rec.x``, ``rec.tc``,
...) are views of the rows filled so far.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Iterator, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from twsbr_mj.core.conventions import STATE_NAMES
from twsbr_mj.core.errors import InputError

PHYSICS, CONTROL = "physics", "control"
RATES = (PHYSICS, CONTROL)


class EpisodeStatus(str, enum.Enum):
  """How a run ended."""

  COMPLETED = "completed"
  FELL = "fell"  # |psi| beyond the limit or the body touched the floor
  DIVERGED = "diverged"  # NaN or a MuJoCo instability warning
  CONTROLLER_ERROR = "controller_error"  # the controller raised or returned a bad input
  INTERRUPTED = "interrupted"  # stopped from outside (Ctrl-C, SIGTERM), or a log cut short


@dataclasses.dataclass(frozen=True)
class Part:
  """One component of a column: its name in the viewer channels, unit, meaning."""

  name: str
  unit: str
  doc: str = ""


@dataclasses.dataclass(frozen=True)
class Column:
  """One field of the run record.

  Attributes:
    name: the attribute of :class:`RunRecord` (``rec.x``).
    rate: PHYSICS or CONTROL.
    dtype: NumPy dtype of the buffer ("f8", "i1", "i4", "?").
    doc: meaning (with the unit for a scalar column).
    parts: components of a (n, width) column; () for a scalar (n,) column.
    unit: unit of a scalar column, or of every component of a packed one.
    viewer: how the log's viewer channel carries it: "split" (one scalar
      field per part, or one field named ``viewer_name`` for a scalar),
      "packed" (one repeated double field ``viewer_name``), "time" (the
      message timestamp) or "enum" (a scalar ControlStatus field).
    viewer_name: the field name for "packed", "enum" and scalar columns
      (default: ``name``).
    width_setting: for a column whose width is known only per run
      (MuJoCo's qpos), the :class:`RunSettings` field that gives it; the
      column is absent when that is 0.
    initial: the value a row holds before the runner writes it.
  """

  name: str
  rate: str
  dtype: str
  doc: str
  parts: tuple[Part, ...] = ()
  unit: str = ""
  viewer: str = "split"
  viewer_name: str = ""
  width_setting: str = ""
  initial: Any = 0

  @property
  def field_name(self) -> str:
    return self.viewer_name or self.name

  def width(self, settings: RunSettings) -> int:
    """Columns per row: 0 for a scalar column, else the number of parts
    (or the run's width for a per-run width)."""
    if self.width_setting:
      return int(getattr(settings, self.width_setting))
    return len(self.parts)

  def present(self, settings: RunSettings) -> bool:
    return not self.width_setting or self.width(settings) > 0

  def shape(self, n: int, settings: RunSettings) -> tuple[int, ...]:
    w = self.width(settings)
    return (n, w) if (self.parts or self.width_setting) else (n,)


_NAN = float("nan")
_STATE_PARTS = (
  Part("theta", "rad", "mean wheel angle in the world frame (forward travel = R*theta)"),
  Part("psi", "rad", "body pitch, + leans forward"),
  Part("dtheta", "rad/s", "rate of theta"),
  Part("dpsi", "rad/s", "pitch rate"),
  Part("phi", "rad", "yaw, + counter-clockwise seen from above"),
  Part("dphi", "rad/s", "yaw rate"),
)
assert tuple(p.name for p in _STATE_PARTS) == STATE_NAMES
_REF_PARTS = (
  Part("theta_ref", "rad", "wheel-angle reference"),
  Part("psi_ref", "rad", "pitch reference (always 0)"),
  Part("phi_ref", "rad", "yaw reference"),
)

COLUMNS: tuple[Column, ...] = (
  # --- physics rate ---
  Column("t", PHYSICS, "f8", "simulation time [s]", unit="s", viewer="time"),
  Column(
    "x", PHYSICS, "f8", "state x = [theta, psi, dtheta, dpsi, phi, dphi]", parts=_STATE_PARTS, initial=_NAN
  ),
  Column(
    "pos",
    PHYSICS,
    "f8",
    "axle midpoint on the floor, world frame [m]",
    parts=(Part("x", "m", "axle midpoint, world x"), Part("y", "m", "axle midpoint, world y")),
    initial=_NAN,
  ),
  Column(
    "u",
    PHYSICS,
    "f8",
    "motor voltages applied from t on (offsets and supply limit included) [V]",
    parts=(
      Part("v_l", "V", "left motor voltage applied from t on"),
      Part("v_r", "V", "right motor voltage applied from t on"),
    ),
  ),
  Column("r", PHYSICS, "f8", "output reference [theta, psi, phi] [rad]", parts=_REF_PARTS),
  Column(
    "qpos",
    PHYSICS,
    "f8",
    "MuJoCo qpos (free joint position and quaternion wxyz, wheel "
    "hinge angles); absent for the analytic plant",
    unit="m, quaternion wxyz, rad",
    viewer="packed",
    width_setting="nq",
    initial=_NAN,
  ),
  # --- control rate ---
  Column("tc", CONTROL, "f8", "time of the controller call [s]", unit="s", viewer="time"),
  Column(
    "xc",
    CONTROL,
    "f8",
    "the state the controller saw",
    unit="see x",
    viewer="packed",
    viewer_name="state",
    parts=_STATE_PARTS,
    initial=_NAN,
  ),
  Column(
    "rc",
    CONTROL,
    "f8",
    "the reference [theta, psi, phi] at the call instant [rad]",
    unit="rad",
    viewer="packed",
    viewer_name="reference",
    parts=_REF_PARTS,
  ),
  Column(
    "u_cmd",
    CONTROL,
    "f8",
    "the voltages the controller asked for [V]",
    parts=(
      Part("v_l", "V", "left voltage the controller asked for"),
      Part("v_r", "V", "right voltage the controller asked for"),
    ),
    initial=_NAN,
  ),
  Column(
    "u_applied",
    CONTROL,
    "f8",
    "the voltages the motors got at the call instant [V]",
    parts=(
      Part("v_l_applied", "V", "left voltage the motor got at the call instant"),
      Part("v_r_applied", "V", "right voltage the motor got at the call instant"),
    ),
    initial=_NAN,
  ),
  Column("saturated", CONTROL, "?", "the controller clipped its output to its limit", unit="-"),
  Column(
    "ctrl_status",
    CONTROL,
    "i1",
    "solver status: 0 OK, 1 INACCURATE, 2 FAILED",
    unit="-",
    viewer="enum",
    viewer_name="status",
  ),
  Column("compute_time", CONTROL, "f8", "wall time of the whole controller call [s]", unit="s"),
  Column("solve_time", CONTROL, "f8", "wall time inside the numerical solver [s]", unit="s"),
  Column("iterations", CONTROL, "i4", "solver iterations", unit="-"),
  # --- sensing (absent with ideal sensing: twsbr_mj.sensing) ---
  Column(
    "yc",
    CONTROL,
    "f8",
    "the sensor readings at the call instant: the sensing profile's "
    "measurements encoder_l, encoder_r [rad], gyro [rad/s] (, accel_x, accel_z [m/s^2]); "
    "absent with ideal sensing",
    unit="rad, rad/s, m/s^2",
    viewer="packed",
    viewer_name="measurements",
    width_setting="n_meas",
    initial=_NAN,
  ),
  Column(
    "bias_c",
    CONTROL,
    "f8",
    "the estimator's gyro offset estimate at the call [rad/s]; absent without an estimator",
    unit="rad/s",
    viewer="packed",
    viewer_name="gyro_offset_estimate",
    width_setting="n_bias",
    initial=_NAN,
  ),
)

COLUMN = {c.name: c for c in COLUMNS}


def columns_at(rate: str) -> tuple[Column, ...]:
  return tuple(c for c in COLUMNS if c.rate == rate)


@dataclasses.dataclass(frozen=True)
class Derived:
  """A viewer-only field computed from the record (for plotting convenience)."""

  name: str
  rate: str
  unit: str
  doc: str


# position_ref = R * theta_ref, so a plot can overlay the reference on x;
# position = R * theta, the forward travel the reference is for, in metres
DERIVED: tuple[Derived, ...] = (
  Derived("position_ref", PHYSICS, "m", "forward-travel reference R*theta_ref"),
  Derived("position", PHYSICS, "m", "forward travel R*theta (wheel radius times the mean wheel angle)"),
)


def derived_values(name: str, rec: RunRecord, rows: slice) -> np.ndarray:
  """The values of the derived field ``name`` over physics ``rows``."""
  if name == "position_ref":
    return rec.buffers["r"][rows, 0] * rec.settings.wheel_radius
  if name == "position":
    return rec.buffers["x"][rows, 0] * rec.settings.wheel_radius
  raise KeyError(name)


@dataclasses.dataclass(frozen=True)
class MetricOptions:
  """How the metrics of a run are computed (part of its settings).

  u_limit: [V] the fraction of time spent at |u| >= u_limit is reported
    (None: not reported).
  lead: [s] overshoot/settling windows end this long before the next
    reference change (a previewing controller reacts that early); by default
    preview * Ts.
  """

  u_limit: float | None = None
  lead: float = 0.0


@dataclasses.dataclass(frozen=True)
class RunSettings:
  """Everything that shaped a run, besides its data.

  dt, Ts [s]; n_steps physics steps per control period; duration [s] the
  scenario's; preview reference samples the controller reads; psi_limit [rad]
  the fall limit; v_supply [V]; wheel_radius R [m]; nq MuJoCo qpos width (0
  for the analytic plant); plant "mujoco"/"analytic"; scenario (its
  ``as_dict()``); controller {"name", "class", "settings"}; u_limit [V] the
  controller's own limit (None if it has none); metrics the metric options;
  sensing {"profile": the sensing profile's as_dict(), "estimator": its
  settings ({"estimator": "none"} without), "delay" [s], "seed": the noise
  seed (None with ideal sensing)}, {} for a record from before sensing
  existed; n_meas the width of the measurements column ``yc`` (0: absent),
  n_bias that of the offset estimate ``bias_c`` (0 or 1).
  """

  dt: float
  Ts: float
  n_steps: int
  duration: float
  preview: int
  psi_limit: float
  v_supply: float
  wheel_radius: float
  nq: int
  plant: str
  scenario: Mapping[str, Any]
  controller: Mapping[str, Any]
  u_limit: float | None
  metrics: MetricOptions
  sensing: Mapping[str, Any] = dataclasses.field(default_factory=dict)
  n_meas: int = 0
  n_bias: int = 0

  @property
  def scenario_name(self) -> str:
    return str(self.scenario.get("name", ""))

  @property
  def controller_name(self) -> str:
    return str(self.controller.get("name", ""))

  def as_dict(self) -> dict[str, Any]:
    return dataclasses.asdict(self)

  @classmethod
  def from_dict(cls, d: Mapping[str, Any]) -> RunSettings:
    """Settings from :meth:`as_dict` (e.g. a log's metadata), every field
    checked for its type and range: a damaged value raises InputError naming it."""
    from twsbr_mj.core import validators as v

    if not isinstance(d, Mapping):
      raise InputError(f"settings must be a mapping, got {type(d).__name__}")
    missing = [
      f.name
      for f in dataclasses.fields(cls)
      if f.name not in d and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
      raise InputError(f"settings lack {', '.join(missing)}")

    def mapping(name):
      value = d[name]
      if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise InputError(f"settings.{name} must be a mapping, got {value!r:.60}")
      return dict(value)

    def text(name, value):
      if not isinstance(value, str):
        raise InputError(f"settings.{name} must be a string, got {value!r:.60}")
      return value

    metrics = mapping("metrics")
    unknown = set(metrics) - {"u_limit", "lead"}
    if unknown:
      raise InputError(f"settings.metrics: unknown field {sorted(unknown)[0]!r}")
    scenario, controller = mapping("scenario"), mapping("controller")
    sensing = mapping("sensing") if "sensing" in d else {}
    text("scenario.name", scenario.get("name", ""))
    text("controller.name", controller.get("name", ""))
    return cls(
      dt=v.seconds("settings.dt", d["dt"]),
      Ts=v.seconds("settings.Ts", d["Ts"]),
      n_steps=v.positive_int("settings.n_steps", d["n_steps"]),
      duration=v.seconds("settings.duration", d["duration"]),
      preview=v.positive_int("settings.preview", d["preview"], minimum=0),
      psi_limit=v.in_range("settings.psi_limit", d["psi_limit"], 0.0, np.pi, lo_open=True),
      v_supply=v.positive("settings.v_supply", d["v_supply"]),
      wheel_radius=v.positive("settings.wheel_radius", d["wheel_radius"]),
      nq=v.positive_int("settings.nq", d["nq"], minimum=0),
      plant=text("plant", d["plant"]),
      scenario=scenario,
      controller=controller,
      u_limit=v.optional_positive("settings.u_limit", d["u_limit"]),
      metrics=MetricOptions(
        u_limit=v.optional_positive("settings.metrics.u_limit", metrics.get("u_limit")),
        lead=v.non_negative("settings.metrics.lead", metrics.get("lead", 0.0)),
      ),
      sensing=sensing,
      n_meas=v.positive_int("settings.n_meas", d.get("n_meas", 0), minimum=0),
      n_bias=v.positive_int("settings.n_bias", d.get("n_bias", 0), minimum=0),
    )


MAX_ROWS = 2**53  # past this a row index is no longer exact in a float (and no run is this long)


def physics_rows(duration: float, dt: float) -> int:
  """Physics rows of a run of ``duration``: the initial state plus one per
  whole physics step up to the duration (the run stops there); at most
  MAX_ROWS (a count that a size check then refuses)."""
  steps = duration / dt + 1e-9
  return int(np.floor(steps)) + 1 if steps < MAX_ROWS else MAX_ROWS


def control_rows(n_phys: int, n_steps: int) -> int:
  """Controller calls of a run with ``n_phys`` rows (one per started period)."""
  return -(-(n_phys - 1) // n_steps)


def bytes_per_row(settings: RunSettings, rate: str) -> int:
  """Memory of one row of ``rate`` in the record [bytes]."""
  return sum(
    np.dtype(c.dtype).itemsize * max(1, c.width(settings)) for c in columns_at(rate) if c.present(settings)
  )


class RunRecord:
  """One run: settings, status and the columns of :data:`COLUMNS`.

  Attributes (besides one per column, each a view of the filled rows):
    settings: :class:`RunSettings`.
    status: :class:`EpisodeStatus`; message: why it ended, "" if completed.
    n_phys, n_ctrl: rows filled at each rate.
    buffers: column name -> the whole preallocated array (the runner writes
      into it; rows past n_phys/n_ctrl are not part of the record).
    gaps: [(t_start, t_stop)] [s] of physics rows a damaged log lost, rows
      with t_start <= t < t_stop (their values are NaN); empty for a run.
  """

  if TYPE_CHECKING:  # one property per column is set below, from COLUMNS

    def __getattr__(self, name: str) -> np.ndarray: ...

  def __init__(
    self,
    settings: RunSettings,
    buffers: dict[str, np.ndarray],
    *,
    n_phys: int = 0,
    n_ctrl: int = 0,
    status: EpisodeStatus = EpisodeStatus.COMPLETED,
    message: str = "",
    gaps: list[tuple[float, float]] | None = None,
  ):
    self.settings = settings
    self.buffers = buffers
    self.n_phys = n_phys
    self.n_ctrl = n_ctrl
    self.status = status
    self.message = message
    self.gaps = list(gaps or [])
    self._metrics: dict | None = None

  @classmethod
  def allocate(cls, settings: RunSettings, n_phys: int, n_ctrl: int) -> RunRecord:
    """A record with room for ``n_phys`` and ``n_ctrl`` rows, each holding its
    column's initial value."""
    size = {PHYSICS: n_phys, CONTROL: n_ctrl}
    bufs = {
      c.name: np.full(c.shape(size[c.rate], settings), c.initial, dtype=c.dtype)
      for c in COLUMNS
      if c.present(settings)
    }
    return cls(settings, bufs)

  @classmethod
  def from_columns(
    cls,
    settings: RunSettings,
    columns: Mapping[str, np.ndarray],
    *,
    status: EpisodeStatus,
    message: str = "",
    gaps: list[tuple[float, float]] | None = None,
  ) -> RunRecord:
    """A record holding exactly ``columns`` (e.g. read back from a log); every
    present column must be given with a consistent number of rows."""
    bufs: dict[str, np.ndarray] = {}
    rows: dict[str, int] = {}
    for c in COLUMNS:
      if not c.present(settings):
        continue
      if c.name not in columns:
        raise KeyError(f"column {c.name!r} missing")
      a = np.asarray(columns[c.name], dtype=c.dtype)
      n = rows.setdefault(c.rate, a.shape[0])
      if a.shape != c.shape(n, settings):
        raise ValueError(f"column {c.name!r} has shape {a.shape}, expected {c.shape(n, settings)}")
      bufs[c.name] = a
    return cls(
      settings,
      bufs,
      n_phys=rows.get(PHYSICS, 0),
      n_ctrl=rows.get(CONTROL, 0),
      status=status,
      message=message,
      gaps=gaps,
    )

  # --- views -------------------------------------------------------------------
  def rows(self, rate: str) -> int:
    return self.n_phys if rate == PHYSICS else self.n_ctrl

  def column(self, name: str) -> np.ndarray | None:
    """The filled rows of column ``name`` (None for an absent column)."""
    buf = self.buffers.get(name)
    if buf is None:
      return None
    return buf[: self.rows(COLUMN[name].rate)]

  def columns(self, rate: str | None = None) -> Iterator[tuple[Column, np.ndarray]]:
    """(column, filled rows) of every present column (of one rate)."""
    for c in COLUMNS:
      if (rate is None or c.rate == rate) and c.name in self.buffers:
        yield c, self.buffers[c.name][: self.rows(c.rate)]

  @property
  def dt(self) -> float:
    return self.settings.dt

  @property
  def Ts(self) -> float:
    return self.settings.Ts

  @property
  def end_time(self) -> float:
    """Time of the last physics row [s]."""
    return float(self.buffers["t"][self.n_phys - 1]) if self.n_phys else 0.0

  @property
  def fell(self) -> bool:
    return self.status is EpisodeStatus.FELL

  @property
  def meta(self) -> dict[str, Any]:
    """Names of what ran: scenario, plant, controller, dt, Ts."""
    s = self.settings
    return {
      "scenario": s.scenario_name,
      "plant": s.plant,
      "controller": s.controller_name,
      "dt": s.dt,
      "Ts": s.Ts,
    }

  def metrics(self) -> dict:
    """The run's metrics (:func:`twsbr_mj.sim.metrics.record_metrics`), computed
    once from the record and its metric options."""
    if self._metrics is None:
      from twsbr_mj.sim.metrics import record_metrics

      self._metrics = record_metrics(self)
    return dict(self._metrics)

  def __repr__(self) -> str:
    return (
      f"RunRecord({self.settings.controller_name!r} on {self.settings.scenario_name!r}, "
      f"{self.status.value}, {self.n_phys} physics rows, {self.n_ctrl} control rows)"
    )


def _view(name: str):
  def get(self: RunRecord):
    return self.column(name)

  get.__name__ = name
  return property(get, doc=COLUMN[name].doc)


for _c in COLUMNS:  # rec.x, rec.tc, ...: one property per declared column
  setattr(RunRecord, _c.name, _view(_c.name))
del _c


@dataclasses.dataclass(frozen=True)
class Period:
  """What an observer is shown after control period ``k``.

  rows: the physics rows whose state and input are both final now (the
    period's first row up to, not including, the next period's first row, or
    the run's last row); the run's last row is final only at ``finish``.
  info: the controller's :class:`~twsbr_mj.controllers.base.ControlInfo`.
  """

  k: int
  rows: slice
  info: Any
