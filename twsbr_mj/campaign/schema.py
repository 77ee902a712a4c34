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

from twsbr_mj.core.metrics import METRICS

SCHEMA_VERSION = 3  # 2: spectral_radius, solver_failures_*, fidelity_*; 3: psi_est_bias (CHANGELOG)
# float columns added since version 2 -> the version that added them: a file of an older
# version is read with them NaN (campaign report reads every version in the CHANGELOG)
ADDED_IN_VERSION = {"psi_est_bias": 3}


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
# what explains a fall (twsbr_mj.controllers.linear_law; episode.UNRECOVERABLE_PSI)
_EXPLAIN = (
  Field(
    "spectral_radius",
    "float64",
    "spectral radius of the controller's unconstrained law (no bound active) closed around the "
    "sampled robot's ZOH model, with the cell's delay and ideal sensing; > 1: linearly unstable "
    "(NaN: no linear law known)",
  ),
  Field(
    "solver_failures_unrecoverable",
    "int64",
    "failed solves at a control instant with the pitch at or beyond +-0.1 rad: the always-feasible soft QP "
    "reported infeasible once the robot is past saving (a symptom of the fall)",
  ),
  Field(
    "solver_failures_real", "int64", "failed solves with the pitch within +-0.1 rad: real solver failures"
  ),
  # the sampled robot's plant against the model (twsbr_mj.fidelity.verdict): a fall on a
  # robot whose plant fails these is not only the controller's
  Field(
    "fidelity_eig_rel",
    "float64",
    "largest relative difference of the sampled robot's eigenvalues at upright, MuJoCo vs the analytic "
    "model (twsbr validate 3a, 3b; NaN on the analytic plant)",
  ),
  Field(
    "fidelity_psi_rad",
    "float64",
    "max |dpsi| of the first second of the tilt recovery with LQR, MuJoCo vs the analytic model "
    "(twsbr validate 4a; NaN on the analytic plant)",
    "rad",
  ),
  Field(
    "fidelity_ok",
    "bool",
    "both within twsbr validate's tolerances (1 %, 5e-4 rad): the plant matches the model the "
    "controllers are designed on (true on the analytic plant)",
  ),
)
# the run record's metrics (twsbr_mj.sim.metrics.record_metrics), NaN where undefined;
# declared in twsbr_mj.core.metrics (status, message and end_time are identity
# columns above; fell_at is end_time of a fall, preview_s the controller's,
# frac_at_limit_pct a table's view of frac_at_limit; a campaign keeps the pitch
# estimation errors only)
_TABLE_ONLY = (
  "status",
  "message",
  "end_time",
  "fell_at",
  "preview_s",
  "frac_at_limit_pct",
  "dpsi_est_rms",
  "theta_est_rms",
  "samples",
)
_METRICS = tuple(
  Field(m.name, m.dtype, m.doc, m.unit)
  for m in METRICS.values()
  if m.deterministic and m.name not in _TABLE_ONLY
)
_MEASURED = (
  *(
    Field(m.name, m.dtype, m.doc, m.unit, deterministic=False)
    for m in (METRICS["compute_median_us"], METRICS["compute_p99_us"])
  ),
  Field("wall_s", "float64", "wall time of the episode (build + run)", "s", deterministic=False),
  Field("worker", "string", "host:pid of the worker that ran it", deterministic=False),
)
FIELDS: tuple[Field, ...] = _ID + _BOUNDS + _EXPLAIN + _METRICS + _MEASURED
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
