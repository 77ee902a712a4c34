"""The Foxglove layout shipped with the package (and attached inside every log).

A layout cannot be applied from inside an MCAP file: users open the .mcap in
Foxglove and import ``foxglove_layout.json`` (Layouts menu -> Import from
file). The file uses the format Foxglove exports (``configById`` +
``layout`` tree), which is what "Import from file" reads.

:func:`build_layout` is the source; the JSON file next to this module is its
output (tests/log/test_encoding.py::test_shipped_layout_is_the_generated_one
checks they agree). Regenerate with
``python -m twsbr_mj.log.layout``.
"""

from __future__ import annotations

import importlib.resources
import json
from pathlib import Path

LAYOUT_FILE = "foxglove_layout.json"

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


def _plot(title: str, series: list[dict], **extra) -> dict:
  return {
    "foxglovePanelTitle": title,
    "paths": series,
    "showXAxisLabels": True,
    "showYAxisLabels": True,
    "showLegend": True,
    "legendDisplay": "floating",
    "showPlotValuesInLegend": True,
    "isSynced": True,
    "xAxisVal": "timestamp",
    "sidebarDimension": 240,
    **extra,
  }


def build_layout(*, v_supply: float | None = None) -> dict:
  """The layout as a dict: a 3D view following the chassis, and plots of
  psi with the controller's bound (MPC's psi_limit; /limits.fall_* holds the
  fall limit, left out: it would flatten the plot); theta and its
  reference; phi and its reference; both voltages with the controller's
  limit and the supply, the voltage axis fixed to +-VOLTAGE_MARGIN v_supply
  [V] (default: the default parameters' supply; each log carries the layout
  of its own run's supply)."""
  if v_supply is None:
    from twsbr_mj.robot.params import RobotParams

    v_supply = RobotParams().v_supply
  v_range = round(VOLTAGE_MARGIN * float(v_supply), 6)
  c = _COLORS
  config = {
    "3D!robot": {
      "foxglovePanelTitle": "robot",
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
      [
        _series("/state.psi", "psi", c["measured"]),
        _series("/limits.psi_max", "+psi_limit", c["ctrl_limit"]),
        _series("/limits.psi_min", "-psi_limit", c["ctrl_limit"]),
      ],
    ),
    "Plot!theta": _plot(
      "wheel angle theta (position R theta) [rad]",
      [
        _series("/state.theta", "theta", c["measured"]),
        _series("/state.theta_ref", "theta_ref", c["reference"]),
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
        _series("/limits.controller_max", "+u_limit", c["ctrl_limit"]),
        _series("/limits.controller_min", "-u_limit", c["ctrl_limit"]),
      ],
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
      "first": {"direction": "column", "splitPercentage": 50, "first": "Plot!psi", "second": "Plot!theta"},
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


def layout_path() -> Path:
  """Where the packaged layout file is."""
  try:
    res = importlib.resources.files("twsbr_mj.log").joinpath(LAYOUT_FILE)
    with importlib.resources.as_file(res) as path:
      if path.is_file():
        return Path(path)
  except ModuleNotFoundError:
    pass
  return Path(__file__).resolve().parent / LAYOUT_FILE


def layout_text() -> str:
  """The packaged layout JSON (what is attached to every log)."""
  return layout_path().read_text()


if __name__ == "__main__":
  out = Path(__file__).resolve().parent / LAYOUT_FILE
  out.write_text(render())
  print(f"wrote {out}")
