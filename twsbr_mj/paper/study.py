"""The paper's study as one command, and the sweeps beyond it.

``twsbr bench paper [--out DIR]`` runs the seed paper's two cases on the
MuJoCo robot and on the analytic non-linear model (same controller, same
zero-order hold) and prints one table per case beside the paper's figures;
it writes ``paper.json``, one PNG per case and plant, and (unless
``--no-log``) an MCAP log per run into the output folder.

* Case 1 (the paper's unconstrained comparison): pulses small enough that no
  controller reaches 5 V. LQR (``dlqr``, the default design) vs MPC; beside
  them the paper's own LQR design (continuous ``lqr`` applied at Ts) and the
  LQ tracker previewing the reference as far as the MPC does.
* Case 2 (the paper's constrained case): pulses large enough that both
  unconstrained controllers exceed 5 V. MPC unconstrained; MPC with |u| <= 5 V;
  MPC with |u| <= 5 V and |psi| <= 0.01 rad (soft, exact penalty); the same
  with the pitch bound backed off 2% in the prediction (beyond the paper: a
  margin for the model error, the bound in the prediction is 0.0098 rad);
  beyond the paper, the prestabilised MPC with a 3 s horizon (N = 30) and
  both bounds, without and with a 4.5 % back-off (which keeps the bound
  between the control instants too);
  LQR clipped at 5 V; and, for reference, the unconstrained LQR. Under the
  table: the minimum-time bound of the 0.5 m move under the pitch bound
  (:func:`min_time_bound`).

Every table gives, besides the paper's figures, the position overshoot and
2 % settling time after each edge of the position pulse and the position
error at the end (:func:`twsbr_mj.sim.metrics.position_figures`).

``twsbr bench sweep [--out DIR]`` varies the MPC's horizons (the paper's
velocity form: p in {5, 10, 20}, m in {1, 2, 5}, where the conditioning guard
refuses p = 20; the prestabilised form with both bounds: N in {10, 20, 30, 45,
60}) and the position pulse's amplitude, and reports for each controller the
largest pulse it survives and tracks, and its compute time.

The robot is the NXTway-GS (Yamamoto 2008), not the paper's parameter set,
which is not legible in the seed paper. The motor supply stays at the
default ``v_supply`` (8 V): the tables report the largest *commanded* input
and mark a run whose command exceeded the supply (the driver then
saturated). In the default cases only the unconstrained LQR of case 2 does;
the unconstrained MPC peaks below 8 V, so it runs truly unconstrained.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from twsbr_mj.controllers.lq_tracker import LQTracker
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.controllers.mpc import MPCController
from twsbr_mj.controllers.mpc_settings import DEFAULT_P
from twsbr_mj.controllers.tube import TubeController
from twsbr_mj.core import outputs
from twsbr_mj.core.choices import PAPER_OUT as DEFAULT_OUT
from twsbr_mj.core.choices import PLANTS
from twsbr_mj.core.choices import SWEEP_OUT as DEFAULT_SWEEP_OUT
from twsbr_mj.core.errors import InputError
from twsbr_mj.core.jsonio import write_json
from twsbr_mj.core.metrics import columns
from twsbr_mj.core.tables import format_table
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim.record import MetricOptions, RunRecord
from twsbr_mj.sim.scenarios import BUILTIN, Reference, Scenario, paper_scenario  # noqa: F401 (re-exported)

U_LIMIT = 5.0  # V, the paper's input constraint
PSI_BOUND = 0.01  # rad, the paper's pitch interval
PSI_BACKOFF = 0.02  # relative margin of the backed-off variant (chosen by measurement)
# The prestabilised MPC of case 2: a horizon that sees the braking distance
# (braking from 0.17 m/s under the pitch bound takes ~2.9 s) and a back-off
# that keeps |psi| <= 0.01 rad between the control instants too. Measured on
# the RK4 plant (docs/paper.md, "The back-off"): 4.5 % gives 0.00985 rad at
# every physics step with 9.5 % overshoot and 4.95 s settling; the peak is not
# monotonic in the back-off (5 %: 0.010006 rad; 5.8 %: 0.0099), and from 6 %
# on the return edge overshoots more than 10 %; without it, 0.0107 rad
PRESTAB_N = 30
PRESTAB_BACKOFF = 0.045
SWEEP_PRESTAB_N = (10, 20, 30, 45, 60)
# the tube MPC with its defaults (controllers.tube: N = 30 planner on the nominal state,
# R_du = 1000, 40 % pitch back-off, 4.5 V plan, robust correction gain, 5 V clip)
TUBE_LABEL = "tube MPC N=30 |u|<=5V |psi|<=0.01 (robust gain)"


def prestabilised_mpc(
  params, *, N: int = PRESTAB_N, backoff: float = PRESTAB_BACKOFF, **bounds
) -> MPCController:
  """The prestabilised MPC with horizon p = m = N and the given bounds."""
  return MPCController(params, formulation="prestabilised", p=N, m=N, psi_backoff=backoff, **bounds)


CASES: dict[str, Scenario] = {"case1": BUILTIN["paper_case1"], "case2": BUILTIN["paper_case2"]}

# What the paper reports (SEED_NOTES.md), keyed by case and controller key.
PAPER_FIGURES: dict[str, dict[str, str]] = {
  "case1": {"mpc": "max|psi| 0.042 rad", "lqr_cont": "max|psi| 0.025 rad"},
  "case2": {"mpc_u_psi": "max|psi| 0.01 rad at |u| <= 5 V"},
}


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
  """A controller of a case: a key, a label and how to build it from parameters."""

  key: str
  label: str
  make: Callable[[RobotParams], Any]


def policy_spec(path: str | Path) -> ControllerSpec:
  """A learned policy's row (``twsbr bench paper --policy FILE``): the file as
  a :class:`~twsbr_mj.controllers.policy.PolicyController`, no input limit."""
  from twsbr_mj.controllers.policy import PolicyController

  return ControllerSpec("policy", f"policy ({Path(path).name})", lambda p: PolicyController(p, policy=path))


def case_controllers(case: str) -> list[ControllerSpec]:
  """The controllers the paper compares in ``case`` ("case1" or "case2").

  The LQR rows say their design: ``dlqr`` on the ZOH model (this project's
  default) or the paper's continuous ``lqr`` applied at Ts. Case 1 adds the
  fair baseline for the previewing MPC: the LQ tracker with the same preview
  (p periods, :class:`~twsbr_mj.controllers.lq_tracker.LQTracker`).
  """
  lqr = ControllerSpec("lqr", "LQR (dlqr)", lambda p: LQRController(p))
  tube = ControllerSpec("tube", TUBE_LABEL, lambda p: TubeController(p))
  mpc = ControllerSpec("mpc", "MPC", lambda p: MPCController(p))
  if case == "case1":
    return [
      lqr,
      mpc,
      ControllerSpec(
        "lqr_cont", "LQR (paper: continuous lqr at Ts)", lambda p: LQRController(p, continuous=True)
      ),
      ControllerSpec(
        "lqt", f"LQ tracker (dlqr, preview {DEFAULT_P})", lambda p: LQTracker(p, preview=DEFAULT_P)
      ),
      tube,
    ]
  if case == "case2":
    return [
      mpc,
      ControllerSpec("mpc_u", "MPC |u|<=5V", lambda p: MPCController(p, u_limit=U_LIMIT)),
      ControllerSpec(
        "mpc_u_psi",
        "MPC |u|<=5V |psi|<=0.01",
        lambda p: MPCController(p, u_limit=U_LIMIT, psi_limit=PSI_BOUND),
      ),
      ControllerSpec(
        "mpc_u_psi_backoff",
        f"MPC |u|<=5V |psi|<=0.01 ({PSI_BACKOFF:.0%} back-off)",
        lambda p: MPCController(p, u_limit=U_LIMIT, psi_limit=PSI_BOUND, psi_backoff=PSI_BACKOFF),
      ),
      ControllerSpec(
        "mpc_pre_u_psi",
        f"MPC pre-stabilised N={PRESTAB_N} |u|<=5V |psi|<=0.01",
        lambda p: prestabilised_mpc(p, backoff=0.0, u_limit=U_LIMIT, psi_limit=PSI_BOUND),
      ),
      ControllerSpec(
        "mpc_pre_u_psi_backoff",
        f"MPC pre-stabilised N={PRESTAB_N} |u|<=5V |psi|<=0.01 ({PRESTAB_BACKOFF * 100:g}% back-off)",
        lambda p: prestabilised_mpc(p, u_limit=U_LIMIT, psi_limit=PSI_BOUND),
      ),
      tube,
      ControllerSpec("lqr_u", "LQR (dlqr) clipped 5V", lambda p: LQRController(p, u_limit=U_LIMIT)),
      lqr,
    ]
  raise ValueError(f"case must be one of {', '.join(CASES)}, got {case!r}")


def metric_options(controller) -> MetricOptions:
  """The bench's metric options: the fraction of time at the paper's 5 V for
  every controller, and the preview lead (p * Ts) of a previewing one."""
  return MetricOptions(u_limit=U_LIMIT, lead=getattr(controller, "preview", 0) * controller.Ts)


def run_one(
  robot,
  controller,
  scenario: Scenario,
  *,
  plant: str = "mujoco",
  observers: Sequence = (),
  loop: dict | None = None,
) -> tuple[RunRecord, dict]:
  """One run and its metrics (:meth:`RunRecord.metrics`, with :func:`metric_options`).

  Overshoot and settling of a previewing controller are judged up to its
  preview (p * Ts) before the next reference change, where it starts to
  anticipate that change (:func:`twsbr_mj.sim.metrics.step_response`). ``loop``:
  the sensing keyword arguments of :func:`twsbr_mj.sim.runner.run` (None: ideal).
  """
  rec = sim.run(
    robot,
    controller,
    scenario,
    plant=sim.make_plant(robot, plant),
    observers=observers,
    metrics=metric_options(controller),
    **(loop or {}),
  )
  return rec, rec.metrics()


def run_case(
  case: str,
  *,
  robot,
  plants: Sequence[str] = PLANTS,
  observers_factory: Callable[[str, ControllerSpec, str, Any], Sequence] | None = None,
  specs: Sequence[ControllerSpec] | None = None,
  loop: dict | None = None,
) -> dict:
  """Run every controller of ``case`` on every plant (through the sensing
  ``loop`` of :func:`run_one` if given: rows labelled with it).

  Args:
    robot: the compiled :class:`twsbr_mj.robot.mjmodel.RobotModel`.
    plants: "mujoco" and/or "analytic".
    observers_factory: ``f(case, spec, plant, controller) -> observers`` for
      each run (e.g. MCAP loggers); anything with a ``close()`` is closed
      after the run.
    specs: controllers (default :func:`case_controllers`).

  Returns {"scenario": dict, "rows": [metrics + controller/plant keys],
  "episodes": {(key, plant): RunRecord}}.
  """
  scenario = CASES[case]
  specs = case_controllers(case) if specs is None else specs
  rows, episodes = [], {}
  for spec in specs:
    for plant in plants:
      controller = spec.make(robot.params)
      observers = list(observers_factory(case, spec, plant, controller)) if observers_factory else []
      try:
        ep, m = run_one(robot, controller, scenario, plant=plant, observers=observers, loop=loop)
      finally:
        for obs in observers:
          close = getattr(obs, "close", None)
          if close is not None:
            close()
      if hasattr(controller, "stage_counts"):
        # periods solved by OSQP (hard pitch bound) / by the exact soft stage
        m["qp_stage_counts"] = list(controller.stage_counts)
      m.update(
        {
          "case": case,
          "controller": spec.key,
          "label": spec.label,
          "plant": plant,
          "paper": PAPER_FIGURES.get(case, {}).get(spec.key, ""),
          "settings": controller.settings() if hasattr(controller, "settings") else {},
        }
      )
      if loop:
        from twsbr_mj.sensing.quality import estimation_error, loop_label

        m.update(estimation_error(ep), sensing=loop_label(loop))
        m["label"] = f"{spec.label} [{m['sensing']}]"
      for obs in observers:
        if getattr(obs, "path", None) is not None:
          m["log"] = str(obs.path)
      rows.append(m)
      episodes[(spec.key, plant)] = ep
  return {"scenario": scenario.as_dict(), "rows": rows, "episodes": episodes}


def _status_cell(m: dict) -> str:
  cell = f"fell {m['end_time']:.2f}s" if m["status"] == "fell" else m["status"]
  return cell + ("*" if m.get("supply_saturated") else "")


TABLE_COLUMNS = columns(
  ("label", "controller", "s"),
  ("plant", "plant", "s"),
  ("status_cell", "status", "s"),
  "max_abs_psi",
  "max_abs_psi_ctrl",
  "max_abs_u_cmd",
  "frac_at_limit_pct",
  "rms_theta",
  "overshoot_theta_pct",
  "settling_theta_s",
  ("os_pos_edges", "os_pos[%] per edge", "s"),
  ("ts2_pos_edges", "ts2%_pos[s] per edge", "s"),
  ("entry2_edges", "entry2%_pos[s] per edge, common window", "s"),
  "final_pos_error_m",
  "rms_phi",
  "overshoot_phi_pct",
  "settling_phi_s",
  "solver_failures",
  "compute_median_us",
  "compute_p99_us",
  ("paper", "paper", "s"),
)


def _per_edge(m: dict, key: str, fmt: str) -> str | None:
  """``key`` (with {i}) of each position-reference edge, joined by "/"."""
  n = m.get("pos_edges") or 0
  return "/".join(format(m[key.format(i=i)], fmt) for i in range(1, n + 1)) if n else None


def _entries(m: dict) -> str | None:
  """The common window's figures per edge (:func:`twsbr_mj.sim.metrics.band_entries`):
  the first entry into the 2 % band [s], "!" where the position leaves the band again
  before the next edge; "/" between edges."""
  n = m.get("pos_edges") or 0
  cells = []
  for i in range(1, n + 1):
    e = m.get(f"entry2_edge{i}_s")
    if e is None:
      return None
    cells.append(
      ("never" if e == float("inf") else f"{e:.2f}") + ("!" if m.get(f"left_band_edge{i}") else "")
    )
  return "/".join(cells) if cells else None


def format_case_table(rows: list[dict]) -> str:
  """The table of one case (rows from :func:`run_case`); per-edge position
  figures (overshoot, 2 % settling) show as "edge 1/edge 2"."""
  view = []
  for m in rows:
    v = dict(m)
    v["status_cell"] = _status_cell(m)
    frac = m.get("frac_at_limit")
    v["frac_at_limit_pct"] = None if frac is None else 100.0 * frac
    v["os_pos_edges"] = _per_edge(m, "overshoot_pos_edge{i}_pct", ".0f")
    v["ts2_pos_edges"] = _per_edge(m, "settling2_pos_edge{i}_s", ".2f")
    v["entry2_edges"] = _entries(m)
    if m["status"] != "completed":
      # a fallen run's tracking and settling figures describe the fall, not tracking
      for k in (
        "rms_theta",
        "rms_phi",
        "overshoot_theta_pct",
        "overshoot_phi_pct",
        "settling_theta_s",
        "settling_phi_s",
        "os_pos_edges",
        "ts2_pos_edges",
        "entry2_edges",
        "final_pos_error_m",
      ):
        v[k] = None
    view.append(v)
  return format_table(view, TABLE_COLUMNS)


def min_time_bound(case: str, params: RobotParams):
  """The fastest rest-to-rest move of case 2's position pulse (each edge is a
  move of its amplitude) under the pitch bound, on the linear model
  (:func:`twsbr_mj.paper.bounds.min_time_rest_to_rest`); None for case 1 (no bound)."""
  if case != "case2":
    return None
  from twsbr_mj.paper import bounds

  move = next(r.amplitude for r in CASES[case].references if r.signal == "position")
  return bounds.min_time_rest_to_rest(params, abs(move), PSI_BOUND)


def format_min_time_bound(b) -> str:
  """One line: the bound beside the case-2 table."""
  return (
    f"min-time bound: a {b.distance:g} m rest-to-rest move with |psi| <= {b.psi_max:g} rad "
    f"takes >= {b.time:.2f} s on the linear model, any input (steady acceleration "
    f"{b.accel:.4f} m/s^2 at {b.psi_max:g} rad, peak speed {b.peak_speed:.3f} m/s; "
    f"bang-bang lean{'' if b.exact else '; NOT exact: wheel friction couples the rates'}); "
    f"a controller previewing the edge can start before it"
  )


def run_paper(
  *,
  out: Path = DEFAULT_OUT,
  robot=None,
  plants: Sequence[str] = PLANTS,
  figures: bool = True,
  log_dir: Path | None = None,
  echo=print,
  loop: dict | None = None,
  policy: str | Path | None = None,
) -> dict:
  """``twsbr bench paper``: both cases, tables, JSON, figures, logs. Returns the JSON dict.

  ``loop``: every run through these sensors, estimator and delay
  (:func:`run_one`; rows labelled, estimation errors printed below each table).
  ``policy``: a learned policy's file, run as one more row of both cases."""
  from twsbr_mj.robot.mjmodel import RobotModel

  t0 = time.perf_counter()
  robot = robot if robot is not None else RobotModel()
  # every file the study writes is checked before the first run: a folder, a
  # FIFO or a device named like one of them fails now, not after the study
  out = outputs.output_dir("--out", out)
  targets = [out / "paper.json"]
  if figures:
    targets += [out / f"{case}_{plant}.png" for case in CASES for plant in plants]
  for path in targets:
    outputs.check_file("--out", path, force=True)
  loggers: list = []
  factory = _logger_factory(robot, log_dir, plants, loggers) if log_dir is not None else None
  result: dict = {
    "robot": "NXTway-GS (Yamamoto 2008) default parameters; the paper's own parameter set is not legible",
    "params": robot.params.as_dict(),
    "u_limit": U_LIMIT,
    "psi_bound": PSI_BOUND,
    "psi_backoff": PSI_BACKOFF,
    "policy": None if policy is None else str(policy),
    "cases": {},
  }
  if loop:
    from twsbr_mj.sensing.quality import loop_label

    result["sensing"] = {
      "label": loop_label(loop),
      "profile": loop["sensing"].as_dict(),
      "estimator": getattr(loop["estimator"], "name", "none"),
      "delay": loop["delay"],
      "seed": loop["seed"],
    }
  for case in CASES:
    specs = case_controllers(case) + ([policy_spec(policy)] if policy is not None else [])
    res = run_case(case, robot=robot, plants=plants, observers_factory=factory, loop=loop, specs=specs)
    sc = CASES[case]
    echo(f"\n== {case}: {sc.description} ==")
    echo(format_case_table(res["rows"]))
    echo(
      "ts2%_pos: 2 % settling, each window ending the controller's preview before the next edge; "
      "entry2%_pos: first entry into the 2 % band on the window common to every controller "
      "(edge to next edge), '!' where it leaves the band again before the next edge"
    )
    if loop and loop.get("estimator") is not None:
      from twsbr_mj.sensing.quality import format_estimation_table

      echo(format_estimation_table(res["rows"]))
    if any(r.get("supply_saturated") for r in res["rows"]):
      echo(
        f"* commanded more than the {robot.params.v_supply:g} V supply: the motor driver "
        "saturated (see --set v_supply=...)"
      )
    entry = {"scenario": res["scenario"], "rows": res["rows"], "paper": PAPER_FIGURES.get(case, {})}
    bound = min_time_bound(case, robot.params)
    if bound is not None:
      echo(format_min_time_bound(bound))
      entry["min_time_bound"] = bound.as_dict()
    if figures:
      from twsbr_mj.sim import plots

      entry["figures"] = []
      sat = {(r["controller"], r["plant"]) for r in res["rows"] if r.get("supply_saturated")}
      for plant in plants:
        eps = {
          spec.label + (" (supply-saturated)" if (spec.key, plant) in sat else ""): res["episodes"][
            (spec.key, plant)
          ]
          for spec in case_controllers(case)
          if (spec.key, plant) in res["episodes"]
        }
        path = out / f"{case}_{plant}.png"
        through = f", {result['sensing']['label']}" if loop else ""
        with outputs.replacing("--out", path, force=True) as tmp:  # whole, or the old one stays
          plots.paper_figure(
            eps,
            tmp,
            title=f"{case} ({plant}{through}): {sc.description}",
            u_limit=U_LIMIT,
            psi_bound=PSI_BOUND if case == "case2" else None,
            v_supply=robot.params.v_supply,
            wheel_radius=robot.params.R,
          )
        entry["figures"].append(str(path))
    result["cases"][case] = entry
  result["wall_s"] = time.perf_counter() - t0
  path = out / "paper.json"
  write_json(path, result, option="--out")
  echo(
    "\nrobot: NXTway-GS defaults (not the paper's parameter set, which is not legible); "
    "pulses: see README; paper figures beside."
  )
  echo(
    f"wrote {path}"
    + (" and figures" if figures else "")
    + (f"; logs in {log_dir}/" if log_dir is not None else "")
    + f" ({result['wall_s']:.1f} s)"
  )
  failed = [lg.write_error for lg in loggers if lg.write_error is not None]
  if failed:  # a full disk: the study is done and its JSON written; the logs' .part are kept
    raise failed[0]
  return result


