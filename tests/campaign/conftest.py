"""Fixtures of the campaign tests.

* ``tiny``: a 12-episode campaign (3 samples x 2 LQR controllers x 1 short
  scenario, robot.M drawn): (its spec file, the spec, its rows run serially
  here, no cluster), for tests that build folders of parts by hand.
"""

import pytest

from twsbr_mj.campaign import episode
from twsbr_mj.campaign import spec as specs

TINY = """
name = "tiny"
samples = 3
seed = 5
batch = 2
[[scenario]]
name = "tilt3"
duration = 0.2
initial = {psi = 0.05}
[[controller]]
key = "lqr"
kind = "lqr"
[[controller]]
key = "lqr2"
kind = "lqr"
[factors]
"robot.M" = {dist = "relative", spread = 0.2}
"""


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
  """(spec file, spec, its rows run serially here)."""
  path = tmp_path_factory.mktemp("spec") / "tiny.toml"
  path.write_text(TINY)
  spec = specs.load(path)
  return path, spec, episode.run_batch(spec.identity(), spec.digest(), range(spec.n_episodes))
