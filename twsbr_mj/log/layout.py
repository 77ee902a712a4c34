"""The Foxglove layouts shipped with the package (the main one is also attached inside every log).

A layout cannot be applied from inside an MCAP file: users open the .mcap in
Foxglove (or Lichtblick) and import ``foxglove_layout.json`` (Layouts menu ->
Import from file). The file uses the format Foxglove exports (``configById`` +
``layout`` tree), which is what "Import from file" reads, in Foxglove Studio
1.48 and in Lichtblick alike.

Two layouts: ``foxglove_layout.json`` for any run (the state, its references
and the supply), and ``foxglove_layout_limits.json``, the same with the
controller's own bounds (the MPC's pitch bound, the input limit) for a run
whose controller has them: a run without them logs NaN bounds, which the apps
show as empty legend entries.

Readability, for both apps: each panel's title under both keys the apps read
(``foxglovePanelTitle``, ``lichtblickPanelTitle``), with its unit (neither
app's plot configuration has an axis label); the legend beside the plot
(``legendDisplay: "left"``, wide enough for every label), not floating over
its upper left corner, where the transients are; no values in the legend
(the apps print a double with all its 16-17 digits and have no precision
setting; hovering a plot still shows them).

:func:`build_layout` is the source; the JSON files next to this module are its
output (tests/log/test_encoding.py::test_shipped_layout_is_the_generated_one
and tests/log/test_layout.py check they agree). Regenerate with
``python -m twsbr_mj.log.layout``.
"""

from __future__ import annotations

import importlib.resources
import json
from pathlib import Path

LAYOUT_FILE = "foxglove_layout.json"
LIMITS_LAYOUT_FILE = "foxglove_layout_limits.json"  # with the controller's bounds
# [px] the legend's width beside each plot: its longest label ("position_ref",
# "+psi_limit") whole, in the apps' default font
LEGEND_WIDTH = 130

_COLORS = {
  "measured": "#1f77b4",
  "reference": "#d62728",
  "left": "#1f77b4",
  "right": "#ff7f0e",
  "limit": "#7f7f7f",
  "ctrl_limit": "#9467bd",
}


def _series(path: str, label: str, color: str) -> dict:
  return {"value": path, "enabled": True, "timestampMethod": "receiveTime", "label": label, "color": color}


# the voltage plot's range: the supply lines +-v_supply sit inside it, not on its edge
VOLTAGE_MARGIN = 1.25


def titles(title: str) -> dict:
  """A panel's title, under the key of each app (Foxglove, Lichtblick)."""
  return {"foxglovePanelTitle": title, "lichtblickPanelTitle": title}


def _plot(title: str, series: list[dict], **extra) -> dict:
  return {
    **titles(title),
    "paths": series,
    "showXAxisLabels": True,
    "showYAxisLabels": True,
    "showLegend": True,
    "legendDisplay": "left",
    "showPlotValuesInLegend": False,
    "isSynced": True,
    "xAxisVal": "timestamp",
    "sidebarDimension": LEGEND_WIDTH,
    **extra,
  }


