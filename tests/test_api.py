"""The package root: the version and the lazy public API of its docstring."""

import importlib.metadata
import json
import math
import subprocess
import sys

import twsbr_mj


def test_import_is_light_and_the_api_is_listed():
  code = (
    "import json, sys, twsbr_mj\n"
    "heavy = sorted(m for m in ('numpy', 'mujoco', 'scipy') if m in sys.modules)\n"
    "print(json.dumps([heavy, dir(twsbr_mj)]))\n"
  )
  heavy, names = json.loads(
    subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
  )
  assert heavy == []
  assert {"run", "RobotModel", "load_scenario", "build_controller", "__version__"} <= set(names)
  assert twsbr_mj.__version__ == importlib.metadata.version("twsbr-mj")


def test_the_docstring_example_runs():
  import twsbr_mj as tw

  robot = tw.RobotModel()
  scenario = tw.load_scenario("pulse")
  controller = tw.build_controller("lqr", robot.params, {"Ts": 0.1})
  record = tw.run(robot, controller, scenario)
  assert record.status.value == "completed"
  assert record.end_time == scenario.duration
  assert math.isfinite(float(abs(record.x[:, 1]).max()))  # the pitch stayed a number
  assert "run" in twsbr_mj.__doc__ and "build_controller" in twsbr_mj.__doc__


def test_an_unknown_name_is_an_attribute_error():
  try:
    twsbr_mj.nope  # noqa: B018
  except AttributeError as e:
    assert "nope" in str(e)
  else:
    raise AssertionError("twsbr_mj.nope did not raise")
