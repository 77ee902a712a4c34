"""Campaign specs: a built-in spec with one part changed at random (a value of
any type, a key removed, an unknown key), loaded as ``twsbr campaign FILE``
loads it, full size and ``--smoke``.

Invariant: the spec loads (and states its size and digest), or the load is
refused with one :class:`~twsbr_mj.core.errors.InputError` line; never another
exception. Loading needs no cluster, so every example is cheap; the engine
itself is tested in tests/campaign/.
"""

from __future__ import annotations

import copy
import tomllib

from hypothesis import given
from hypothesis import strategies as st
from strategies import NUMBERS, TEXT, _settings, toml_doc

from twsbr_mj.campaign import spec as specs
from twsbr_mj.core.errors import InputError

BASE = tomllib.loads((specs.BUILTIN_DIR / "push.toml").read_text())
VALUES = st.one_of(
  NUMBERS,
  TEXT,
  st.booleans(),
  st.lists(NUMBERS, max_size=4),
  st.dictionaries(TEXT, NUMBERS, max_size=2),
  st.sampled_from(["lqr", "mpc", "lqt", "uniform", "normal", "relative", "robot.M", "push.force"]),
)


def _paths(doc, prefix=()):
  """Every (path to a value) of the spec, tables and arrays of tables walked."""
  for k, v in doc.items() if isinstance(doc, dict) else enumerate(doc):
    yield (*prefix, k)
    if isinstance(v, dict) or (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)):
      yield from _paths(v, (*prefix, k))


PATHS = sorted(_paths(BASE), key=str)


@st.composite
def changed_specs(draw):
  doc = copy.deepcopy(BASE)
  for _ in range(draw(st.integers(1, 3))):
    path = draw(st.sampled_from(PATHS))
    parent = doc
    try:
      for k in path[:-1]:
        parent = parent[k]
      how = draw(st.sampled_from(["set", "set", "delete", "unknown"]))
      if how == "set":
        parent[path[-1]] = draw(VALUES)
      elif how == "delete" and isinstance(parent, dict):
        del parent[path[-1]]
      elif isinstance(parent, dict):
        parent[draw(st.sampled_from(["nope", "Samples", "seeds", "extra"]))] = draw(VALUES)
    except (KeyError, IndexError, TypeError):  # an earlier change removed the way there
      pass
  return doc


@_settings(150)
@given(doc=changed_specs(), sections=st.booleans(), smoke=st.booleans())
def test_a_changed_spec_loads_or_is_one_line(tmp_path_factory, doc, sections, smoke):
  path = tmp_path_factory.mktemp("spec") / "spec.toml"
  try:
    path.write_text(toml_doc(doc, sections))
  except (TypeError, UnicodeEncodeError):  # not representable as TOML text: nothing to load
    return
  try:
    spec = specs.load(path, smoke=smoke)
  except InputError as e:
    message = str(e)
    assert message and "\n" not in message, message
    assert "Traceback" not in message
    return
  assert spec.n_episodes >= 0
  assert isinstance(spec.digest(), str) and spec.digest()