def _log_path(log_dir: Path, case: str, key: str, plant: str) -> Path:
  return log_dir / f"{case}_{key}_{plant}.mcap"


def _logger_factory(robot, log_dir: Path, plants: Sequence[str], loggers: list):
  """The observers factory of :func:`run_case` writing one log per run to
  ``log_dir``; every name checked first (a re-run replaces its own earlier
  logs, regular files only); the loggers are appended to ``loggers``."""
  from twsbr_mj.log.writer import McapLogger, part_path

  log_dir = outputs.output_dir("--log-dir", log_dir)
  for case in CASES:
    for spec in case_controllers(case):
      for plant in plants:
        path = _log_path(log_dir, case, spec.key, plant)
        outputs.check_file("--log-dir", path, force=True, reserve=len(".part"))
        outputs.check_file("--log-dir", part_path(path), force=True)

  def factory(case, spec, plant, controller):
    path = _log_path(log_dir, case, spec.key, plant)
    part = part_path(path)
    if outputs.kind_of("--log-dir", part) == "file":  # a re-run replaces its own earlier log
      try:
        part.unlink()
      except OSError as e:
        raise outputs.os_error("--log-dir", part, e) from None
    logger = McapLogger(
      path,
      robot=robot,
      force=True,
      option="--log-dir",
      extra={"bench": "paper", "case": case, "controller_key": spec.key},
    )
    loggers.append(logger)
    return [logger]

  return factory


