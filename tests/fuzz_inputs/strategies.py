"""What the property tests (hypothesis) of this folder share: the run of
``twsbr`` in-process and the check of its result, the value strategies, TOML
writing, and the settings of every property. The tests fuzz everything a user
types or writes, one file per input:

* ``test_set_options.py``: ``--set NAME=VALUE`` (``twsbr params`` and ``twsbr run``);
* ``test_robot_params.py``: ``RobotParams(**kw)`` with values of any type;
* ``test_params_files.py``: ``--params FILE.toml``;
* ``test_scenario_files.py``: ``twsbr run --scenario FILE.toml``;
* ``test_run_options.py``: the options of ``twsbr run``;
* ``test_command_argv.py``: ``twsbr params`` / ``scenarios`` / unknown commands
  with stray arguments;
* ``test_log_files.py``: the files given to ``twsbr report`` / ``twsbr recover``;
* ``test_report_plots.py``: ``twsbr report`` with its plots of real runs, with
  the file names a shell may give;
* ``test_console_script.py``: bad input through the installed ``twsbr`` script.

``conftest.py`` puts this folder on ``sys.path`` (so ``from strategies import
...`` works under ``--import-mode=importlib``) and holds the shared fixtures
``workdir`` and ``short_scenario``.

The invariant, for every input:

* ``twsbr CMD`` exits 0 (a run then ends with a status: completed, fell,
  diverged, controller_error) or 2 with ONE line on stderr, ``twsbr CMD:
  error: ...``, that names the field (parameter, TOML key or option) that was
  varied; when the input is known to be invalid the exit code must be 2 and
  the line must name one of the invalid things. argparse's own errors (an
  option value that is no float, an unknown option) are accepted in argparse's
  form: a ``usage: twsbr ...`` block (wrapped over several lines) followed by
  exactly one ``twsbr: error: ...`` line. ``report`` and ``recover`` may also
  exit 1 (documented: metrics differ / the input was damaged).
* never a traceback (an exception other than InputError escapes cli.main and
  fails the test with its traceback), never a Python warning (recorded with
  ``warnings.catch_warnings(record=True)`` + ``simplefilter("always")``),
  never MuJoCo's raw output (``WARNING`` text on the file descriptors, which
  ``capfd`` captures, or a ``MUJOCO_LOG.TXT`` in the working directory);
* bounded time and memory: each call runs under a SIGALRM guard
  (:data:`CALL_SECONDS`) and the process's peak RSS must stay under
  :data:`PEAK_RSS`; durations that would need a huge record must be refused
  up front with a message about memory.

Determinism: every property uses ``derandomize=True`` and ``database=None``,
so a run of this folder draws the same examples every time (hypothesis derives
the seed from the test's source): CI results do not depend on luck or on a
local example database, and a failure seen once is seen again. To explore
with fresh random examples (and 10x more of them) set
``TWSBR_FUZZ_EXPLORE=1``.

Cost: the runs that pass validation are kept short (the valid branch of the
scenario generator draws durations of at most 2 s; the option property runs a
0.5 s scenario file), so the folder takes about a minute on two cores.

Defects found by these tests are reproduced by explicit regression tests at
the end of the file of their input (``test_regression_*``), not by
``@example`` on the properties: a failing explicit example stops hypothesis
before it generates anything, which would hide every further defect behind
the first.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import json
import math
import os
import re
import resource
import shlex
import signal
import sys
import time
import warnings
from pathlib import Path

from hypothesis import HealthCheck, Phase, note, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context

from twsbr_mj import cli
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim.record import EpisodeStatus

EXPLORE = os.environ.get("TWSBR_FUZZ_EXPLORE") == "1"

FIELDS = tuple(f.name for f in dataclasses.fields(RobotParams))
FRICTIONS = {f.name for f in dataclasses.fields(RobotParams) if f.metadata["allow_zero"]}
DEFAULTS = RobotParams().as_dict()
RUN_STATUSES = tuple(s.value for s in EpisodeStatus if s is not EpisodeStatus.INTERRUPTED)

CALL_SECONDS = 60  # one cli.main call; a hang is a failure, not a stuck CI job
PEAK_RSS = 3 * 2**30  # bytes; the runs here need a few hundred MB
FLOAT_MAX = sys.float_info.max


def _settings(n: int, *, shrink: bool = True):
  phases = tuple(Phase) if shrink else tuple(p for p in Phase if p is not Phase.shrink)
  return settings(
    max_examples=n * (10 if EXPLORE else 1),
    deadline=None,
    database=None,
    derandomize=not EXPLORE,
    phases=phases,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
  )


# --- running the CLI ------------------------------------------------------------------


class _Hang(BaseException):
  """Raised by the SIGALRM guard (a BaseException: no ``except Exception`` swallows it)."""


@contextlib.contextmanager
def _time_limit(seconds: float):
  def on_alarm(signum, frame):
    raise _Hang(f"still running after {seconds} s")

  previous = signal.signal(signal.SIGALRM, on_alarm)
  signal.setitimer(signal.ITIMER_REAL, seconds)
  try:
    yield
  finally:
    signal.setitimer(signal.ITIMER_REAL, 0)
    signal.signal(signal.SIGALRM, previous)


def _peak_rss() -> int:
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux


@dataclasses.dataclass
class Result:
  argv: list[str]
  code: int | None
  out: str
  err: str
  caught: list[str]  # the Python warnings emitted during the call
  seconds: float
  files: dict[str, bytes]  # input files, shown with a failure
  mujoco_log: str | None = None  # what MuJoCo wrote to MUJOCO_LOG.TXT in the working directory

  def reproducer(self) -> str:
    lines = [f"$ twsbr {shlex.join(self.argv)}"]
    for path, data in self.files.items():
      lines.append(
        f"--- {path} ---\n{data[:3000]!r}"
        if b"\x00" in data or not _utf8(data)
        else f"--- {path} ---\n{data[:3000].decode()}"
      )
    return "\n".join(lines)

  def explain(self) -> str:
    return (
      f"{self.reproducer()}\nexit code: {self.code!r} ({self.seconds:.2f} s)\n"
      f"stdout: {self.out[-1500:]!r}\nstderr: {self.err[-3000:]!r}\n"
      f"warnings: {self.caught!r}\nMUJOCO_LOG.TXT: {self.mujoco_log!r}"
    )


def _utf8(data: bytes) -> bool:
  try:
    data.decode()
    return True
  except UnicodeDecodeError:
    return False


def invoke(capfd, workdir: Path, argv: list[str], files: dict | None = None) -> Result:
  """``twsbr ARGV`` in-process: its exit code, the text written to fd 1 and 2
  (Python's and C's), the Python warnings it emitted and its wall time."""
  capfd.readouterr()
  t0 = time.perf_counter()
  with warnings.catch_warnings(record=True) as caught, contextlib.chdir(workdir):
    warnings.simplefilter("always")
    try:
      with _time_limit(CALL_SECONDS):
        code = cli.main(list(argv))
    except SystemExit as e:
      code = e.code
  seconds = time.perf_counter() - t0
  out, err = capfd.readouterr()
  mujoco_log = None
  if (workdir / "MUJOCO_LOG.TXT").exists():  # read and removed: the next call starts clean
    mujoco_log = (workdir / "MUJOCO_LOG.TXT").read_text(errors="replace")
    (workdir / "MUJOCO_LOG.TXT").unlink()
  res = Result(
    list(argv),
    code,
    out,
    err,
    [f"{w.category.__name__}: {w.message} ({w.filename}:{w.lineno})" for w in caught],
    seconds,
    {str(k): v for k, v in (files or {}).items()},
    mujoco_log,
  )
  if currently_in_test_context():
    note(res.reproducer())
  return res


# --- what a message must name ---------------------------------------------------------


def token(name: str) -> str:
  """A regex for ``name`` as a word of a message (a scenario key, an option)."""
  return rf"(?<![\w]){re.escape(name)}(?![\w])"


def key(name: str) -> list[str]:
  """A TOML key or scenario field: as a word, or quoted as the messages quote it."""
  pats = [re.escape(repr(name))]
  if name.strip():
    pats.append(token(name))
  return pats


def field(name: str) -> list[str]:
  """A RobotParams field: quoted (``'M'``), after ``--set`` or as a TOML table
  (``[robot.M]``). Not as a bare word: ``m`` is also the unit of length."""
  return [re.escape(repr(name)), rf"--set {re.escape(name)}(?![\w])", rf"\[(robot\.)?{re.escape(name)}\]"]


def option(name: str) -> list[str]:
  """A command-line option, with or without its dashes (``--u-limit``, ``u_limit``)."""
  bare = name.lstrip("-")
  return [token(name), token(bare), token(bare.replace("-", "_"))]


def path_name(path) -> list[str]:
  return [re.escape(Path(path).name), re.escape(repr(str(path))[1:-1])]


@dataclasses.dataclass
class Expect:
  """What one input should give.

  invalid: needle lists of the things known to be invalid: the exit code
    must be 2 and the message must match one of them.
  varied: needle lists of everything the input varies: an exit code 2 must
    name one of them (used when nothing is known to be invalid).
  memory: the refusal must be about memory (a huge duration alone).
  codes: the accepted exit codes.
  strict: an input with invalid parts must be refused for one of them. True
    where the code checks everything known invalid before anything that is
    only possibly invalid (parameters, scenario files); False for ``run``'s
    options, where e.g. a robot is built (and a huge --timestep refused)
    before the scenario is looked up: the message may then name any varied
    option.
  """

  invalid: list[list[str]] = dataclasses.field(default_factory=list)
  varied: list[list[str]] = dataclasses.field(default_factory=list)
  memory: bool = False
  codes: tuple[int, ...] = (0, 2)
  strict: bool = True

  def bad(self, needles: list[str]) -> None:
    self.invalid.append(needles)
    self.varied.append(needles)

  def vary(self, needles: list[str]) -> None:
    self.varied.append(needles)


def _error_line(err: str) -> str | None:
  """The one error line of ``err``, or None if ``err`` has another form.

  Accepted: one line ``twsbr ...``; or argparse's usage block (``usage:
  twsbr ...`` and its indented continuation lines) then one ``twsbr: error:``
  line."""
  lines = err.strip("\n").splitlines()
  if len(lines) == 1 and lines[0].startswith("twsbr"):
    return lines[0]
  if (
    len(lines) >= 2
    and lines[0].startswith("usage: twsbr")
    and all(l.startswith(" ") for l in lines[1:-1])
    and lines[-1].startswith("twsbr: error: ")
  ):
    return lines[-1]
  return None


def _names_one(message: str, groups: list[list[str]]) -> bool:
  return any(re.search(p, message) for g in groups for p in g)


def check(res: Result, expect: Expect, *, command: str = "run") -> None:
  """The invariant (module docstring) for one call."""
  why = res.explain()
  assert not res.caught, f"Python warnings were emitted\n{why}"
  assert "Traceback" not in res.err and "Traceback" not in res.out, why
  assert res.code in expect.codes, f"exit code {res.code!r} not in {expect.codes}\n{why}"
  assert res.seconds < CALL_SECONDS, why
  assert _peak_rss() < PEAK_RSS, f"peak RSS {_peak_rss() / 2**30:.2f} GiB\n{why}"
  assert "WARNING" not in res.out and "WARNING" not in res.err, f"MuJoCo's raw output\n{why}"
  assert res.mujoco_log is None, f"MuJoCo wrote MUJOCO_LOG.TXT\n{why}"
  if expect.invalid:
    assert res.code == 2, f"an invalid input was accepted\n{why}"
  if res.code == 0:
    assert res.err.strip() == "", f"exit 0 but stderr is not empty\n{why}"
    if command == "run":
      first = res.out.splitlines()[0] if res.out.strip() else ""
      if not first.startswith("{"):
        assert re.search(rf": ({'|'.join(RUN_STATUSES)})( - |$)", first), (
          f"the run ended without a status\n{why}"
        )
      else:
        assert json.loads(res.out)["status"] in RUN_STATUSES, why
  elif res.code == 2:
    line = _error_line(res.err)
    assert line is not None, f"stderr is not one error line\n{why}"
    if expect.invalid and expect.strict:
      assert _names_one(line, expect.invalid), f"the message names none of the invalid inputs\n{why}"
    elif expect.varied:
      assert _names_one(line, expect.varied), f"the message names nothing that was varied\n{why}"
    if expect.memory and len(expect.invalid) == 1:
      assert "memory" in line, f"a huge duration must be refused for its memory\n{why}"
  elif res.code == 1:  # report: metrics differ (one line); recover: damage (stdout)
    assert res.err.strip() == "" or _error_line(res.err) is not None, why


# --- value strategies -----------------------------------------------------------------


def _signed(mag: st.SearchStrategy) -> st.SearchStrategy:
  return st.tuples(st.sampled_from([1.0, -1.0]), mag).map(lambda t: t[0] * t[1])


LOG_UNIFORM = st.floats(-300, 300).map(lambda e: 10.0**e)  # (0, inf): 1e-300 .. 1e300
HUGE_INTS = st.sampled_from([10**400, -(10**400), 2**1024, 10**309])  # beyond any float
NUMBERS = st.one_of(
  LOG_UNIFORM,
  LOG_UNIFORM,
  _signed(LOG_UNIFORM),
  st.sampled_from([0.0, -0.0, 0, math.nan, math.inf, -math.inf, 5e-324, FLOAT_MAX]),
  st.integers(-5, 5),
  st.integers(-(2**70), 2**70),
  HUGE_INTS,
  st.floats(0.01, 10.0),
)
TEXT = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=8)
# argv can hold any string but NUL; a non-UTF-8 byte arrives as a lone surrogate
ARG_TEXT = st.text(
  st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",))
  | st.characters(min_codepoint=0xDC80, max_codepoint=0xDCFF),
  max_size=8,
)


def number_text(x) -> st.SearchStrategy:
  """How a number may be typed."""
  if isinstance(x, float):
    return st.sampled_from([repr(x), f"{x:g}", f"{x:.17g}", f" {x!r} "])
  return st.just(str(x))


CLI_NUMBER_TEXT = st.one_of(
  NUMBERS.flatmap(number_text),
  st.sampled_from(
    [
      "nan",
      "NaN",
      "-nan",
      "inf",
      "-Infinity",
      "1e400",
      "-1e400",
      "True",
      "false",
      "",
      " ",
      "abc",
      "0x10",
      "1_000",
      "1__0",
      "1e",
      "٣",
      "½",
      "0.1.2",
      "1e-400",
      "+0",
      "-0",
    ]
  ),
  ARG_TEXT,
)


def _float_or_none(text: str):
  try:
    return float(text)
  except ValueError:
    return None


def _param_invalid(name: str, value) -> bool:
  """Known to be refused as a RobotParams field value (positive values may pass)."""
  if isinstance(value, bool) or not isinstance(value, (int, float)):
    return True
  if isinstance(value, int) and abs(value) > FLOAT_MAX:
    return True
  if not math.isfinite(value) or value < 0:
    return True
  return value == 0 and name not in FRICTIONS


# --- TOML writing ---------------------------------------------------------------------


def toml_str(s: str) -> str:
  """A TOML basic string: UTF-8 as is, quote, backslash and control characters escaped
  (JSON's ``\\ud800\\udc00`` pairs for astral characters are no TOML)."""
  out = []
  for c in s:
    if c in '"\\':
      out.append("\\" + c)
    elif ord(c) < 0x20 or ord(c) == 0x7F:
      out.append(f"\\u{ord(c):04x}")
    else:
      out.append(c)
  return '"' + "".join(out) + '"'


def toml_key(k: str) -> str:
  return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else toml_str(k)


def toml_value(v) -> str:
  if isinstance(v, bool):
    return "true" if v else "false"
  if isinstance(v, int):
    return str(v)
  if isinstance(v, float):
    if math.isnan(v):
      return "nan"
    if math.isinf(v):
      return "inf" if v > 0 else "-inf"
    return repr(v)
  if isinstance(v, str):
    return toml_str(v)
  if isinstance(v, (datetime.date, datetime.datetime)):
    return v.isoformat()
  if isinstance(v, (list, tuple)):
    return "[" + ", ".join(toml_value(x) for x in v) + "]"
  if isinstance(v, dict):
    return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
  raise TypeError(v)


def toml_doc(doc: dict, sections: bool) -> str:
  """``doc`` as TOML: all inline (``reference = [{...}]``), or with ``[table]``
  and ``[[array]]`` sections where the value allows; the same data either way."""
  if not sections:
    return "".join(f"{toml_key(k)} = {toml_value(v)}\n" for k, v in doc.items())
  head, tail = [], []
  for k, v in doc.items():
    if isinstance(v, dict) and v:
      tail.append(
        f"\n[{toml_key(k)}]\n" + "".join(f"{toml_key(a)} = {toml_value(b)}\n" for a, b in v.items())
      )
    elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
      for x in v:
        tail.append(
          f"\n[[{toml_key(k)}]]\n" + "".join(f"{toml_key(a)} = {toml_value(b)}\n" for a, b in x.items())
        )
    else:
      head.append(f"{toml_key(k)} = {toml_value(v)}\n")
  return "".join(head) + "".join(tail)


def _unknown_key(known) -> st.SearchStrategy:
  return st.one_of(
    st.sampled_from(
      ["foo", "durations", "Duration", "psi0", "mass", "L", "J_w", "alpha", "robot_", "kind ", "t"]
    ),
    st.from_regex(r"[a-z][a-z0-9_]{2,7}", fullmatch=True),
    TEXT,
  ).filter(lambda k: k not in known)


# --- a refusal in one line ----------------------------------------------------------


def _one_line_naming(capfd, workdir, argv, files, *needles):
  res = invoke(capfd, workdir, argv, files)
  check(res, Expect(invalid=[[re.escape(n) for n in needles]]))
  for n in needles:
    assert n in res.err, res.explain()
