"""The shipped Foxglove layouts (twsbr_mj.log.layout, foxglove_layout*.json)
as both apps read them: Foxglove Studio 1.48's and Lichtblick's plot panel
configuration (PlotConfig: legendDisplay "floating" | "top" | "left" | "none",
showPlotValuesInLegend, the panel title keys foxglovePanelTitle and
lichtblickPanelTitle). The apps' own rendering of them: tests/viewer."""

import json

import numpy as np
import pytest

from twsbr_mj.log import encoding as enc
from twsbr_mj.log import layout

FILES = (layout.LAYOUT_FILE, layout.LIMITS_LAYOUT_FILE, "foxglove_layout_sensing.json")
BOUNDS = {"/limits.psi_max", "/limits.psi_min", "/limits.controller_max", "/limits.controller_min"}


def _paths(lay: dict) -> set[str]:
  return {p["value"] for cfg in lay["configById"].values() for p in cfg.get("paths", [])}


def test_the_shipped_layouts_are_the_generated_ones():
  assert set(layout.GENERATED) == {layout.LAYOUT_FILE, layout.LIMITS_LAYOUT_FILE}
  for name, options in layout.GENERATED.items():
    assert layout.layout_text(name) == layout.render(layout.build_layout(**options)), name


@pytest.mark.parametrize("name", FILES)
def test_every_panel_is_titled_for_both_apps_and_every_legend_is_beside_its_plot(name):
  lay = json.loads(layout.layout_text(name))
  for pid, cfg in lay["configById"].items():
    title = cfg.get("foxglovePanelTitle")
    assert title and cfg.get("lichtblickPanelTitle") == title, pid
    if not pid.startswith("Plot!"):
      continue
    assert "[" in title and title.count("[") == title.count("]"), (pid, title)  # its unit
    assert cfg["showLegend"] and cfg["legendDisplay"] == "left", pid  # not over the plot
    assert cfg["showPlotValuesInLegend"] is False, pid  # no 17-digit values
    longest = max(len(p["label"]) for p in cfg["paths"])
    assert cfg["sidebarDimension"] >= 36 + 7 * longest, (pid, longest)  # checkbox + ~7 px a character
    assert len({p["label"] for p in cfg["paths"]}) == len(cfg["paths"]), pid


def test_the_main_layout_has_no_bound_a_controller_may_lack():
  """A controller without bounds logs NaN on /limits.psi_* and
  /limits.controller_*: the main layout plots none of them, the limits
  layout is the main one plus exactly those."""
  main = json.loads(layout.layout_text())
  limits = json.loads(layout.layout_text(layout.LIMITS_LAYOUT_FILE))
  assert not _paths(main) & BOUNDS
  assert _paths(limits) == _paths(main) | BOUNDS
  assert {"/limits.supply_max", "/limits.supply_min"} <= _paths(main)  # the supply: always finite
  for pid, cfg in main["configById"].items():  # otherwise the same panels
    other = dict(limits["configById"][pid])
    other["paths"] = [p for p in other.get("paths", []) if p["value"] not in BOUNDS]
    if "paths" not in cfg:
      other.pop("paths")
    assert other == cfg, pid
  spec = {"/state": enc.STATE, "/limits": enc.LIMITS}
  for path in _paths(limits):
    topic, _, field = path.partition(".")
    spec[topic].field(field)  # KeyError if the layout names a field the schema lacks


def test_the_position_is_plotted_in_metres(robot, tmp_path):
  """The position plot: /state.position and /state.position_ref [m], which a
  logged run holds as R theta and R theta_ref (decoded with mcap_protobuf,
  against the run record and the robot's wheel radius)."""
  from mcap.reader import make_reader
  from mcap_protobuf.decoder import DecoderFactory

  from twsbr_mj.controllers.lqr import LQRController
  from twsbr_mj.log.writer import McapLogger
  from twsbr_mj.sim import runner as sim
  from twsbr_mj.sim import scenarios

  cfg = json.loads(layout.layout_text())["configById"]["Plot!position"]
  assert "[m]" in cfg["foxglovePanelTitle"]
  assert [p["value"] for p in cfg["paths"]] == ["/state.position", "/state.position_ref"]
  assert enc.STATE.field("position").unit == enc.STATE.field("position_ref").unit == "m"
  path = tmp_path / "r.mcap"
  with McapLogger(path, robot=robot) as logger:
    rec = sim.run(
      robot,
      LQRController(robot.params, Ts=0.1),
      scenarios.load("pulse").with_changes(duration=1.5),
      observers=[logger],
    )
  R = robot.params.R
  got = []
  with open(path, "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for _, _, msg, m in reader.iter_decoded_messages(topics=["/state"]):
      got.append((msg.log_time, m.position, m.position_ref, m.theta))
  t_ns = np.rint(rec.t * 1e9).astype(np.int64)
  row = {int(t): i for i, t in enumerate(t_ns)}
  assert len(got) > 100
  for stamp, position, position_ref, theta in got:
    i = row[stamp]
    assert position == rec.x[i, 0] * R and theta == rec.x[i, 0]
    assert position_ref == rec.buffers["r"][i, 0] * R
  assert max(abs(p) for _, p, _, _ in got) > 0.01  # the pulse moved it: not all zeros
