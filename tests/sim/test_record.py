"""The run record: one declaration (record.COLUMNS) from which the runner's
buffers, the viewer channels' schemas and the log's exact blocks derive; and
one set of metrics, identical in `twsbr run`, `twsbr bench`, `twsbr report`."""

import json

import numpy as np
import pytest

from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.log import blocks
from twsbr_mj.log import encoding as enc
from twsbr_mj.log.reader import read_log
from twsbr_mj.log.writer import McapLogger
from twsbr_mj.sim import record, scenarios
from twsbr_mj.sim import runner as sim


def test_every_declared_column_is_a_record_attribute_with_its_shape(robot):
  rec = sim.run(robot, LQRController(robot.params), scenarios.load("tilt").with_changes(duration=0.5))
  rows = {record.PHYSICS: round(0.5 / robot.timestep) + 1, record.CONTROL: 5}
  for c in record.COLUMNS:
    a = getattr(rec, c.name)
    if c.width_setting and not getattr(rec.settings, c.width_setting):
      assert a is None, c.name  # a per-run width of 0: absent (the sensing columns, ideal run)
      continue
    assert a.dtype == np.dtype(c.dtype), c.name
    width = getattr(rec.settings, c.width_setting) if c.width_setting else len(c.parts)
    assert a.shape == ((rows[c.rate], width) if width else (rows[c.rate],)), c.name
  assert rec.settings.nq == robot.model.nq
  assert [c.name for c, _ in rec.columns()] == [c.name for c in record.COLUMNS if c.present(rec.settings)]


def test_the_viewer_schemas_are_generated_from_the_declaration():
  """Field for field: a split column's parts, a packed column's viewer name,
  then the derived fields; the protobuf descriptor holds exactly these."""
  from google.protobuf import descriptor_pb2

  for rate, spec in enc.VIEWER_SPECS.items():
    want = []
    for c in record.columns_at(rate):
      if c.viewer == "time":
        continue
      want += [p.name for p in c.parts] if (c.viewer == "split" and c.parts) else [c.field_name]
    want += [d.name for d in record.DERIVED if d.rate == rate]
    assert [f.name for f in spec.fields] == want
    fds = descriptor_pb2.FileDescriptorSet.FromString(enc.file_descriptor_set())
    (msg,) = [m for m in fds.file[0].message_type if m.name == spec.short_name]
    assert [f.name for f in msg.field] == want
    assert [f.number for f in msg.field] == list(range(1, len(want) + 1))


def test_a_new_column_flows_through_blocks_and_reader(robot, tmp_path, monkeypatch):
  """Declare one more column and nothing else: the runner allocates it, the
  log stores it, the reader brings it back (no second list to edit)."""
  extra = record.Column("energy", record.CONTROL, "f8", "a test column [J]", unit="J")
  monkeypatch.setattr(record, "COLUMNS", record.COLUMNS + (extra,))
  monkeypatch.setattr(record, "COLUMN", {**record.COLUMN, "energy": extra})
  monkeypatch.setattr(record.RunRecord, "energy", property(lambda self: self.column("energy")), raising=False)

  class Fill:
    def start(self, rec):
      pass

    def period(self, rec, period):
      rec.buffers["energy"][period.k] = 0.5 * period.k

    def finish(self, rec):
      pass

  path = tmp_path / "r.mcap"
  with McapLogger(path, robot=robot) as lg:
    rec = sim.run(
      robot,
      LQRController(robot.params),
      scenarios.load("tilt").with_changes(duration=2.0),
      observers=[Fill(), lg],
    )
  back = read_log(path).record
  np.testing.assert_array_equal(back.column("energy"), 0.5 * np.arange(20))
  np.testing.assert_array_equal(back.column("energy"), rec.column("energy"))


def test_block_columns_are_the_declared_ones(robot, tmp_path):
  import pyarrow as pa

  path = tmp_path / "r.mcap"
  with McapLogger(path, robot=robot) as lg:
    rec = sim.run(
      robot, LQRController(robot.params), scenarios.load("tilt").with_changes(duration=0.5), observers=[lg]
    )
  from mcap.reader import make_reader

  with open(path, "rb") as f:
    atts = {a.name: a.data for a in make_reader(f).iter_attachments()}
  for rate in record.RATES:
    table = pa.ipc.open_stream(atts[blocks.block_name(rate, 0)]).read_all()
    assert table.column_names == [c.name for c in record.columns_at(rate) if c.present(rec.settings)]
    assert table.schema == blocks.arrow_schema(rec.settings, rate).with_metadata(table.schema.metadata)


def _nan_equal(a, b):
  assert set(a) == set(b)
  for k in a:
    if isinstance(a[k], float) and np.isnan(a[k]):
      assert b[k] is None or np.isnan(b[k]), k
    else:
      assert a[k] == b[k], k


def test_run_report_and_bench_print_the_same_metrics(tmp_path, cli_run):
  """The same MPC run, three ways: `twsbr run --json`, `twsbr report --json`
  of its log, and the bench's metric function on the same controller and
  scenario. Before the record, bench scored overshoot/settling with a lead of
  preview*Ts and run/report with none: different figures for one run."""
  from twsbr_mj.controllers.mpc import MPCController
  from twsbr_mj.paper import study as bench
  from twsbr_mj.robot.mjmodel import RobotModel

  log = tmp_path / "mpc.mcap"
  code, out, err = cli_run(
    ["run", "--controller", "mpc", "--u-limit", "5", "--scenario", "pulse", "--json", "--log", str(log)]
  )
  assert code == 0, err
  m_run = json.loads(out)
  code, out, err = cli_run(["report", str(log), "--json", "--no-plots"])
  assert code == 0, err
  m_report = json.loads(out)
  assert m_report.pop("matches_run") and m_report.pop("max_abs_diff") == 0
  robot = RobotModel()
  ctrl = MPCController(robot.params, u_limit=5.0)
  _, m_bench = bench.run_one(robot, ctrl, scenarios.load("pulse"))
  keys = set(m_bench)
  assert keys <= set(m_run) and keys <= set(m_report)
  assert m_run["preview_s"] == pytest.approx(1.0)  # p = 10 periods of 0.1 s
  assert {k: m_run[k] for k in keys if "compute" not in k} == {
    k: m_report[k] for k in keys if "compute" not in k
  }
  for k in keys:  # identical, timings aside (bench ran it again)
    if "compute" in k:
      continue
    a, b = m_bench[k], m_run[k]
    if isinstance(a, float) and not np.isfinite(a):
      assert b is None, k  # JSON: non-finite as null
    else:
      assert a == b, k
  # and the compute times of run and report are the same numbers
  assert m_run["compute_median_us"] == m_report["compute_median_us"]
