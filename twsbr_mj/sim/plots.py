"""Matplotlib figures of runs (Agg backend: files only, no display needed)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import functools  # noqa: E402

import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)
import numpy as np  # noqa: E402


@functools.cache
def _font_charmap() -> frozenset[int]:
  """The code points matplotlib's default font draws."""
  from matplotlib import font_manager, ft2font

  font = ft2font.FT2Font(font_manager.findfont(font_manager.FontProperties()))
  return frozenset(font.get_charmap())


def save_figure(fig, path: str | Path, *, option: str = "--out") -> Path:
  """``fig`` as a PNG at ``path``, atomically (a temporary file in the folder,
  then renamed); an OSError (a full disk) is one line naming ``option`` and
  the path, and the previous file stays whole."""
  from twsbr_mj.core import outputs

  with outputs.replacing(option, path, force=True) as tmp:
    fig.savefig(tmp, dpi=110)
  return Path(path)


def drawable(text: str) -> str:
  """``text`` as the default font can draw it: a file name that is not UTF-8
  (its bytes as lone surrogates) and a character the font lacks (an emoji)
  become U+FFFD, instead of a warning on stderr and an empty box."""
  text = text.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
  known = _font_charmap()
  return "".join(c if ord(c) in known or c in "\n\t" else "\ufffd" for c in text)


def paper_figure(
  episodes: Mapping[str, object],
  path: str | Path,
  *,
  wheel_radius: float,
  title: str = "",
  u_limit: float | None = None,
  psi_bound: float | None = None,
  v_supply: float | None = None,
) -> Path:
  """The paper's figure: pitch, position, yaw, v_l and v_r over time.

  Args:
    episodes: label -> :class:`twsbr_mj.sim.record.RunRecord`, all overlaid.
    path: PNG file to write.
    wheel_radius: R [m] of the robot that ran, for the position R * theta.
    u_limit: input limit [V] drawn on the voltage panels (None: none).
    psi_bound: pitch bound [rad] drawn on the pitch panel (None: none).
    v_supply: the motor supply [V], drawn dashed on the voltage panels.
  Returns the path written.
  """
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  zoom = psi_bound is not None  # a second pitch panel at the bound's scale
  n = 6 if zoom else 5
  fig, axes = plt.subplots(n, 1, figsize=(10, 2.6 * n + 0.6), sharex=True, constrained_layout=True)
  ax_psi, ax_pos, ax_phi, ax_vl, ax_vr = axes[0], *axes[-4:]
  ax_zoom = axes[1] if zoom else None
  ref_drawn = False
  for label, ep in episodes.items():
    status = getattr(ep.status, "value", str(ep.status))
    lab = label if status == "completed" else f"{label} ({status} at {ep.end_time:.2f} s)"
    (line,) = ax_psi.plot(ep.t, ep.x[:, 1], lw=1.2, label=lab)
    color = line.get_color()
    if ax_zoom is not None:
      ax_zoom.plot(ep.t, ep.x[:, 1], lw=1.2, color=color)
    ax_pos.plot(ep.t, wheel_radius * ep.x[:, 0], lw=1.2, color=color)
    ax_phi.plot(ep.t, ep.x[:, 4], lw=1.2, color=color)
    ax_vl.plot(ep.t, ep.u[:, 0], lw=1.0, color=color)
    ax_vr.plot(ep.t, ep.u[:, 1], lw=1.0, color=color)
    if not ref_drawn and ep.t.size:
      ax_pos.plot(ep.t, wheel_radius * ep.r[:, 0], "k--", lw=1.0, label="reference")
      ax_phi.plot(ep.t, ep.r[:, 2], "k--", lw=1.0, label="reference")
      ref_drawn = True
  if psi_bound is not None:
    for s in (-1, 1):
      ax_psi.axhline(
        s * psi_bound, color="r", ls=":", lw=1.0, label=f"|psi| <= {psi_bound:g} rad" if s > 0 else None
      )
      ax_zoom.axhline(s * psi_bound, color="r", ls=":", lw=1.0)
    ax_zoom.set_ylim(-1.6 * psi_bound, 1.6 * psi_bound)
    ax_zoom.set_ylabel("pitch psi [rad] (zoom)")
  for ax in (ax_vl, ax_vr):
    if u_limit is not None:
      for s in (-1, 1):
        ax.axhline(s * u_limit, color="r", ls=":", lw=1.0, label=f"|u| <= {u_limit:g} V" if s > 0 else None)
    if v_supply is not None:
      for s in (-1, 1):
        ax.axhline(
          s * v_supply, color="0.5", ls="--", lw=0.8, label=f"supply {v_supply:g} V" if s > 0 else None
        )
  ax_psi.set_ylabel("pitch psi [rad]")
  ax_pos.set_ylabel("position R*theta [m]")
  ax_phi.set_ylabel("yaw phi [rad]")
  ax_vl.set_ylabel("v_l [V]")
  ax_vr.set_ylabel("v_r [V]")
  ax_vr.set_xlabel("time [s]")
  # keep the pitch panel readable when a run falls (|psi| up to 1 rad)
  finite = [
    np.abs(ep.x[:, 1]).max()
    for ep in episodes.values()
    if getattr(ep.status, "value", "") == "completed" and ep.x.size
  ]
  # (a run that stands still has lim 0: leave matplotlib's own limits then)
  if finite and max(max(finite), psi_bound or 0.0) > 0:
    lim = 1.15 * max(max(finite), psi_bound or 0.0)
    ax_psi.set_ylim(-lim, lim)
  vmax = [np.abs(ep.u).max() for ep in episodes.values() if ep.u.size]
  if vmax and max(max(vmax), u_limit or 0.0) > 0:
    top = 1.1 * max(max(vmax), u_limit or 0.0)
    for ax in (ax_vl, ax_vr):
      ax.set_ylim(-top, top)
  for ax in axes:
    ax.grid(True, lw=0.3)
  # one legend for the runs (below the panels), one per panel for the limits
  handles, labels = ax_psi.get_legend_handles_labels()
  runs = [(h, l) for h, l in zip(handles, labels) if not l.startswith("|psi|")]
  fig.legend(
    [h for h, _ in runs],
    [l for _, l in runs],
    loc="outside lower center",
    ncol=min(3, max(1, len(runs))),
    fontsize=8,
  )
  limits = [(h, l) for h, l in zip(handles, labels) if l.startswith("|psi|")]
  if limits:
    ax_psi.legend([h for h, _ in limits], [l for _, l in limits], fontsize=8, loc="upper right")
  ax_pos.legend(fontsize=8, loc="upper right")
  ax_vl.legend(fontsize=8, loc="upper right")
  if title:
    fig.suptitle(title, fontsize=10)
  save_figure(fig, path)
  plt.close(fig)
  return path