# --- sweeps ---------------------------------------------------------------------

HORIZONS_P = (5, 10, 20)
HORIZONS_M = (1, 2, 5)
# position pulse amplitudes [m] scanned upwards until the first fall
AMPLITUDES = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.25, 1.5, 2.0, 3.0)
SMOKE_AMPLITUDES = (0.1, 0.4, 1.0)


def sweep_scenario(position: float) -> Scenario:
  """The case-2 timing with a position pulse of ``position`` m and no yaw pulse."""
  return paper_scenario(f"pulse_{position:g}m", position=position, yaw=0.0)


TRACK_FRACTION = 0.9  # "tracks" a pulse: the position reaches 90% of it while it lasts


def largest_survived(
  robot, make: Callable[[], Any], *, amplitudes: Sequence[float] = AMPLITUDES, plant: str = "mujoco"
) -> dict:
  """Scan position pulses upwards; the largest amplitude before the first fall.

  Surviving is not falling; a controller that hardly moves survives
  everything, so the scan also reports the largest pulse it *tracks* (the
  position reaches TRACK_FRACTION of the pulse before it ends), counting only
  amplitudes up to the first fall.

  Returns {"largest_m": float or None (fell at the smallest), "first_fall_m":
  float or None (survived all), "largest_tracked_m": float or None, "runs":
  [{amplitude_m, status, tracked, max_abs_psi, max_abs_u_cmd}]}.
  """
  runs, largest, first_fall, tracked_max = [], None, None, None
  for a in amplitudes:
    sc = sweep_scenario(a)
    ep, m = run_one(robot, make(), sc, plant=plant)
    pulse = sc.references[0]
    during = (ep.t >= pulse.start) & (ep.t < pulse.start + pulse.width)
    pos = robot.params.R * ep.x[during, 0]
    tracked = bool(m["status"] == "completed" and pos.size and pos.max() >= TRACK_FRACTION * a)
    runs.append(
      {
        "amplitude_m": a,
        "status": m["status"],
        "tracked": tracked,
        "max_abs_psi": m["max_abs_psi"],
        "max_abs_u_cmd": m["max_abs_u_cmd"],
      }
    )
    if m["status"] != "completed":
      first_fall = a
      break
    largest = a
    if tracked:
      tracked_max = a
  return {"largest_m": largest, "first_fall_m": first_fall, "largest_tracked_m": tracked_max, "runs": runs}


