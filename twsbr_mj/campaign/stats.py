"""Statistics of a campaign's rows: pure functions of arrays, no I/O.

Every interval is two-sided at 95 % unless told otherwise:

* :func:`wilson` - a proportion (fall rate, violation rate) with the Wilson
  score interval;
* :func:`quantiles` - p50 / p95 / max of a metric, NaN-aware (Hyndman-Fan
  type 7, numpy's default "linear");
* :func:`paired_falls` / :func:`mcnemar_exact` - two controllers on the same
  samples: the discordant counts and the exact McNemar (binomial) p-value;
* :func:`paired_difference` - the median of the paired differences A - B of
  a continuous metric with its distribution-free order-statistic (sign-test)
  confidence interval, and the fraction of samples where A < B;
* :func:`bin_edges` / :func:`binned` - a metric along a sampled factor
  (sensitivity): fall rate with its Wilson interval and median metric per bin.

Undefined values are NaN (never an exception): an empty sample, an interval
the sample is too small to give.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from fractions import Fraction

import numpy as np

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile
BIN_MODES = ("equal_count", "equal_width")


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float, float]:
  """The proportion k/n with its Wilson score interval.

  Args:
    k: successes (e.g. falls), 0 <= k <= n.
    n: trials (episodes with an outcome).
    z: the normal quantile of the interval (default: 95 % two-sided).
  Returns (p, lo, hi), each in [0, 1]; (NaN, NaN, NaN) when n = 0.
  """
  k, n = int(k), int(n)
  if n <= 0:
    return (math.nan, math.nan, math.nan)
  if not 0 <= k <= n:
    raise ValueError(f"wilson: k = {k} outside [0, n = {n}]")
  p = k / n
  z2 = z * z
  denom = 1.0 + z2 / n
  centre = (p + z2 / (2 * n)) / denom
  half = z / denom * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n))
  # exact at the ends (k = 0: lo = 0; k = n: hi = 1), clipped against rounding
  lo = 0.0 if k == 0 else max(0.0, centre - half)
  hi = 1.0 if k == n else min(1.0, centre + half)
  return (p, lo, hi)


def quantile(x, q: float) -> float:
  """The q-quantile (0 <= q <= 1) of the finite values of ``x``, by linear
  interpolation between order statistics (Hyndman-Fan type 7: position
  q (n - 1) in the sorted values); NaN when no value is finite."""
  v = np.sort(np.asarray(x, dtype=float).ravel())
  v = v[np.isfinite(v)]
  if v.size == 0:
    return math.nan
  h = q * (v.size - 1)
  lo = int(math.floor(h))
  hi = min(lo + 1, v.size - 1)
  return float(v[lo] + (h - lo) * (v[hi] - v[lo]))


def quantiles(x, qs: Sequence[float] = (0.5, 0.95)) -> dict[str, float | int]:
  """p50 / p95 / max (and ``n``, the finite values used) of ``x``.

  Non-finite values (NaN: undefined for that episode) are left out and
  counted in ``n_nan``. Keys: ``p50``, ``p95`` (one ``pXX`` per q), ``max``,
  ``n``, ``n_nan``. Units: those of ``x``.
  """
  a = np.asarray(x, dtype=float).ravel()
  finite = np.isfinite(a)
  out: dict[str, float | int] = {f"p{round(q * 100):d}": quantile(a[finite], q) for q in qs}
  out["max"] = float(a[finite].max()) if finite.any() else math.nan
  out["n"] = int(finite.sum())
  out["n_nan"] = int(a.size - finite.sum())
  return out


def _binom_cdf_half(k: int, n: int) -> Fraction:
  """P(X <= k) for X ~ Binomial(n, 1/2), exactly (integers)."""
  if k < 0:
    return Fraction(0)
  if k >= n:
    return Fraction(1)
  s, c = 0, 1
  for i in range(k + 1):  # c = comb(n, i), updated in place
    s += c
    c = c * (n - i) // (i + 1)
  return Fraction(s, 1 << n)


def mcnemar_exact(b: int, c: int) -> float:
  """Exact McNemar test of the discordant counts b and c.

  Under "the two controllers fall equally often on the same samples", b is
  Binomial(b + c, 1/2); the two-sided p-value is min(1, 2 P(X <= min(b, c))).
  Returns 1.0 when b + c = 0 (no evidence either way).
  """
  b, c = int(b), int(c)
  n = b + c
  if n == 0:
    return 1.0
  return float(min(Fraction(1), 2 * _binom_cdf_half(min(b, c), n)))


def paired_falls(fell_a, fell_b) -> dict[str, float | int]:
  """Falls of controllers A and B on the same samples (paired booleans).

  Args:
    fell_a, fell_b: (n,) bool, element i is sample i for both.
  Returns n, both, neither, ``a_only`` (A fell and B survived), ``b_only``
  (B fell and A survived), and the exact McNemar two-sided ``p_value``.
  """
  a = np.asarray(fell_a, dtype=bool)
  b = np.asarray(fell_b, dtype=bool)
  if a.shape != b.shape:
    raise ValueError(f"paired_falls: shapes {a.shape} and {b.shape} differ")
  a_only = int(np.sum(a & ~b))
  b_only = int(np.sum(~a & b))
  return {
    "n": int(a.size),
    "both": int(np.sum(a & b)),
    "neither": int(np.sum(~a & ~b)),
    "a_only": a_only,
    "b_only": b_only,
    "p_value": mcnemar_exact(a_only, b_only),
  }


def sign_ci_ranks(n: int, conf: float = 0.95) -> tuple[int, int] | None:
  """The order statistics (1-based ranks r, n + 1 - r) bounding the median
  with coverage >= ``conf`` (the sign-test interval): r is the largest rank
  with P(Binomial(n, 1/2) <= r - 1) <= (1 - conf) / 2. None when n is too
  small for any such interval (n < 6 at 95 %)."""
  alpha = Fraction(1 - conf).limit_denominator(10**9) / 2
  bound = alpha * (1 << n)  # compare integer sums of comb(n, i)
  r, s, c = 0, 0, 1
  while r < n:
    s += c  # s = sum_{i <= r} comb(n, i)
    if s > bound:
      break
    c = c * (n - r) // (r + 1)
    r += 1
  return (r, n + 1 - r) if r >= 1 else None


def paired_difference(a, b, *, conf: float = 0.95) -> dict[str, float | int | str]:
  """A - B of a continuous metric on the same samples.

  Args:
    a, b: (n,) values of the metric for controllers A and B, element i is
      sample i for both; pairs with a NaN are left out (``n`` counts the rest).
  Returns ``median_diff`` (median of a - b, in the metric's unit), ``lo`` /
  ``hi`` its distribution-free confidence interval (the sign-test /
  order-statistic interval: the r-th smallest and largest differences, exact
  coverage >= ``conf`` for any continuous distribution; NaN when n < 6),
  ``coverage`` (its exact coverage), ``frac_a_less`` (fraction of pairs with
  a < b), ``n`` and ``method``.
  """
  a = np.asarray(a, dtype=float).ravel()
  b = np.asarray(b, dtype=float).ravel()
  if a.shape != b.shape:
    raise ValueError(f"paired_difference: shapes {a.shape} and {b.shape} differ")
  ok = np.isfinite(a) & np.isfinite(b)
  d = np.sort(a[ok] - b[ok])
  n = int(d.size)
  out: dict[str, float | int | str] = {
    "n": n,
    "median_diff": quantile(d, 0.5) if n else math.nan,
    "lo": math.nan,
    "hi": math.nan,
    "coverage": math.nan,
    "frac_a_less": float(np.mean(a[ok] < b[ok])) if n else math.nan,
    "method": "sign-test order-statistic CI",
  }
  ranks = sign_ci_ranks(n, conf) if n else None
  if ranks is not None:
    r, s = ranks
    out["lo"], out["hi"] = float(d[r - 1]), float(d[s - 1])
    out["coverage"] = float(1 - 2 * _binom_cdf_half(r - 1, n))
  return out


def bin_edges(x, *, bins: int = 4, mode: str = "equal_count") -> np.ndarray:
  """Edges (m + 1,) of at most ``bins`` bins over the finite values of ``x``.

  ``equal_count``: the (i / bins)-quantiles (type 7), duplicates merged, so
  bins hold about the same number of values; ``equal_width``: evenly spaced
  from min to max. A constant ``x`` gives one bin [x, x]; no finite value
  gives no edges.
  """
  if mode not in BIN_MODES:
    raise ValueError(f"bin_edges: mode {mode!r} is not one of {BIN_MODES}")
  v = np.asarray(x, dtype=float).ravel()
  v = v[np.isfinite(v)]
  if v.size == 0:
    return np.zeros(0)
  lo, hi = float(v.min()), float(v.max())
  if lo == hi:
    return np.array([lo, hi])
  if mode == "equal_width":
    return np.linspace(lo, hi, int(bins) + 1)
  edges = np.array([quantile(v, i / bins) for i in range(int(bins) + 1)])
  return np.unique(edges)


def bin_index(x, edges) -> np.ndarray:
  """The bin (0 .. len(edges) - 2) of each value; bins are [e_i, e_i+1),
  the last one closed; -1 outside or NaN."""
  x = np.asarray(x, dtype=float).ravel()
  m = len(edges) - 1
  if m < 1:
    return np.full(x.shape, -1)
  idx = np.searchsorted(edges, x, side="right") - 1
  idx[x == edges[-1]] = m - 1
  idx[~np.isfinite(x) | (x < edges[0]) | (x > edges[-1])] = -1
  return idx


def binned(
  x, fell, metric, *, bins: int = 4, mode: str = "equal_count", edges=None
) -> list[dict[str, float | int]]:
  """Fall rate and median metric by bin of a factor (sensitivity).

  Args:
    x: (n,) the factor's value of each episode with an outcome.
    fell: (n,) bool, the episode fell.
    metric: (n,) a continuous metric (e.g. max|psi| [rad]), NaN allowed.
    bins, mode: see :func:`bin_edges` (ignored when ``edges`` is given).
  Returns one dict per bin: ``lo``, ``hi`` (bin edges, the factor's unit),
  ``n``, ``falls``, ``p``, ``p_lo``, ``p_hi`` (Wilson 95 %),
  ``metric_p50`` (median of the finite metric values).
  """
  x = np.asarray(x, dtype=float).ravel()
  fell = np.asarray(fell, dtype=bool).ravel()
  metric = np.asarray(metric, dtype=float).ravel()
  e = bin_edges(x, bins=bins, mode=mode) if edges is None else np.asarray(edges, dtype=float)
  idx = bin_index(x, e)
  out = []
  for i in range(len(e) - 1):
    sel = idx == i
    n, k = int(sel.sum()), int(fell[sel].sum())
    p, lo, hi = wilson(k, n)
    out.append(
      {
        "lo": float(e[i]),
        "hi": float(e[i + 1]),
        "n": n,
        "falls": k,
        "p": p,
        "p_lo": lo,
        "p_hi": hi,
        "metric_p50": quantile(metric[sel], 0.5),
      }
    )
  return out
