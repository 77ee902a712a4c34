"""Where a log came from: package versions, the source tree, the machine."""

from __future__ import annotations

import functools
import importlib.metadata
import os
import platform
import socket
import subprocess
import sys
import time
from pathlib import Path

VERSION_PACKAGES = (
  "twsbr-mj",
  "mujoco",
  "numpy",
  "scipy",
  "osqp",
  "control",
  "mcap",
  "mcap-protobuf-support",
  "foxglove-sdk",
  "protobuf",
  "pyarrow",
  "matplotlib",
)
# distribution -> module whose __version__ is read if it is already imported
# (importlib.metadata parses each METADATA file: ~2 ms per package)
_MODULES = {
  "mujoco": "mujoco",
  "numpy": "numpy",
  "scipy": "scipy",
  "osqp": "osqp",
  "control": "control",
  "mcap": "mcap",
  "mcap-protobuf-support": "mcap_protobuf",
  "protobuf": "google.protobuf",
  "pyarrow": "pyarrow",
  "matplotlib": "matplotlib",
}


@functools.lru_cache(maxsize=1)
def versions() -> tuple[tuple[str, str], ...]:
  """(distribution, version) of every package a log depends on."""
  out = []
  for pkg in VERSION_PACKAGES:
    mod = sys.modules.get(_MODULES.get(pkg, ""))
    version = getattr(mod, "__version__", None)
    if not isinstance(version, str):
      try:
        version = importlib.metadata.version(pkg)
      except importlib.metadata.PackageNotFoundError:
        version = "not installed"
    out.append((pkg, version))
  return tuple(out)


@functools.lru_cache(maxsize=1)
def git_describe() -> str:
  """``git describe --always --dirty`` of the source tree, or "" outside a checkout."""
  try:
    res = subprocess.run(
      ["git", "describe", "--always", "--dirty", "--tags"],
      capture_output=True,
      text=True,
      timeout=5,
      cwd=Path(__file__).resolve().parent,
    )
    return res.stdout.strip() if res.returncode == 0 else ""
  except (OSError, subprocess.SubprocessError):
    return ""


def provenance() -> dict[str, str]:
  """The "twsbr" metadata record: versions, git, Python, platform, time, and the
  writing process (pid, host), which ``twsbr recover`` names for a locked file."""
  return {
    **dict(versions()),
    "git": git_describe(),
    "python": platform.python_version(),
    "platform": platform.platform(),
    "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    "pid": str(os.getpid()),
    "host": socket.gethostname(),
  }
