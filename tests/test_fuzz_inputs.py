"""Property-based fuzzing (hypothesis) of everything a user types or writes:
robot parameters (``--set``, ``--params FILE.toml``, ``RobotParams(**kw)``),
scenario files, the options of ``twsbr run`` and the files given to
``twsbr report`` / ``twsbr recover``.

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
so a run of this file draws the same examples every time (hypothesis derives
the seed from the test's source): CI results do not depend on luck or on a
local example database, and a failure seen once is seen again. To explore
with fresh random examples (and 10x more of them) set
``TWSBR_FUZZ_EXPLORE=1``.

Cost: the runs that pass validation are kept short (the valid branch of the
scenario generator draws durations of at most 2 s; the option property runs a
0.5 s scenario file), so the file takes about a minute on two cores.

Defects found by this file are reproduced by explicit regression tests at
the end (``test_regression_*``), not by ``@example`` on the properties: a
failing explicit example stops hypothesis before it generates anything, which
would hide every further defect behind the first.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import decimal
import fractions
import json
import math
import os
import re
import resource
import shlex
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, note, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context

from twsbr_mj import cli
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim.record import EpisodeStatus

EXPLORE = os.environ.get("TWSBR_FUZZ_EXPLORE") == "1"

FIELDS = tuple(f.name for f in dataclasses.fields(RobotParams))
FRICTIONS = {f.name for f in dataclasses.fields(RobotParams) if f.metadata["allow_zero"]}
DEFAULTS = RobotParams().as_dict()
STATE = ("theta", "psi", "dtheta", "dpsi", "phi", "dphi")
SIGNALS = ("theta", "position", "phi")
SHAPES = ("step", "pulse", "constant")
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


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  """The working directory of every in-process call (MuJoCo would write its
  MUJOCO_LOG.TXT here)."""
  return tmp_path_factory.mktemp("cwd")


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
TOML_OTHER = st.one_of(
  st.booleans(),
  TEXT,
  st.dates(),
  st.lists(st.floats(-10, 10) | st.integers(-3, 3), max_size=3),
  st.dictionaries(st.sampled_from(["a", "M", "x"]), st.integers(0, 3), min_size=1, max_size=2),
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


# --- 1. --set NAME=VALUE --------------------------------------------------------------


@st.composite
def set_options(draw):
  """``--set`` items and what they should give."""
  expect = Expect()
  items, final = [], {}
  for _ in range(draw(st.integers(1, 4))):
    form = draw(st.sampled_from(["field"] * 8 + ["padded", "unknown", "no_equals"]))
    if form == "no_equals":
      item = draw(st.sampled_from(FIELDS + ("", "M:0.5", "M 0.5")))
      items.append(item)
      expect.bad(option("--set") + [re.escape(repr(item))])
      continue
    name = draw(st.sampled_from(FIELDS))
    if form == "padded":
      name = draw(st.sampled_from([f" {name}", f"{name} ", f"\t{name}"]))
    elif form == "unknown":
      name = draw(_unknown_key(set(FIELDS)).filter(lambda k: "=" not in k and k.strip() not in FIELDS))
    text = draw(CLI_NUMBER_TEXT)
    items.append(f"{name}={text}")
    clean = name.strip()
    value = _float_or_none(text)
    if value is None or clean not in FIELDS:
      expect.bad(field(clean))
    else:
      final[clean] = value
      expect.vary(field(clean))
  for name, value in final.items():
    if _param_invalid(name, value):
      expect.bad(field(name))
  return [a for item in items for a in ("--set", item)], expect


@_settings(40)
@given(set_options())
def test_set_options(capfd, workdir, case):
  """``twsbr params --set ...`` and ``twsbr run --scenario tilt --set ...``."""
  argv, expect = case
  light = invoke(capfd, workdir, ["params", *argv])
  check(light, expect, command="params")
  res = invoke(capfd, workdir, ["run", "--scenario", "tilt", *argv])
  check(res, expect)
  if light.code == 2:
    assert res.code == 2, f"params refused what run accepted\n{light.explain()}\n{res.explain()}"


# --- 1b. RobotParams(**kw) with values of any type ------------------------------------

ODD_VALUES = st.one_of(
  st.none(),
  TEXT,
  st.binary(max_size=4),
  st.booleans(),
  NUMBERS,
  HUGE_INTS,
  st.complex_numbers(max_magnitude=10),
  st.lists(st.floats(0.1, 1), max_size=2),
  st.dictionaries(TEXT, st.integers(), max_size=1),
  st.sampled_from(
    [
      decimal.Decimal("0.5"),
      decimal.Decimal("NaN"),
      decimal.Decimal("sNaN"),
      decimal.Decimal("1e400"),
      fractions.Fraction(1, 3),
      datetime.date(2020, 1, 1),
      np.float16(0.5),
      np.float16(1e-8),
      np.float32(0.5),
      np.float32("nan"),
      np.float64(0.5),
      np.longdouble("1e4000"),
      np.longdouble(0.5),
      np.int8(-1),
      np.int64(3),
      np.uint64(2**64 - 1),
      np.uint8(0),
      np.bool_(True),
      np.complex64(1),
      np.str_("1"),
      np.array(0.5),
      np.array([0.5]),
      np.array(np.nan),
      np.datetime64("2020-01-01"),
      np.timedelta64(1, "s"),
      float("-0.0"),
    ]
  ),
)


@_settings(300)
@given(st.dictionaries(st.sampled_from(FIELDS), ODD_VALUES, min_size=1, max_size=4))
def test_robot_params_of_any_type(kw):
  """RobotParams(**kw): an InputError naming one of the fields in one line, or a
  parameter set of finite Python floats; no other exception, no warning."""
  note(f"RobotParams(**{kw!r})")
  with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    try:
      p = RobotParams(**kw)
    except InputError as e:
      message = str(e)
      assert "\n" not in message, message
      assert _names_one(message, [field(k) for k in kw]), message
    else:
      for name in FIELDS:
        value = getattr(p, name)
        assert type(value) is float and math.isfinite(value), (name, value)
      for name, value in kw.items():
        if type(value).__module__ != "numpy":  # NumPy real scalars count as numbers
          assert not _param_invalid(name, value), f"{name} = {value!r} was accepted"
        assert getattr(p, name) == float(value), (name, value)
  assert not caught, [str(w.message) for w in caught]


# --- 2. --params FILE.toml ------------------------------------------------------------


@st.composite
def param_entries(draw, expect: Expect, *, allow_robot_key: bool):
  """Keys and values of the top level or of the [robot] table of a parameter file."""
  entries = {}
  known = set(FIELDS) | ({"robot"} if not allow_robot_key else set())
  for _ in range(draw(st.integers(0, 4))):
    if draw(st.integers(0, 5)) == 0:
      name = draw(_unknown_key(known | set(entries)))
    else:
      name = draw(st.sampled_from(FIELDS))
    if name in entries:
      continue
    value = draw(st.one_of(NUMBERS, NUMBERS, TOML_OTHER))
    entries[name] = value
    if isinstance(value, dict) or name not in FIELDS or _param_invalid(name, value):
      expect.bad(field(name))
    else:
      expect.vary(field(name))
  return entries


@st.composite
def param_files(draw, tmp_path_factory):
  expect = Expect()
  layout = draw(
    st.sampled_from(
      ["top", "top", "robot", "robot", "mixed", "robot_scalar", "empty", "garbage", "missing", "folder"]
    )
  )
  if layout == "top":
    doc = draw(param_entries(expect, allow_robot_key=False))
  elif layout == "robot":
    doc = {"robot": draw(param_entries(expect, allow_robot_key=True))}
  elif layout == "mixed":  # keys beside [robot]: refused, naming the key outside
    outside = Expect()
    doc = draw(param_entries(outside, allow_robot_key=False))
    if not doc:
      doc = {draw(st.sampled_from(FIELDS)): 1.0}
    inner = draw(param_entries(Expect(), allow_robot_key=True))
    doc["robot"] = inner
    for k in doc:
      if k != "robot":
        expect.bad(field(k))
  elif layout == "robot_scalar":
    doc = {"robot": draw(st.one_of(NUMBERS, st.booleans(), TEXT, st.lists(st.integers(0, 2), max_size=2)))}
    expect.bad(field("robot"))
  else:
    doc = {}
  sections = draw(st.booleans())
  text = toml_doc(doc, sections)
  if layout == "robot" and not doc["robot"]:
    text = "[robot]\n"  # an empty table, written as one
  data = text.encode()
  folder = tmp_path_factory.mktemp("params")
  path = folder / draw(st.sampled_from(["p.toml", "robot params.toml", "p"]))
  if layout == "garbage":
    data = draw(
      st.sampled_from(
        [
          b"M = \n",
          b"[robot\nM = 1\n",
          b"\xff\xfe\x00M",
          b"M = 1\nM = 2\n",
          b"= 1\n",
          b"M = 0.6 0.7\n",
          b"[robot]\nM = 1\n[robot]\n",
        ]
      )
    )
    expect.bad(path_name(path))
  if layout == "missing":
    expect.bad(path_name(path))
  elif layout == "folder":
    path.mkdir()
    expect.bad(path_name(path))
  else:
    path.write_bytes(data)
  return path, expect


@_settings(40)
@given(st.data())
def test_params_files(capfd, workdir, tmp_path_factory, data):
  """``twsbr params --params FILE`` and ``twsbr run --params FILE --scenario tilt``."""
  path, expect = data.draw(param_files(tmp_path_factory))
  files = {path: path.read_bytes()} if path.is_file() else {}
  light = invoke(capfd, workdir, ["params", "--params", str(path)], files)
  check(light, expect, command="params")
  res = invoke(capfd, workdir, ["run", "--params", str(path), "--scenario", "tilt"], files)
  check(res, expect)
  if light.code == 2:
    assert res.code == 2, f"params refused what run accepted\n{light.explain()}\n{res.explain()}"


# --- 3. scenario files ----------------------------------------------------------------

SCENARIO_KEYS = ("name", "description", "duration", "initial", "reference", "disturbance")
MODERATE = st.floats(-2.0, 2.0)
EXTREME = st.sampled_from([1e300, -1e300, 1e-300, FLOAT_MAX, 5e-324, 1e6])
BAD_NUMBER = st.one_of(
  st.sampled_from([math.nan, math.inf, -math.inf]),
  st.booleans(),
  TEXT,
  st.lists(st.integers(0, 2), max_size=2),
  st.dates(),
  st.just({"x": 1}),
  HUGE_INTS,
)


@st.composite
def durations(draw, expect: Expect, name: str = "duration"):
  """A duration and what it means: short and valid, tiny or huge (refused), or bad."""
  kind = draw(st.sampled_from(["ok"] * 6 + ["tiny", "huge", "nonpositive", "bad"]))
  if kind == "ok":
    expect.vary(key(name))
    return draw(st.one_of(st.floats(0.0005, 2.0), st.sampled_from([1, 2, 0.0005])))
  expect.bad(key(name))
  if kind == "tiny":  # below one physics step of the default 0.5 ms
    return draw(st.sampled_from([1e-300, 5e-324, 1e-9, 1e-4, 0.00049]))
  if kind == "huge":  # a record of more than 4 GiB: refused before any allocation
    expect.memory = True
    return draw(
      st.one_of(st.floats(7, 308).map(lambda e: 10.0**e), st.sampled_from([FLOAT_MAX, 10**20, 10**400, 1e9]))
    )
  if kind == "nonpositive":
    return draw(st.sampled_from([0, 0.0, -0.0, -1, -1e300, -5e-324]))
  return draw(BAD_NUMBER)


@st.composite
def initial_tables(draw, expect: Expect):
  kind = draw(st.sampled_from(["table"] * 5 + ["not_table"]))
  if kind == "not_table":
    expect.bad(key("initial"))
    return draw(st.one_of(NUMBERS, TEXT, st.lists(st.floats(-1, 1), max_size=3)))
  out = {}
  for name in draw(st.lists(st.sampled_from(STATE), unique=True, max_size=6)):
    variant = draw(st.sampled_from(["ok"] * 5 + ["extreme", "bad"]))
    if variant == "ok":
      out[name] = draw(st.floats(-0.9, 0.9) if name == "psi" else MODERATE)
      expect.vary(key(name))
    elif variant == "extreme" and name == "psi":  # beyond the fall limit: refused
      out[name] = draw(st.sampled_from([1.0, -1.0, 1.5, 1e300, -FLOAT_MAX]))
      expect.bad(key(name))
    elif variant == "extreme":  # finite, allowed: the run says what happens
      out[name] = draw(EXTREME)
      expect.vary(key(name))
    else:
      out[name] = draw(BAD_NUMBER)
      expect.bad(key(name))
  if draw(st.integers(0, 6)) == 0:
    k = draw(_unknown_key(set(STATE)))
    out[k] = 0.0
    expect.bad(key(k))
  return out


@st.composite
def references(draw, expect: Expect):
  r = {}
  signal_ = draw(st.sampled_from(SIGNALS))
  shape = draw(st.sampled_from(SHAPES))
  r["signal"], r["shape"] = signal_, shape
  r["amplitude"] = draw(st.one_of(MODERATE, MODERATE, MODERATE, EXTREME))
  if draw(st.booleans()):
    r["start"] = draw(st.floats(0, 3))
  if shape == "pulse" or draw(st.booleans()):
    r["width"] = draw(st.floats(0.01, 3))
  for k in r:
    expect.vary(key(k))
  fault = draw(
    st.sampled_from([None] * 4 + ["signal", "shape", "missing", "amplitude", "start", "width", "unknown"])
  )
  if fault in ("signal", "shape"):
    r[fault] = draw(
      st.one_of(TEXT, st.integers(0, 3), st.sampled_from(["Theta", "STEP", "pos"])).filter(
        lambda v: v not in SIGNALS + SHAPES
      )
    )
    expect.bad(key(fault))
  elif fault == "missing":
    gone = draw(st.sampled_from(["signal", "shape", "amplitude"]))
    del r[gone]
    expect.bad(key(gone))
  elif fault == "amplitude":
    r["amplitude"] = draw(BAD_NUMBER)
    expect.bad(key("amplitude"))
  elif fault == "start":
    r["start"] = draw(st.one_of(BAD_NUMBER, st.sampled_from([-1.0, -5e-324, -1e300])))
    expect.bad(key("start"))
  elif fault == "width":
    if shape == "pulse":
      r["width"] = draw(st.sampled_from([0, 0.0, -1.0, math.nan, "1"]))
    else:
      r["width"] = draw(st.sampled_from([-1.0, -5e-324, math.nan, "1", True]))
    expect.bad(key("width"))
  elif fault == "unknown":
    k = draw(_unknown_key(set(r) | {"signal", "shape", "amplitude", "start", "width"}))
    r[k] = 1
    expect.bad(key(k))
  return r


@st.composite
def disturbances(draw, expect: Expect):
  d = {}
  kind = draw(st.sampled_from(["push", "voltage", None]))
  if kind is not None:
    d["kind"] = kind
  vec = "offset" if kind == "voltage" else "force"
  d[vec] = draw(st.lists(st.one_of(MODERATE, MODERATE, MODERATE, EXTREME), min_size=2, max_size=2))
  if draw(st.booleans()):
    d["start"] = draw(st.floats(0, 3))
  d["duration"] = draw(st.one_of(st.floats(1e-6, 3), st.sampled_from([1e-12, 1e9, 5e-324])))
  for k in d:
    expect.vary(key(k))
  fault = draw(
    st.sampled_from(
      [None] * 4 + ["kind", "vector", "missing_vector", "start", "duration", "missing_duration", "unknown"]
    )
  )
  if fault == "kind":
    d["kind"] = draw(
      st.one_of(TEXT, st.integers(0, 2), st.just("Push")).filter(lambda v: v not in ("push", "voltage"))
    )
    expect.bad(key("kind"))
  elif fault == "vector":
    d[vec] = draw(
      st.one_of(
        st.lists(st.floats(-1, 1), max_size=4).filter(lambda v: len(v) != 2),
        st.tuples(BAD_NUMBER, st.floats(-1, 1)).map(list),
        NUMBERS,
        TEXT,
        st.just({"x": 1.0, "y": 0.0}),
      )
    )
    expect.bad(key(vec))
  elif fault == "missing_vector":
    del d[vec]
    expect.bad(key(vec))
  elif fault == "start":
    d["start"] = draw(st.one_of(BAD_NUMBER, st.sampled_from([-1.0, -1e300])))
    expect.bad(key("start"))
  elif fault == "duration":
    d["duration"] = draw(st.one_of(BAD_NUMBER, st.sampled_from([0, 0.0, -1.0, -5e-324])))
    expect.bad(key("duration"))
  elif fault == "missing_duration":
    del d["duration"]
    expect.bad(key("duration"))
  elif fault == "unknown":
    k = draw(_unknown_key(set(d) | {"kind", "force", "offset", "start", "duration"}))
    d[k] = 1.0
    expect.bad(key(k))
  return d


@st.composite
def array_of(draw, expect: Expect, name: str, item):
  kind = draw(st.sampled_from(["tables"] * 6 + ["not_array", "not_tables"]))
  if kind == "not_array":
    expect.bad(key(name))
    return draw(st.one_of(NUMBERS, TEXT, st.just({"signal": "theta"})))
  if kind == "not_tables":
    expect.bad(key(name))
    return draw(st.lists(st.one_of(st.integers(0, 3), TEXT), min_size=1, max_size=2))
  return [draw(item(expect)) for _ in range(draw(st.integers(0, 3)))]


@st.composite
def scenario_files(draw, tmp_path_factory):
  expect = Expect()
  doc = {}
  if draw(st.booleans()):
    name = draw(
      st.one_of(
        st.from_regex(r"[a-z][a-z0-9_ -]{0,10}", fullmatch=True), TEXT, st.sampled_from(["", 5, True, ["x"]])
      )
    )
    doc["name"] = name
    if not isinstance(name, str) or not name:
      expect.bad(key("name"))
  if draw(st.integers(0, 3)) == 0:
    desc = draw(st.one_of(TEXT, st.integers(0, 3), st.lists(TEXT, max_size=1)))
    doc["description"] = desc
    if not isinstance(desc, str):
      expect.bad(key("description"))
  if draw(st.integers(0, 12)) == 0:
    expect.bad(key("duration"))  # missing
  else:
    doc["duration"] = draw(durations(expect))
  if draw(st.booleans()):
    doc["initial"] = draw(initial_tables(expect))
  if draw(st.booleans()):
    doc["reference"] = draw(array_of(expect, "reference", references))
  if draw(st.booleans()):
    doc["disturbance"] = draw(array_of(expect, "disturbance", disturbances))
  if draw(st.integers(0, 8)) == 0:
    k = draw(_unknown_key(set(SCENARIO_KEYS)))
    doc[k] = draw(st.one_of(NUMBERS, st.just({"a": 1})))
    expect.bad(key(k))
  order = draw(st.permutations(list(doc)))
  doc = {k: doc[k] for k in order}
  data = toml_doc(doc, draw(st.booleans())).encode()
  folder = tmp_path_factory.mktemp("scenario")
  path = folder / draw(st.sampled_from(["s.toml", "my scenario.toml", "s.TOML.toml", "scen"]))
  if draw(st.integers(0, 15)) == 0:
    data += draw(st.sampled_from([b"\n[[[\n", b"\nname = 1\nname = 2\n", b"\n\xff\n"]))
    expect.bad(path_name(path))
  path.write_bytes(data)
  return path, expect


@_settings(60)
@given(st.data())
def test_scenario_files(capfd, workdir, tmp_path_factory, data):
  """``twsbr run --scenario FILE.toml``."""
  path, expect = data.draw(scenario_files(tmp_path_factory))
  res = invoke(capfd, workdir, ["run", "--scenario", str(path)], {path: path.read_bytes()})
  check(res, expect)


# --- 4. the options of twsbr run ------------------------------------------------------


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


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory):
  path = tmp_path_factory.mktemp("short") / "short.toml"
  path.write_text('name = "short"\nduration = 0.5\n[initial]\npsi = 0.1\n')
  return path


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


# --- 4b. the other commands -----------------------------------------------------------


@st.composite
def other_commands(draw):
  expect = Expect()
  command = draw(st.sampled_from(["params", "params", "scenarios", "scenarios", "nope", "Run", "param"]))
  argv = [command]
  if command not in ("params", "scenarios"):
    expect.bad([re.escape(repr(command)), token(command)])
  extras = draw(
    st.lists(
      st.sampled_from(["--json", "--json", "--bogus", "x", "--set", "--params", "-h?", "--version"]),
      max_size=2,
    )
  )
  for e in extras:
    argv.append(e)
    needles = option("-h") if e == "-h?" else option(e) + [re.escape(e)]
    if command == "scenarios" or e not in ("--json", "--set", "--params"):
      expect.bad(needles)
    elif e in ("--set", "--params"):  # the option's value is missing or the next option
      expect.bad(needles)
  return argv, expect


@_settings(30)
@given(other_commands())
def test_other_commands(capfd, workdir, case):
  """``twsbr params`` / ``scenarios`` / unknown commands with stray arguments."""
  argv, expect = case
  res = invoke(capfd, workdir, argv)
  if "--version" in argv and res.code == 0:
    return  # argparse acts on --version wherever it is
  check(res, expect, command=argv[0])


# --- 4c. report / recover of any file -------------------------------------------------


@pytest.fixture(scope="module")
def real_log(tmp_path_factory, short_scenario):
  """One real log of the short scenario, to be mutated (an input, not a result)."""
  path = tmp_path_factory.mktemp("real") / "real.mcap"
  assert cli.main(["run", "--scenario", str(short_scenario), "--log", str(path)]) == 0
  return path.read_bytes()


@st.composite
def log_files(draw, real: bytes):
  kind = draw(st.sampled_from(["random", "magic", "cut", "flip", "flip_cut"]))
  if kind == "random":
    return draw(st.binary(max_size=300))
  if kind == "magic":
    return b"\x89MCAP0\r\n" + draw(st.binary(max_size=300))
  data = bytearray(real)
  if kind in ("flip", "flip_cut"):
    for _ in range(draw(st.integers(1, 8))):
      i = draw(st.integers(0, len(data) - 1))
      data[i] ^= draw(st.integers(1, 255))
  if kind in ("cut", "flip_cut"):
    data = data[: draw(st.integers(0, len(data)))]
  return bytes(data)


@_settings(40)
@given(st.data())
def test_report_and_recover_any_file(capfd, workdir, real_log, tmp_path_factory, data):
  """``twsbr report FILE --no-plots`` and ``twsbr recover FILE -o OUT`` of
  random bytes and of damaged real logs: 0, 1 (documented) or 2 naming the file."""
  blob = data.draw(log_files(real_log))
  folder = tmp_path_factory.mktemp("logfile")
  path = folder / data.draw(st.sampled_from(["x.mcap", "x.mcap.part", "x"]))
  path.write_bytes(blob)
  files = {path: blob}
  extra = ["--json"] if data.draw(st.booleans()) else []
  res = invoke(capfd, workdir, ["report", str(path), "--no-plots", *extra], files)
  check(res, Expect(varied=[path_name(path)], codes=(0, 1, 2)), command="report")
  out = folder / "out.mcap"
  res = invoke(capfd, workdir, ["recover", str(path), "-o", str(out)], files)
  check(res, Expect(varied=[path_name(path), path_name(out)], codes=(0, 1, 2)), command="recover")
  assert path.read_bytes() == blob, f"recover changed its input\n{res.explain()}"
  if res.code == 2:
    assert not out.exists(), f"a refused recover left its output\n{res.explain()}"


# --- 4d. report with plots of real runs -----------------------------------------------

# file names as a shell may hand them over: a byte that is no UTF-8 arrives as
# a lone surrogate (os.fsdecode), and Path writes it back as that byte
NAMES = st.sampled_from(["run", "my run", "caf\u00e9", "\udcffrun", "r\udce9sum\u00e9"])


@st.composite
def logged_runs(draw, tmp_path_factory):
  folder = tmp_path_factory.mktemp("plots")
  doc = {"duration": draw(st.sampled_from([0.1, 0.3, 0.5]))}
  initial = draw(st.sampled_from(["still", "tilt", "fall"]))
  if initial == "tilt":
    doc["initial"] = {"psi": draw(st.floats(-0.3, 0.3))}
  elif initial == "fall":
    doc["initial"] = {"psi": 0.95, "dpsi": 10.0}
  if draw(st.booleans()):
    doc["disturbance"] = [
      {"kind": "push", "force": [draw(st.floats(-3, 3)), 0.0], "start": 0.05, "duration": 0.05}
    ]
  scenario = folder / f"{draw(NAMES)}.toml"
  scenario.write_text(toml_doc(doc, True))
  log = folder / f"{draw(NAMES)}.mcap"
  return scenario, log


@_settings(6, shrink=False)  # ~2 s an example; the draws are small already
@given(st.data())
def test_report_plots_of_real_runs(capfd, workdir, tmp_path_factory, data):
  """``twsbr run --log`` then ``twsbr report LOG`` with its plots, for a few
  short runs (standing still, tilted, falling) with file names a shell may
  give (spaces, accents, a byte that is no UTF-8): exit 0, no warning."""
  scenario, log = data.draw(logged_runs(tmp_path_factory))
  files = {scenario: scenario.read_bytes()}
  res = invoke(capfd, workdir, ["run", "--scenario", str(scenario), "--log", str(log)], files)
  check(res, Expect(codes=(0,)))
  res = invoke(capfd, workdir, ["report", str(log)], files)
  check(res, Expect(codes=(0,)), command="report")


# --- the real console script ----------------------------------------------------------

SCRIPT = Path(sys.executable).with_name("twsbr")


def _subprocess_cases(folder: Path) -> dict[str, tuple[list[str], list[str]]]:
  """name -> (argv, needles the one line must contain)."""
  (folder / "huge_int.toml").write_text("M = 1" + "0" * 400 + "\n")
  (folder / "huge_duration.toml").write_text("duration = 1e308\n")
  (folder / "nan.toml").write_text("[robot]\nM = nan\n")
  (folder / "bad.toml").write_text("duration = \n")
  (folder / "random.mcap").write_bytes(bytes(range(256)) * 3)
  return {
    "set_not_a_number": (["params", "--set", "M=abc"], ["--set M"]),
    "set_nan_run": (["run", "--scenario", "tilt", "--set", "R=nan"], ["'R'"]),
    "params_nan": (["params", "--params", str(folder / "nan.toml")], ["'M'"]),
    "params_huge_int": (["params", "--params", str(folder / "huge_int.toml")], ["'M'"]),
    "scenario_bad_toml": (["run", "--scenario", str(folder / "bad.toml")], ["bad.toml"]),
    "scenario_huge_duration": (["run", "--scenario", str(folder / "huge_duration.toml")], ["duration"]),
    "timestep_denormal": (["run", "--timestep", "5e-324"], ["timestep"]),
    "report_random": (["report", str(folder / "random.mcap")], ["random.mcap"]),
    "mpc_long_period": (["run", "--scenario", "tilt", "--controller", "mpc", "--Ts", "5"], ["Ts"]),
  }


SUBPROCESS_CASES = (
  "set_not_a_number",
  "set_nan_run",
  "params_nan",
  "params_huge_int",
  "scenario_bad_toml",
  "scenario_huge_duration",
  "timestep_denormal",
  "report_random",
  "mpc_long_period",
)


@pytest.fixture(scope="module")
def subprocess_results(tmp_path_factory):
  """Every case of :func:`_subprocess_cases` run at once through the console script."""
  assert SCRIPT.is_file(), f"console script not installed next to {sys.executable}"
  folder = tmp_path_factory.mktemp("script")
  cases = _subprocess_cases(folder)
  procs = {
    name: subprocess.Popen(
      [str(SCRIPT), *argv],
      cwd=folder,
      stdout=subprocess.PIPE,
      stderr=subprocess.PIPE,
      text=True,
      errors="backslashreplace",
    )
    for name, (argv, _) in cases.items()
  }
  results = {}
  for name, p in procs.items():
    try:
      out, err = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
      p.kill()
      out, err = p.communicate()
    results[name] = (cases[name], p.returncode, out, err)
  results["__folder__"] = folder
  return results


@pytest.mark.parametrize("name", SUBPROCESS_CASES)
def test_console_script_bad_input_is_one_line(subprocess_results, name):
  (argv, needles), code, out, err = subprocess_results[name]
  why = f"$ twsbr {shlex.join(argv)}\nexit {code}\nstdout: {out!r}\nstderr: {err!r}"
  assert "Traceback" not in err, why
  assert code == 2, why
  lines = err.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith("twsbr"), why
  for n in needles:
    assert n in lines[0], why
  assert not (subprocess_results["__folder__"] / "MUJOCO_LOG.TXT").exists(), why


# --- regressions: the defects this file found -----------------------------------------


def _one_line_naming(capfd, workdir, argv, files, *needles):
  res = invoke(capfd, workdir, argv, files)
  check(res, Expect(invalid=[[re.escape(n) for n in needles]]))
  for n in needles:
    assert n in res.err, res.explain()


def test_regression_huge_toml_integer_parameter(capfd, workdir, tmp_path):
  """``M = 1000...0`` (401 digits) in a parameter file: OverflowError: int too
  large to convert to float (validators.positive calls math.isfinite on it)."""
  path = tmp_path / "p.toml"
  path.write_text("M = 1" + "0" * 400 + "\n")
  _one_line_naming(capfd, workdir, ["params", "--params", str(path)], {path: path.read_bytes()}, "'M'")


def test_regression_huge_integer_in_robot_params():
  """``RobotParams(M=10**400)`` raises OverflowError instead of ParameterError."""
  with pytest.raises(InputError, match="'M'"):
    RobotParams(M=10**400)


def test_regression_huge_toml_integer_duration(capfd, workdir, tmp_path):
  """``duration = 1000...0`` (401 digits) in a scenario file: OverflowError
  in validators.positive (math.isfinite of a huge int)."""
  path = tmp_path / "s.toml"
  path.write_text("duration = 1" + "0" * 400 + "\n")
  _one_line_naming(capfd, workdir, ["run", "--scenario", str(path)], {path: path.read_bytes()}, "duration")


def test_regression_duration_near_float_max(capfd, workdir, tmp_path):
  """``duration = 1e308``: duration / dt overflows to inf and
  record.physics_rows raises OverflowError: cannot convert float infinity to
  integer, instead of the memory refusal 1e300 gets."""
  path = tmp_path / "s.toml"
  path.write_text("duration = 1e308\n")
  res = invoke(capfd, workdir, ["run", "--scenario", str(path)], {path: path.read_bytes()})
  check(res, Expect(invalid=[key("duration")], memory=True))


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


def _logged(capfd, workdir, folder: Path, scenario_name: str, text: str, log_name: str) -> Path:
  scenario = folder / scenario_name
  scenario.write_text(text)
  log = folder / log_name
  res = invoke(capfd, workdir, ["run", "--scenario", str(scenario), "--log", str(log)])
  check(res, Expect(codes=(0,)))
  return log


def test_regression_report_of_a_run_standing_still_warns(capfd, workdir, tmp_path):
  """``twsbr report`` of a run whose pitch stays 0 (``duration = 0.2``, no
  initial state): matplotlib's "UserWarning: Attempting to set identical low
  and high ylims" twice on stderr (plots.py, set_ylim(-lim, lim) with lim = 0)."""
  log = _logged(capfd, workdir, tmp_path, "still.toml", "duration = 0.2\n", "still.mcap")
  res = invoke(capfd, workdir, ["report", str(log)])
  check(res, Expect(codes=(0,)), command="report")


@pytest.mark.parametrize(
  "scenario_name, log_name", [("\udcffx.toml", "run.mcap"), ("x.toml", "\udcffrun.mcap")]
)
def test_regression_report_with_a_non_utf8_name(capfd, workdir, tmp_path, scenario_name, log_name):
  """``twsbr run --scenario $'\\xffx.toml' --log run.mcap && twsbr report run.mcap``
  (or a log named $'\\xffrun.mcap'): TypeError traceback from matplotlib's
  set_text, the plot title holds the lone surrogate of the file name."""
  log = _logged(capfd, workdir, tmp_path, scenario_name, "duration = 0.2\n[initial]\npsi = 0.1\n", log_name)
  res = invoke(capfd, workdir, ["report", str(log)])
  check(res, Expect(codes=(0,)), command="report")