def overlay_figure(
  t: np.ndarray, x_analytic: np.ndarray, x_mujoco: np.ndarray, path: str | Path, *, title: str = ""
) -> Path:
  """theta, psi, phi of an analytic and a MuJoCo run overlaid, and their
  differences (PNG; ``twsbr validate`` line 7).

  Args:
    t: (n,) time [s], common to both runs.
    x_analytic: (n, 6) states [theta, psi, theta', psi', phi, phi'] of the
      analytic run (drawn wide, below).
    x_mujoco: (n, 6) states of the MuJoCo run (drawn thin, dashed, above).
    path: PNG file to write (its folder is created).
  Returns the path written.
  """
  # a Figure of its own, not pyplot's global one: nothing to close, no state
  # shared with paper_figure
  from matplotlib.backends.backend_agg import FigureCanvasAgg
  from matplotlib.figure import Figure

  path = Path(path)
  fig = Figure(figsize=(9, 7), layout="constrained")
  FigureCanvasAgg(fig)
  axes = fig.subplots(4, 1, sharex=True)
  idx = (0, 1, 4)  # theta, psi, phi in x
  labels = (r"$\theta$ [rad]", r"$\psi$ [rad]", r"$\phi$ [rad]")
  for ax, j, label in zip(axes[:3], idx, labels):
    ax.plot(t, x_analytic[:, j], color="0.2", lw=2.2, label="analytic (DOP853)")
    ax.plot(t, x_mujoco[:, j], color="tab:orange", lw=1.0, ls="--", label="MuJoCo")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
  axes[0].legend(loc="best", fontsize=8)
  for j, name in zip(idx, ("theta", "psi", "phi")):
    axes[3].plot(t, x_mujoco[:, j] - x_analytic[:, j], lw=1.0, label=f"d{name}")
  axes[3].set_ylabel("MuJoCo - analytic [rad]")
  axes[3].set_xlabel("t [s]")
  axes[3].grid(alpha=0.3)
  axes[3].legend(loc="best", fontsize=8, ncol=3)
  if title:
    fig.suptitle(title)
  path.parent.mkdir(parents=True, exist_ok=True)
  save_figure(fig, path)
  return path
