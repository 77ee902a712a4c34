"""SciPy's matrix exponential, imported on first use, its first call of a process from the disk.

``from scipy import linalg`` costs ~0.3 s (issue 24), and a ``twsbr run``
needs one ``expm`` (the ZOH model its controller is designed on). This
module's :func:`expm` is ``scipy.linalg.expm`` itself: the first call of a
process may be answered from :mod:`.diskcache` (the floats a previous
process computed for the same matrix on the same libraries and CPU), and
SciPy is imported only when a call has to compute. A drop-in for ``from
scipy import linalg`` where only ``linalg.expm`` is used.
"""

from __future__ import annotations

import numpy as np

from twsbr_mj.core import diskcache


def expm(A) -> np.ndarray:
  """``scipy.linalg.expm(A)``: the same array, to the last bit (see the module docstring)."""
  return diskcache.arrays("scipy.linalg.expm", (np.asarray(A),), lambda: (_scipy_expm(A),))[0]


def _scipy_expm(A) -> np.ndarray:
  from scipy import linalg

  return linalg.expm(A)
