"""``twsbr train ars``: train a linear policy by augmented random search (:mod:`twsbr_mj.rl.ars`).

::

  twsbr train ars [--out DIR] [--iterations N] [--directions N] [--top B]
                  [--step-size A] [--noise NU] [--seed S] [--scenarios A,B]
                  [--factors CAMPAIGN] [--normalise scale|v2|none] [--features error|raw]
                  [--init FILE.npz] [--resume] [--smoke]
                  [--workers N | --scheduler ADDRESS] [--quiet]

Writes ``DIR/policy.npz`` (run it: ``twsbr run --controller policy --policy
DIR/policy.npz``), ``DIR/curve.json`` (settings and one entry per iteration),
``DIR/curve.png`` and ``DIR/checkpoint.npz`` (``--resume`` continues from it).
``--workers 0`` runs the rollouts in this process, without Dask.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twsbr_mj.cli.options import Checked, add_cluster_arguments, check_cluster
from twsbr_mj.core import validators
from twsbr_mj.core.errors import InputError, UsageError
from twsbr_mj.core.outputs import folder_option, output_dir

DEFAULT_OUT = Path("out/ars")
# the smoke budget (CI): a few iterations of a few directions on the short tilt scenario
SMOKE = {"iterations": 3, "directions": 2, "top": 1, "scenarios": ("tilt",), "eval_every": 3}


def _positive_int(name: str, value) -> int:
  return validators.positive_int(name, value, error=UsageError)


def _seed(name: str, value) -> int:
  return validators.positive_int(name, value, minimum=0, error=UsageError)


def _positive(name: str, value) -> float:
  return validators.positive(name, value, error=UsageError)


def _normalise(name: str, value) -> str:
  from twsbr_mj.rl.settings import NORMALISE

  return validators.choice(name, value, NORMALISE, error=UsageError)


def _features(name: str, value) -> str:
  from twsbr_mj.rl.settings import FEATURES

  return validators.choice(name, value, FEATURES, error=UsageError)


def add_arguments(p: argparse.ArgumentParser) -> None:
  """``twsbr train ars`` and its options."""
  sub = p.add_subparsers(dest="algorithm", metavar="ALGORITHM", parser_class=type(p))
  sub.required = True
  a = sub.add_parser(
    "ars",
    help="augmented random search: a linear policy for twsbr/Balance-v0",
    description="augmented random search (Mania, Guy, Recht 2018, V2-t): a linear policy with "
    "observation normalisation, rollouts on Dask",
  )
  a.add_argument(
    "--out",
    default=str(DEFAULT_OUT),
    action=Checked,
    check=folder_option,
    help=f"output folder (default {DEFAULT_OUT})",
  )
  from twsbr_mj.rl.settings import ARSSettings

  D = ARSSettings().as_dict()
  a.add_argument("--iterations", type=int, default=None, action=Checked, check=_positive_int,
                 help=f"updates of the policy (default {D['iterations']})")  # fmt: skip
  a.add_argument("--directions", type=int, default=None, action=Checked, check=_positive_int,
                 help=f"random directions per iteration, N (default {D['directions']})")  # fmt: skip
  a.add_argument("--top", type=int, default=None, action=Checked, check=_positive_int,
                 help=f"best directions kept, b <= N (default {D['top']})")  # fmt: skip
  a.add_argument("--step-size", type=float, default=None, action=Checked, check=_positive,
                 help=f"alpha (default {D['step_size']:g})")  # fmt: skip
  a.add_argument("--noise", type=float, default=None, action=Checked, check=_positive,
                 help=f"nu, the exploration noise (default {D['noise']:g})")  # fmt: skip
  a.add_argument("--seed", type=int, default=0, action=Checked, check=_seed, help="master seed (default 0)")
  a.add_argument(
    "--scenarios",
    default=None,
    metavar="A,B",
    help=f"training scenarios, names or TOML paths; a return sums them (default {','.join(D['scenarios'])})",
  )
  a.add_argument(
    "--factors",
    default=None,
    metavar="CAMPAIGN",
    help="domain randomisation: the [factors] of a campaign spec (a built-in name or a TOML path); "
    "default: the initial pitch uniform in +-0.1 rad",
  )
  a.add_argument(
    "--normalise",
    default=None,
    action=Checked,
    check=_normalise,
    help="scale: running std, the policy rescaled at each update (default); v2: ARS V2's running "
    "mean and std; none: ARS V1",
  )
  a.add_argument(
    "--features",
    default=None,
    action=Checked,
    check=_features,
    help="error: search the policy on the tracking error and the reference (default); raw: on the "
    "observation itself (the policy saved is linear on the observation either way)",
  )
  a.add_argument("--init", default=None, metavar="FILE.npz", help="start from this linear policy")
  a.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.npz")
  a.add_argument("--smoke", action="store_true", help="a tiny budget (CI)")
  a.add_argument("--quiet", action="store_true", help="no progress bar")
  add_cluster_arguments(a, what="train", in_process=True)


def _settings(args):
  from twsbr_mj.rl import settings as ars

  values = ars.ARSSettings().as_dict()
  if args.smoke:
    values.update(SMOKE)
  for name in ("iterations", "directions", "top", "step_size", "noise", "normalise", "features"):
    v = getattr(args, name)
    if v is not None:
      values[name] = v
  if args.scenarios is not None:
    names = tuple(s.strip() for s in args.scenarios.split(",") if s.strip())
    if not names:
      raise UsageError(f"--scenarios {args.scenarios!r}: give at least one scenario")
    values["scenarios"] = names
  env = dict(values.pop("env"))
  values["scenarios"] = tuple(values["scenarios"])
  if args.factors is not None:
    env["factors"] = args.factors
  values["seed"] = args.seed
  try:
    s = ars.ARSSettings(**values, env=env)
  except ars.TrainingError as e:
    raise UsageError(f"--{str(e).replace('_', '-')}") from None
  return s


def _check_inputs(s) -> None:
  """Scenarios, factors and the environment, refused in one line before any work."""
  from twsbr_mj.core.errors import InputError
  from twsbr_mj.rl.balance import BalanceEnv
  from twsbr_mj.sim import scenarios

  for name in s.scenarios:
    try:
      scenarios.load(name)
    except InputError as e:
      raise UsageError(f"--scenarios: {e}") from None
  try:
    BalanceEnv(**s.env).close()
  except InputError as e:
    raise UsageError(f"--factors: {e}") from None


def run(args) -> int:
  """``twsbr train ars`` (options: :func:`add_arguments`)."""
  check_cluster(args)
  try:
    import gymnasium  # noqa: F401 - the rollouts are episodes of twsbr/Balance-v0
  except ImportError:
    raise UsageError("twsbr train needs Gymnasium: pip install 'gymnasium>=1.0'") from None
  s = _settings(args)
  from twsbr_mj.controllers.policy import LinearPolicy
  from twsbr_mj.rl import ars

  init = None
  if args.init is not None:
    try:
      init = LinearPolicy.load(args.init)
    except InputError as e:
      raise UsageError(f"--init: {e}") from None
  _check_inputs(s)
  out = output_dir("--out", args.out)
  progress = _Progress(s.iterations, enabled=not args.quiet and sys.stderr.isatty())
  runner = (
    ars.LocalRunner() if args.workers == 0 else ars.DaskRunner(workers=args.workers, scheduler=args.scheduler)
  )
  try:
    result = ars.train(s, out=out, init=init, resume=args.resume, runner=runner, on_iteration=progress)
  finally:
    progress.close()
    runner.close()
  last = next((c["eval_return"] for c in reversed(result.curve) if c["eval_return"] is not None), None)
  where = "this process" if result.workers == 0 else f"{result.workers} workers"
  print(
    f"ARS: {len(result.curve)} iterations, {result.curve[-1]['episodes'] if result.curve else 0} episodes "
    f"in {result.wall_s:.1f} s on {where}; evaluation return {last:.4g}"
    if last is not None
    else f"ARS: {len(result.curve)} iterations in {result.wall_s:.1f} s on {where}"
  )
  for what, path in result.files.items():
    print(f"{what}: {path}")
  return 0


class _Progress:
  """One line on a terminal: iteration, return, ETA."""

  def __init__(self, total: int, *, enabled: bool):
    import time

    self.total, self.enabled, self._t0 = total, enabled, time.monotonic()
    self._drawn = False

  def __call__(self, entry: dict) -> None:
    if not self.enabled:
      return
    import time

    done = entry["iteration"]
    rate = done / max(time.monotonic() - self._t0, 1e-9)
    eta = (self.total - done) / rate if rate > 0 else float("nan")
    ev = entry["eval_return"]
    ev_text = f"  eval {ev:.4g}" if ev is not None else ""
    bar = "#" * int(24 * done / self.total) + "-" * (24 - int(24 * done / self.total))
    sys.stderr.write(
      f"\r[{bar}] {done}/{self.total} iterations  mean return {entry['mean_return']:.4g}{ev_text}  "
      f"ETA {eta:.0f} s\x1b[K"
    )
    sys.stderr.flush()
    self._drawn = True

  def close(self) -> None:
    if self.enabled and self._drawn:
      sys.stderr.write("\n")
      sys.stderr.flush()
