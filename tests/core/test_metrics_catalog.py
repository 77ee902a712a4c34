"""Each metric is declared once (twsbr_mj.core.metrics) and every table and the
campaign schema take it from there."""

from twsbr_mj.campaign import schema
from twsbr_mj.core.metrics import METRICS, columns
from twsbr_mj.core.tables import RUN_COLUMNS
from twsbr_mj.paper import study


def test_every_figure_a_run_reports_is_declared(robot):
  """A bounded MPC's run (frac_at_limit) and a sensed run (psi_est_*) included."""
  from twsbr_mj.controllers.lqr import LQRController
  from twsbr_mj.controllers.mpc import MPCController
  from twsbr_mj.estimators.kalman import KalmanFilter
  from twsbr_mj.sensing.profile import load as load_profile
  from twsbr_mj.sim import runner, scenarios

  short = scenarios.load("pulse").with_changes(duration=2.0)
  plain = runner.run(robot, MPCController(robot.params, u_limit=5.0), short)
  nxt = load_profile("nxt")
  sensed = runner.run(
    robot,
    LQRController(robot.params),
    short,
    sensing=nxt,
    estimator=KalmanFilter(robot.params, nxt),
    seed=1,
  )
  from twsbr_mj.sensing.quality import estimation_error

  keys = set(plain.metrics()) | set(sensed.metrics()) | set(estimation_error(sensed))
  assert {"frac_at_limit", "psi_est_rms"} <= keys
  assert keys <= set(METRICS), sorted(keys - set(METRICS))


def test_tables_and_schema_use_the_declared_header_and_doc():
  for key, header, fmt in RUN_COLUMNS + study.TABLE_COLUMNS + study.SWEEP_COLUMNS:
    if key in METRICS:
      assert (header, fmt) == (METRICS[key].heading, METRICS[key].fmt), key
  # the run and the paper tables name the same figure the same way (they did not)
  run = {k: h for k, h, _ in RUN_COLUMNS}
  paper = {k: h for k, h, _ in study.TABLE_COLUMNS}
  assert all(paper[k] == h for k, h in run.items() if k in paper)
  for f in schema.FIELDS:  # the metric columns (status, end_time: identity columns of their own)
    if f.name in schema.METRIC_NAMES or not f.deterministic and f.name in METRICS:
      m = METRICS[f.name]
      assert (f.doc, f.unit, f.type) == (m.doc, m.unit, m.dtype), f.name


def test_columns_passes_a_tables_own_columns_through():
  assert columns("max_abs_psi", ("label", "controller", "s")) == [
    ("max_abs_psi", "max|psi|[rad]", ".4f"),
    ("label", "controller", "s"),
  ]