def build_layout(*, v_supply: float | None = None, controller_limits: bool = False) -> dict:
  """The layout as a dict: a 3D view following the chassis, and plots of
  psi [rad]; the position R theta [m] (the forward travel, /state.position)
  and its reference; phi [rad] and its reference; both voltages [V] with the
  supply, the voltage axis fixed to +-VOLTAGE_MARGIN v_supply [V] (default:
  the default parameters' supply; each log carries the layout of its own
  run's supply). With ``controller_limits`` also the controller's bounds:
  psi's (the MPC's psi_limit; /limits.fall_* holds the fall limit, left out:
  it would flatten the plot) and the input limit (a controller without one
  logs NaN: the layout without them is the one for it)."""
  if v_supply is None:
    from twsbr_mj.robot.params import RobotParams

    v_supply = RobotParams().v_supply
  v_range = round(VOLTAGE_MARGIN * float(v_supply), 6)
  c = _COLORS
  config = {
    "3D!robot": {
      **titles("robot"),
      "followTf": "chassis",
      "followMode": "follow-position",
      "cameraState": {
        "perspective": True,
        "distance": 0.9,
        "phi": 70.0,
        "thetaOffset": 135.0,
        "target": [0, 0, 0],
        "targetOffset": [0, 0, 0.08],
        "targetOrientation": [0, 0, 0, 1],
        "fovy": 45.0,
        "near": 0.01,
        "far": 500.0,
      },
      "scene": {"transforms": {"showLabel": False, "axisScale": 0.3}},
      "transforms": {},
      "topics": {"/scene": {"visible": True}},
      "layers": {
        "grid": {
          "visible": True,
          "layerId": "foxglove.Grid",
          "instanceId": "grid",
          "label": "Grid",
          "frameId": "world",
          "size": 4,
          "divisions": 40,
          "lineWidth": 1,
          "color": "#248eff",
          "position": [0, 0, 0.0005],
          "rotation": [0, 0, 0],
          "order": 1,
        }
      },
      "imageMode": {},
    },
    "Plot!psi": _plot(
      "pitch psi [rad]",
      [_series("/state.psi", "psi", c["measured"])]
      + (
        [
          _series("/limits.psi_max", "+psi_limit", c["ctrl_limit"]),
          _series("/limits.psi_min", "-psi_limit", c["ctrl_limit"]),
        ]
        if controller_limits
        else []
      ),
    ),
    "Plot!position": _plot(
      "position R theta [m]",
      [
        _series("/state.position", "position", c["measured"]),
        _series("/state.position_ref", "position_ref", c["reference"]),
      ],
    ),
    "Plot!phi": _plot(
      "yaw phi [rad]",
      [_series("/state.phi", "phi", c["measured"]), _series("/state.phi_ref", "phi_ref", c["reference"])],
    ),
    "Plot!voltage": _plot(
      "motor voltages [V]",
      [
        _series("/state.v_l", "v_l", c["left"]),
        _series("/state.v_r", "v_r", c["right"]),
        _series("/limits.supply_max", "+v_supply", c["limit"]),
        _series("/limits.supply_min", "-v_supply", c["limit"]),
      ]
      + (
        [
          _series("/limits.controller_max", "+u_limit", c["ctrl_limit"]),
          _series("/limits.controller_min", "-u_limit", c["ctrl_limit"]),
        ]
        if controller_limits
        else []
      ),
      minYValue=-v_range,
      maxYValue=v_range,
    ),
  }
  tree = {
    "direction": "row",
    "splitPercentage": 45,
    "first": "3D!robot",
    "second": {
      "direction": "column",
      "splitPercentage": 50,
      "first": {"direction": "column", "splitPercentage": 50, "first": "Plot!psi", "second": "Plot!position"},
      "second": {"direction": "column", "splitPercentage": 50, "first": "Plot!phi", "second": "Plot!voltage"},
    },
  }
  return {
    "configById": config,
    "globalVariables": {},
    "userNodes": {},
    "playbackConfig": {"speed": 1.0},
    "layout": tree,
  }


def render(layout: dict | None = None) -> str:
  """The layout as the text stored in the JSON file."""
  return json.dumps(build_layout() if layout is None else layout, indent=2) + "\n"


def layout_path(name: str = LAYOUT_FILE) -> Path:
  """Where the packaged layout file ``name`` is."""
  try:
    res = importlib.resources.files("twsbr_mj.log").joinpath(name)
    with importlib.resources.as_file(res) as path:
      if path.is_file():
        return Path(path)
  except ModuleNotFoundError:
    pass
  return Path(__file__).resolve().parent / name


def layout_text(name: str = LAYOUT_FILE) -> str:
  """The packaged layout JSON ``name`` (the main one: what is attached to every log)."""
  return layout_path(name).read_text()


GENERATED = {LAYOUT_FILE: {}, LIMITS_LAYOUT_FILE: {"controller_limits": True}}  # file -> build_layout options


if __name__ == "__main__":
  for name, options in GENERATED.items():
    out = Path(__file__).resolve().parent / name
    out.write_text(render(build_layout(**options)))
    print(f"wrote {out}")
