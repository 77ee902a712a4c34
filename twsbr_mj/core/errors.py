"""The exception classes for bad input (the rooms derive their own from InputError).

Every error that means "what the user gave is wrong" (a parameter, a scenario
field, a CLI option, a file that is not a log) is an :class:`InputError`: the
CLI prints its message as one line and exits 2. Anything else that escapes is
a bug and keeps its traceback. Subclasses name the room the input belongs to
(:class:`twsbr_mj.robot.params.ParameterError`, :class:`twsbr_mj.sim.scenarios.ScenarioError`,
:class:`twsbr_mj.log.reader.LogError`, ...).

It derives from ValueError so that library callers catching ValueError for a
bad value keep working; the CLI catches InputError only, never ValueError.
"""

from __future__ import annotations


class InputError(ValueError):
  """Bad input; the message is one line that names the field and the value."""


class UsageError(InputError):
  """Bad command-line input: printed as one line, exit code 2."""
