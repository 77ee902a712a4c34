"""Every figure of a run that a table or a dataset shows, declared once.

A :class:`Metric` holds the name (the key in ``RunRecord.metrics()``, the JSON
and the campaign's Parquet column), the unit, a one-line doc, the table
header and the format. The tables of ``twsbr run`` / ``twsbr report``
(:data:`twsbr_mj.core.tables.RUN_COLUMNS`), of ``twsbr bench paper`` and
``bench sweep`` (:mod:`twsbr_mj.paper.study`) and the campaign schema
(:mod:`twsbr_mj.campaign.schema`) are derived from :data:`METRICS` with
:func:`columns`. The values are computed in :mod:`twsbr_mj.sim.metrics`.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Metric:
  name: str
  doc: str
  unit: str = ""  # "" for counts, booleans and text
  header: str = ""  # the table header without the unit; default: the name
  fmt: str = ".4f"  # format spec of a table cell
  dtype: str = "float64"  # "int64" | "float64" | "string" | "bool": the dataset column
  deterministic: bool = True  # False: a timing, different on every run

  @property
  def heading(self) -> str:
    """The header a table shows: ``max|psi|[rad]``."""
    head = self.header or self.name
    return f"{head}[{self.unit}]" if self.unit else head


MAX_EDGES = 2  # per-edge position figures kept for the first two reference changes

_BASE = (
  Metric("status", "how the run ended", header="status", fmt="s", dtype="string"),
  Metric("message", "why the run ended early", fmt="s", dtype="string"),
  Metric("end_time", "time of the last physics row", "s", "t_end", ".2f"),
  Metric("fell_at", "time the robot fell (None: it did not)", "s", fmt=".2f"),
  Metric("preview_s", "how far ahead the controller sees the reference", "s", fmt=".1f"),
  Metric("max_abs_psi", "max |psi| over every physics step", "rad", "max|psi|"),
  Metric(
    "max_abs_psi_ctrl", "max |psi| at the control instants (what the controller saw)", "rad", "max|psi|@Ts"
  ),
  Metric("max_abs_u", "max |u| applied", "V", "max|u|", ".3f"),
  Metric("max_abs_u_cmd", "max |u| commanded", "V", "max|u_cmd|", ".2f"),
  Metric("frac_at_limit", "fraction of steps with |u| at u_bound (NaN without one)", fmt=".3f"),
  Metric("frac_at_limit_pct", "time at the input bound, in % of the run", "%", "t@5V", ".1f"),
  Metric("supply_saturated", "the command exceeded the supply voltage", fmt="", dtype="bool"),
  Metric("rms_theta", "RMS wheel-angle tracking error", "rad", "rms e_theta"),
  Metric("rms_phi", "RMS yaw tracking error", "rad", "rms e_phi"),
  Metric("overshoot_theta_pct", "wheel-angle overshoot", "%", "os_theta", ".1f"),
  Metric("settling_theta_s", "wheel-angle 5 % settling time", "s", "ts_theta", ".2f"),
  Metric("overshoot_phi_pct", "yaw overshoot", "%", "os_phi", ".1f"),
  Metric("settling_phi_s", "yaw 5 % settling time", "s", "ts_phi", ".2f"),
  Metric("final_pos_error_m", "position error at the end", "m", "e_pos(end)", "+.3f"),
  Metric("pos_edges", "number of position-reference changes", fmt="d", dtype="int64"),
  *(
    m
    for i in range(1, MAX_EDGES + 1)
    for m in (
      Metric(f"overshoot_pos_edge{i}_pct", f"position overshoot after change {i}", "%", fmt=".0f"),
      Metric(f"settling2_pos_edge{i}_s", f"2 % settling after change {i}", "s", fmt=".2f"),
      # the common window (twsbr_mj.sim.metrics.band_entries): every controller measured alike
      Metric(f"entry2_edge{i}_s", f"first entry into the 2 % band after change {i}", "s", fmt=".2f"),
      Metric(
        f"left_band_edge{i}", f"left the 2 % band again before the next change ({i})", fmt="", dtype="bool"
      ),
    )
  ),
  Metric("settling2_pos_s", "worst 2 % settling over the changes", "s", fmt=".2f"),
  Metric("solver_failures", "periods whose solver failed", header="solver fails", fmt="d", dtype="int64"),
  Metric("solver_inaccurate", "periods solved inaccurately", fmt="d", dtype="int64"),
  Metric("periods", "control periods run", fmt="d", dtype="int64"),
  Metric("psi_est_rms", "pitch estimation error RMS after 1 s (NaN: exact state)", "rad", fmt=".2e"),
  Metric("psi_est_max", "pitch estimation error max after 1 s", "rad", fmt=".2e"),
  Metric("psi_est_bias", "pitch estimation error mean after 1 s (estimate - true)", "rad", fmt=".2e"),
  Metric("dpsi_est_rms", "pitch-rate estimation error RMS after 1 s", "rad/s", fmt=".2e"),
  Metric("theta_est_rms", "wheel-angle estimation error RMS after 1 s", "rad", fmt=".2e"),
  Metric("samples", "control instants the estimation errors are taken over", fmt="d", dtype="int64"),
  Metric("compute_median_us", "median controller call", "us", "ctrl median", ".1f", deterministic=False),
  Metric("compute_p99_us", "99th percentile controller call", "us", "ctrl p99", ".1f", deterministic=False),
)
METRICS: dict[str, Metric] = {m.name: m for m in _BASE}


def columns(*names: str | tuple[str, str, str]) -> list[tuple[str, str, str]]:
  """Table columns (key, header, format) for :func:`twsbr_mj.core.tables.format_table`:
  a metric's name gives its declared header and format; a (key, header, format)
  tuple passes through (a table's own columns: labels, composite cells)."""
  out = []
  for n in names:
    if isinstance(n, tuple):
      out.append(n)
    else:
      m = METRICS[n]
      out.append((m.name, m.heading, m.fmt))
  return out
