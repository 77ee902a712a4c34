"""The command word and stray arguments: ``twsbr params`` / ``scenarios`` /
unknown commands (invariant: strategies.py)."""

from __future__ import annotations

import re

from hypothesis import given
from hypothesis import strategies as st
from strategies import Expect, _settings, check, invoke, option, token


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
