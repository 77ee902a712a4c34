"""``--set NAME=VALUE``: robot parameters typed on the command line of
``twsbr params`` and ``twsbr run`` (invariant: strategies.py)."""

from __future__ import annotations

import re

from hypothesis import given
from hypothesis import strategies as st
from strategies import (
  CLI_NUMBER_TEXT,
  FIELDS,
  Expect,
  _float_or_none,
  _param_invalid,
  _settings,
  _unknown_key,
  check,
  field,
  invoke,
  option,
)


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
