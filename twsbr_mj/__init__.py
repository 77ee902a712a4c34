"""twsbr-mj: a MuJoCo benchmark of a two-wheeled self-balancing robot (NXTway-GS class).

The public API, imported lazily (``import twsbr_mj`` imports neither NumPy nor
MuJoCo)::

  import twsbr_mj as tw
  robot = tw.RobotModel()                              # the MJCF robot, from RobotParams
  scenario = tw.load_scenario("pulse")                 # a built-in name or a .toml path
  controller = tw.build_controller("lqr", robot.params, {"Ts": 0.1})
  record = tw.run(robot, controller, scenario)         # -> a RunRecord

The rooms (subpackages) and their layering: CONTRIBUTING.md.
"""

from importlib import import_module

# name -> (module, attribute): the API, imported on first use
_API = {
  "run": ("twsbr_mj.sim.runner", "run"),
  "RobotModel": ("twsbr_mj.robot.mjmodel", "RobotModel"),
  "RobotParams": ("twsbr_mj.robot.params", "RobotParams"),
  "SimOptions": ("twsbr_mj.robot.mjmodel", "SimOptions"),
  "load_scenario": ("twsbr_mj.sim.scenarios", "load"),
  "build_controller": ("twsbr_mj.controllers.catalog", "build"),
  "InputError": ("twsbr_mj.core.errors", "InputError"),
}
__all__ = ["__version__", *_API]


def _version() -> str:
  from importlib.metadata import PackageNotFoundError, version

  try:
    return version("twsbr-mj")
  except PackageNotFoundError:  # a source tree that is not installed
    return "0+unknown"


def __getattr__(name: str):
  # looked up on first use, like the API: `import twsbr_mj` (every command's
  # first step) stays a few milliseconds, so a Ctrl-C at start-up lands in main()
  if name == "__version__":
    globals()[name] = value = _version()
    return value
  if name in _API:
    module, attr = _API[name]
    value = getattr(import_module(module), attr)
    globals()[name] = value
    return value
  raise AttributeError(f"module 'twsbr_mj' has no attribute {name!r}")


def __dir__() -> list[str]:
  return sorted(__all__)
