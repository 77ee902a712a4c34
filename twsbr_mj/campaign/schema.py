"""The campaign dataset's columns: one row per episode, declared once here.

The Parquet files under ``DIR/episodes/`` hold these columns, then one
float64 column per sampled or swept factor (named by the factor with dots as
underscores: ``robot.M`` -> ``robot_M``; the file metadata ``twsbr.factors``
lists them). Columns marked ``deterministic=False`` are measurements of the
machine (compute times, the worker); every other column is a function of
(spec, episode index) only and is bit-identical on any number of workers,
on a remote cluster, after a resume and in ``twsbr campaign replay``.
:func:`arrow_schema` builds the pyarrow schema; docs/campaigns.md prints
:func:`describe`.
"""

from __future__ import annotations

import dataclasses

SCHEMA_VERSION = 1
MAX_EDGES = 2  # per-edge position figures kept for the first two reference changes


@dataclasses.dataclass(frozen=True)
class Field:
  name: str
  type: str  # "int64" | "float64" | "string" | "bool"
  doc: str
  unit: str = ""
  deterministic: bool = True


_ID = (
  Field("episode", "int64", "episode index: sample-major over (sample, cell, controller)"),
  Field(
    "sample",
    "int64",
    "random sample index: the robot, initial state and noise drawn; "
    "shared by every controller and cell (paired)",
  ),
  Field("cell", "int64", "cell index: scenario x sensing x sweep point"),
  Field("cell_label", "string", "the cell: scenario, sensing, sweep values"),
  Field("controller", "string", "controller key of the spec"),
  Field("scenario", "string", "scenario name"),
  Field("sensing", "string", "sensing label: profile[+estimator][+delay]"),
  Field("noise_seed", "int64", "the sensor-noise seed of the sample"),
  Field(
    "status",
    "string",
    "completed | fell | diverged | controller_error | invalid | error "
    "(invalid: the sampled robot or scenario is refused; error: the "
    "episode raised, see message)",
  ),
  Field("message", "string", "why the episode ended early, or the error"),
  Field("end_time", "float64", "time of the last physics row", "s"),
)
_BOUNDS = (
  Field("u_bound", "float64", "the controller's input bound |u| <= u_bound (NaN: none)", "V"),
  Field("psi_bound", "float64", "the controller's pitch bound (NaN: none)", "rad"),
  Field("violates_u", "bool", "a commanded input beyond u_bound (1e-6 relative tolerance)"),
  Field("violates_psi_ctrl", "bool", "|psi| beyond psi_bound at a control instant"),
  Field("violates_psi", "bool", "|psi| beyond psi_bound at a physics step"),
)
# the run record's metrics (twsbr_mj.sim.metrics.record_metrics), NaN where undefined
_METRICS = (
  Field("max_abs_psi", "float64", "max |psi| over every physics step", "rad"),
  Field("max_abs_psi_ctrl", "float64", "max |psi| at the control instants (what the controller saw)", "rad"),
  Field("max_abs_u", "float64", "max |u| applied", "V"),
  Field("max_abs_u_cmd", "float64", "max |u| commanded", "V"),
  Field("frac_at_limit", "float64", "fraction of steps with |u| at u_bound (NaN without one)"),
  Field("supply_saturated", "bool", "the command exceeded the supply voltage"),
  Field("rms_theta", "float64", "RMS wheel-angle tracking error", "rad"),
  Field("rms_phi", "float64", "RMS yaw tracking error", "rad"),
  Field("overshoot_theta_pct", "float64", "wheel-angle overshoot", "%"),
  Field("settling_theta_s", "float64", "wheel-angle 5 % settling time", "s"),
  Field("overshoot_phi_pct", "float64", "yaw overshoot", "%"),
  Field("settling_phi_s", "float64", "yaw 5 % settling time", "s"),
  Field("final_pos_error_m", "float64", "position error at the end", "m"),
  Field("pos_edges", "int64", "number of position-reference changes"),
  *(
    f
    for i in range(1, MAX_EDGES + 1)
    for f in (
      Field(f"overshoot_pos_edge{i}_pct", "float64", f"position overshoot after change {i}", "%"),
      Field(f"settling2_pos_edge{i}_s", "float64", f"2 % settling after change {i}", "s"),
    )
  ),
  Field("settling2_pos_s", "float64", "worst 2 % settling over the changes", "s"),
  Field("solver_failures", "int64", "periods whose solver failed"),
  Field("solver_inaccurate", "int64", "periods solved inaccurately"),
  Field("periods", "int64", "control periods run"),
  Field("psi_est_rms", "float64", "pitch estimation error RMS after 1 s (NaN: exact state)", "rad"),
  Field("psi_est_max", "float64", "pitch estimation error max after 1 s", "rad"),
)
_MEASURED = (
  Field("compute_median_us", "float64", "median controller call", "us", deterministic=False),
  Field("compute_p99_us", "float64", "99th percentile controller call", "us", deterministic=False),
  Field("wall_s", "float64", "wall time of the episode (build + run)", "s", deterministic=False),
  Field("worker", "string", "host:pid of the worker that ran it", deterministic=False),
)
FIELDS: tuple[Field, ...] = _ID + _BOUNDS + _METRICS + _MEASURED
FIELD = {f.name: f for f in FIELDS}
METRIC_NAMES = tuple(f.name for f in _METRICS)
DETERMINISTIC = tuple(f.name for f in FIELDS if f.deterministic)


def factor_columns(names) -> list[str]:
  """The dataset columns of factors ``names`` (``robot.M`` -> ``robot_M``)."""
  return [n.replace(".", "_") for n in names]


def arrow_schema(factor_names=(), metadata: dict[bytes, bytes] | None = None):
  """The pyarrow schema of a campaign's rows (fields, then the factors)."""
  import pyarrow as pa

  types = {"int64": pa.int64(), "float64": pa.float64(), "string": pa.string(), "bool": pa.bool_()}
  fields = [
    pa.field(
      f.name,
      types[f.type],
      nullable=f.type == "string",
      metadata={b"unit": f.unit.encode(), b"doc": f.doc.encode()},
    )
    for f in FIELDS
  ]
  fields += [
    pa.field(c, pa.float64(), nullable=False, metadata={b"doc": f"factor {n}".encode()})
    for n, c in zip(factor_names, factor_columns(factor_names))
  ]
  return pa.schema(fields, metadata=metadata)


def describe() -> str:
  """The schema as a Markdown table (docs)."""
  lines = ["| column | type | unit | deterministic | meaning |", "|---|---|---|---|---|"]
  for f in FIELDS:
    lines.append(f"| `{f.name}` | {f.type} | {f.unit} | {'yes' if f.deterministic else 'no'} | {f.doc} |")
  return "\n".join(lines)
