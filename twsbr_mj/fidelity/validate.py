"""``twsbr validate``: the analytic model against MuJoCo, with stated tolerances.

The checks are the entries of :data:`twsbr_mj.fidelity.checks.REGISTRY`, one per
numbered line of the printed table (mass properties, the contact-free twin,
the linearisation at upright, closed-loop trajectories, motor backends, the
fidelity target of the simulation settings, overlay plots); docs/fidelity.md
explains every tolerance. This module runs them (:func:`validate`, returning
a :class:`Report`) and formats it; the command's options and handler are in
:mod:`twsbr_mj.fidelity.cli`.

The exit code is 0 when every check passes and 1 otherwise, naming the
failing lines. ``analytic_params`` (CLI: the hidden ``--analytic-set
NAME=VALUE``) builds the analytic side from different parameters than the
MuJoCo side, to prove that the checks fail when the two models differ.

Defining the command's options (``twsbr validate --help`` too) imports this
module, so it imports MuJoCo, SciPy and the checks only inside the functions
that run them.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
  from twsbr_mj.fidelity.checks import Check
  from twsbr_mj.robot.mjmodel import SimOptions
  from twsbr_mj.robot.params import RobotParams

DEFAULT_OUT = "out/validate"
OUT_OPTION = "--out"  # how ``out`` is named in messages


@dataclasses.dataclass
class Report:
  """What :func:`validate` found.

  Attributes:
    checks: the rows, in table order.
    settings: the simulation settings and both models' parameters.
    plots: the overlay plot files written.
    elapsed: wall time of the validation [s].
    mujoco_warnings: MuJoCo's own warnings during the checks (instabilities
      and the like), collected instead of printed to stderr and
      ``MUJOCO_LOG.TXT``.
  """

  checks: list[Check]
  settings: dict
  plots: list[str]
  elapsed: float
  mujoco_warnings: list[str] = dataclasses.field(default_factory=list)

  @property
  def failures(self) -> list[Check]:
    return [c for c in self.checks if c.failed]

  @property
  def passed(self) -> bool:
    return not self.failures

  @property
  def exit_code(self) -> int:
    return 0 if self.passed else 1

  def as_dict(self) -> dict:
    return {
      "passed": self.passed,
      "settings": self.settings,
      "elapsed_s": self.elapsed,
      "plots": self.plots,
      "checks": [dataclasses.asdict(c) for c in self.checks],
      "failures": [c.id for c in self.failures],
      "mujoco_warnings": self.mujoco_warnings,
    }


def validate(
  *,
  params: RobotParams | None = None,
  analytic_params: RobotParams | None = None,
  options: SimOptions | None = None,
  out: str | Path | None = DEFAULT_OUT,
  lines: Iterable[str] | None = None,
  cases: Iterable[str] | None = None,
) -> Report:
  """Run the checks and return the :class:`Report`.

  Args:
    params: parameters of the MuJoCo model (default RobotParams()).
    analytic_params: parameters of the analytic model (default: ``params``).
      Different values make the two models differ on purpose.
    options: simulation settings of the MuJoCo model (default SimOptions()).
    out: folder for the overlay plots (None: no plots).
    lines: run only these registry ids ("1".."7"; default all).
    cases: run only these trajectory cases ("4a", "4b.lqr", "4b.mpc", "4c";
      default all).
  Raises InputError (before any work) for an unknown line or case, or an
  ``out`` that is a file, lies below one or cannot be created or written to
  (it is created here, when a selected line plots).
  """
  from twsbr_mj.core import outputs
  from twsbr_mj.fidelity import checks

  t0 = time.perf_counter()
  groups = checks.select(lines)
  # the plots come last, after seconds of simulation: a file in the way, a
  # folder that cannot be written to, a name too long fail now
  folder = None if out is None else Path(outputs.folder_option(OUT_OPTION, str(out)))
  if folder is not None and any(g.run is checks.overlay_plots for g in groups):
    outputs.output_dir(OUT_OPTION, folder)
  ctx = checks.Context.build(
    params=params, analytic_params=analytic_params, options=options, out=folder, cases=cases
  )
  from twsbr_mj.robot.mjmodel import MujocoWarnings

  with MujocoWarnings() as warned:  # the probes call mj_step directly, outside any plant
    rows = [row for group in groups for row in group(ctx)]
  return Report(rows, ctx.settings(), ctx.plots, time.perf_counter() - t0, list(warned.messages))


def describe_physics(s: Mapping[str, Any]) -> str:
  """The simulation settings ``s`` (SimOptions' fields) in one phrase, as the
  tables head them: "rk4, dt 0.002 s, contact timeconst 0.004 s, elliptic cone, motor affine"."""
  return (
    f"{s['integrator']}, dt {s['timestep']:g} s, contact timeconst {s['contact_timeconst']:g} s, "
    f"{s['contact_cone']} cone, motor {s['motor_backend']}"
  )


def format_report(report: Report, *, details: bool = True) -> str:
  """The table, one row per check, and a verdict line naming the failures."""
  from twsbr_mj.core.tables import format_table, left_column
  from twsbr_mj.fidelity.checks import entry

  rows = []
  for c in report.checks:
    group = entry(c.line)
    rows.append(
      {
        "id": c.id,
        "name": f"{group.title}: {c.name}" if group and group.titled else c.name,
        "value": _fmt_value(c.value),
        "tolerance": _fmt_value(c.tolerance),
        "unit": c.unit,
        "status": c.status.upper() if c.failed else c.status,
        "detail": c.detail,
      }
    )

  def left(key: str, head: str) -> tuple[str, str, str]:
    return left_column(rows, key, head)

  columns = [
    left("id", "line"),
    left("name", "check"),
    ("value", "measured", "s"),
    ("tolerance", "tolerance", "s"),
    left("unit", "unit"),
    left("status", "result"),
  ]
  if details:
    columns.append(left("detail", "detail"))
  lines = [f"twsbr validate: MuJoCo ({describe_physics(report.settings)}) vs the analytic model"]
  lines += [line.rstrip() for line in format_table(rows, columns).splitlines()]
  if report.passed:
    lines.append(f"PASS: all {len(report.checks)} checks within tolerance ({report.elapsed:.1f} s)")
  else:
    lines.append(
      f"FAIL: {len(report.failures)} of {len(report.checks)} checks failed: "
      + "; ".join(f"{c.id} ({c.name})" for c in report.failures)
    )
  for message in report.mujoco_warnings:
    lines.append(f"MuJoCo warned: {message}")
  return "\n".join(lines)


def _fmt_value(v) -> str:
  if v is None:
    return "-"
  if v == 0:
    return "0"
  if abs(v) >= 1e-2 and abs(v) < 1e4:
    return f"{v:.4g}"
  return f"{v:.2e}"


# --- CLI -----------------------------------------------------------------------