def sweep_variants() -> list[tuple[str, dict]]:
  """MPC variants of the sweep: (label, MPCController keyword arguments)."""
  return [
    ("MPC", {}),
    ("MPC |u|<=5V", {"u_limit": U_LIMIT}),
    ("MPC |u|<=5V |psi|<=0.01", {"u_limit": U_LIMIT, "psi_limit": PSI_BOUND}),
  ]


SWEEP_COLUMNS = columns(
  ("label", "controller", "s"),
  ("p", "p", "d"),
  ("m", "m", "d"),
  ("case2_status", "case2", "s"),
  "max_abs_psi",
  "max_abs_psi_ctrl",
  "max_abs_u_cmd",
  "compute_median_us",
  "compute_p99_us",
  ("cond_P", "cond(P)", ".1e"),
  ("largest_m", "survives[m]", ".2f"),
  ("first_fall_m", "falls at[m]", ".2f"),
  ("largest_tracked_m", "tracks[m]", ".2f"),
)


def run_sweep(*, out: Path = DEFAULT_SWEEP_OUT, robot=None, smoke: bool = False, echo=print) -> dict:
  """``twsbr bench sweep``: horizons x MPC variants, amplitude scan, LQR beside."""
  from twsbr_mj.robot.mjmodel import RobotModel

  t0 = time.perf_counter()
  path = outputs.output_dir("--out", out) / "sweep.json"
  outputs.check_file("--out", path, force=True)  # before the sweep, not after it
  robot = robot if robot is not None else RobotModel()
  params = robot.params
  amps = SMOKE_AMPLITUDES if smoke else AMPLITUDES
  ps, ms = ((10,), (2,)) if smoke else (HORIZONS_P, HORIZONS_M)
  rows = []

  def add(label, make, p=None, m=None):
    try:
      ctrl = make()
    except InputError as e:  # the conditioning guard refuses the horizon: a row saying so
      rows.append({"label": label, "p": p, "m": m, "case2_status": "refused", "refused": str(e)})
      return
    _, c2 = run_one(robot, ctrl, CASES["case2"])
    scan = largest_survived(robot, make, amplitudes=amps)
    rows.append(
      {
        "label": label,
        "p": p,
        "m": m,
        "case2_status": _status_cell(c2),
        # condition number of the QP's Hessian over its decision variables
        "cond_P": getattr(ctrl, "condition", None),
        "soft_stage_periods": (ctrl.stage_counts[-1] if getattr(ctrl, "psi_limit", None) else None),
        "max_abs_psi": c2["max_abs_psi"],
        "max_abs_psi_ctrl": c2["max_abs_psi_ctrl"],
        "max_abs_u_cmd": c2["max_abs_u_cmd"],
        "compute_median_us": c2["compute_median_us"],
        "compute_p99_us": c2["compute_p99_us"],
        "solver_failures": c2["solver_failures"],
        **scan,
      }
    )

  add("LQR", lambda: LQRController(params))
  add("LQR clipped 5V", lambda: LQRController(params, u_limit=U_LIMIT))
  for label, kw in sweep_variants():
    for p in ps:
      for m in ms:
        if m <= p:
          add(label, lambda kw=kw, p=p, m=m: MPCController(params, p=p, m=m, **kw), p, m)
  for N in (PRESTAB_N,) if smoke else SWEEP_PRESTAB_N:
    add(
      f"MPC pre-stabilised |u|<=5V |psi|<=0.01 ({PRESTAB_BACKOFF * 100:g}% back-off)",
      lambda N=N: prestabilised_mpc(params, N=N, u_limit=U_LIMIT, psi_limit=PSI_BOUND),
      N,
      N,
    )
  table = format_table(rows, SWEEP_COLUMNS)
  echo(f"== sweep: case 2 and position pulses {amps[0]:g}..{amps[-1]:g} m (1-9 s, no yaw), MuJoCo ==")
  echo(table)
  result = {"smoke": smoke, "amplitudes_m": list(amps), "rows": rows, "wall_s": time.perf_counter() - t0}
  write_json(path, result, option="--out")
  echo(f"wrote {path} ({result['wall_s']:.1f} s)")
  return result


# --- command line -----------------------------------------------------------------
