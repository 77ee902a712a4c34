"""The options of ``twsbr run``: --controller, --plant, --Ts, --timestep,
--integrator, --motor, --u-limit, --json, --log, --force and stray arguments
(invariant: strategies.py)."""

from __future__ import annotations

import math
import re
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st
from strategies import (
  ARG_TEXT,
  CLI_NUMBER_TEXT,
  LOG_UNIFORM,
  Expect,
  _float_or_none,
  _settings,
  check,
  invoke,
  option,
  path_name,
)


def _choice_values(options):
  cases = st.sampled_from(options).flatmap(
    lambda o: st.sampled_from([o, o.upper(), o.title(), f" {o}", f"{o} ", o.swapcase()])
  )
  return st.one_of(cases, cases, ARG_TEXT, st.sampled_from(["", "-", "--json", "lqr,mpc"]))


def _valid_choice(value: str, options) -> bool:
  return not value.startswith("-") and value.strip().lower() in options


def _positive_text(value: str) -> bool | None:
  """False if ``value`` cannot be a positive finite number on the command line."""
  x = _float_or_none(value)
  if value.startswith("-") or x is None or not math.isfinite(x) or x <= 0:
    return False
  return None  # maybe


TS_TEXT = st.one_of(
  st.sampled_from(["0.1", "0.05", "0.02", "0.01", "0.005", "0.001", "0.0005", "1", "0.2"]),
  CLI_NUMBER_TEXT,
  LOG_UNIFORM.map(repr),
)
DT_TEXT = st.one_of(
  st.sampled_from(["0.0005", "0.001", "0.002", "0.005", "0.01", "0.00025"]),
  st.sampled_from(["1e-300", "5e-324", "2.2e-308", "1e-12", "1e-9", "1e300", "1", "0.05", "0"]),
  CLI_NUMBER_TEXT.filter(lambda t: (_float_or_none(t) or 1) >= 1e-2 or (_float_or_none(t) or 1) < 1e-8),
)
U_TEXT = st.one_of(st.sampled_from(["8", "1", "0.5", "1e-300", "5e-324", "1e300"]), CLI_NUMBER_TEXT)


@st.composite
def run_options(draw, short: Path, tmp_path_factory):
  expect = Expect(strict=False)
  argv = ["run"]
  scenario = draw(st.sampled_from(["short"] * 8 + ["name", "missing", "folder"]))
  if scenario == "short":
    argv += ["--scenario", str(short)]
  elif scenario == "name":
    v = draw(
      st.one_of(st.sampled_from(["TILT", "Tilt", " tilt", "tilt.toml", "nope"]), ARG_TEXT).filter(
        lambda v: not v.startswith("-")
      )
    )
    argv += ["--scenario", v]
    expect.bad(option("--scenario"))
  elif scenario == "missing":
    argv += ["--scenario", str(short.with_name("missing.toml"))]
    expect.bad(option("--scenario") + path_name("missing.toml"))
  else:
    argv += ["--scenario", str(short.parent)]
    expect.bad(option("--scenario") + path_name(short.parent))
  for opt, options in (
    ("--controller", ("lqr", "mpc")),
    ("--plant", ("mujoco", "analytic")),
    ("--integrator", ("euler", "implicitfast", "implicit", "rk4")),
    ("--motor", ("affine", "callback", "dcmotor")),
  ):
    if draw(st.booleans()):
      v = draw(_choice_values(options))
      argv += [opt, v]
      (expect.vary if _valid_choice(v, options) else expect.bad)(option(opt))
  for opt, values in (("--Ts", TS_TEXT), ("--timestep", DT_TEXT), ("--u-limit", U_TEXT)):
    if draw(st.booleans()):
      v = draw(values)
      argv += [opt, v]
      if _positive_text(v) is False:
        expect.bad(option(opt))
      else:
        expect.vary(option(opt) + (option("timestep") if opt == "--Ts" else option("Ts")))
  if draw(st.integers(0, 3)) == 0:
    argv.append("--json")
  log = None
  target = draw(st.sampled_from([None] * 6 + ["new", "exists", "exists_force", "folder", "no_dir"]))
  if target is not None:
    folder = tmp_path_factory.mktemp("log")
    log = folder / "run.mcap"
    if target == "no_dir":  # created by the logger
      log = folder / "new" / "run.mcap"
    if target.startswith("exists"):
      log.write_bytes(b"keep me")
    if target == "folder":
      log.mkdir()
    argv += ["--log", str(log)]
    if target == "exists_force":
      argv.append("--force")
    needles = option("--log") + option("--force") + path_name(log)
    (expect.bad if target in ("exists", "folder") else expect.vary)(needles)
  if draw(st.integers(0, 10)) == 0:
    junk = draw(st.sampled_from(["--bogus", "--ts", "extra", "--json=1", "--Ts=", "--set"]))
    argv.append(junk)
    expect.bad(option(junk.split("=")[0]) + [re.escape(junk)])
  return argv, expect, log, target


@_settings(50)
@given(st.data())
def test_run_options(capfd, workdir, short_scenario, tmp_path_factory, data):
  """``twsbr run`` with any mix of --controller, --plant, --Ts, --timestep,
  --integrator, --motor, --u-limit, --json, --log, --force. A refused run
  leaves no log file; an existing file is never replaced without --force."""
  argv, expect, log, target = data.draw(run_options(short_scenario, tmp_path_factory))
  res = invoke(capfd, workdir, argv)
  check(res, expect)
  if log is not None and log.parent.exists():
    leftovers = [p.name for p in log.parent.iterdir() if p.name != log.name]
    assert not leftovers, f"files left beside the log: {leftovers}\n{res.explain()}"
    if target == "exists":
      assert log.read_bytes() == b"keep me", res.explain()
    elif target == "folder":
      assert log.is_dir(), res.explain()
    elif res.code == 2 and target in ("new", "no_dir"):
      assert not log.exists(), f"a refused run left a log\n{res.explain()}"
    elif res.code == 0:
      assert log.is_file() and log.read_bytes()[:5] == b"\x89MCAP", res.explain()


# --- regressions ----------------------------------------------------------------------


def test_regression_denormal_timestep(capfd, workdir):
  """``twsbr run --timestep 5e-324``: Ts / dt overflows to inf and
  sim.compute_n_steps's round() raises OverflowError."""
  res = invoke(capfd, workdir, ["run", "--scenario", "tilt", "--timestep", "5e-324"])
  check(res, Expect(invalid=[option("--timestep")]))


def test_regression_mpc_long_period_runtime_warning(capfd, workdir):
  """``twsbr run --controller mpc --Ts 5``: the refusal (one line naming Ts) is
  preceded on stderr by two NumPy warnings, "RuntimeWarning: overflow
  encountered in matmul" (controllers/mpc_formulation.py, H and g)."""
  res = invoke(capfd, workdir, ["run", "--scenario", "tilt", "--controller", "mpc", "--Ts", "5"])
  check(res, Expect(invalid=[option("--Ts")]))
