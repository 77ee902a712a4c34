"""The exit codes of ``twsbr``, named once.

A run that ends on a signal exits 128 + the signal's number
(:attr:`twsbr_mj.sim.interrupt.StopOnSignal.exit_code`): 130 for Ctrl-C, 143
for SIGTERM.
"""

EXIT_OK = 0  # done (for `twsbr run`: whatever the episode's status)
EXIT_FAIL = 1  # a check failed (`twsbr validate`), a campaign could not finish
EXIT_USAGE = 2  # bad input: one line on stderr naming the field and the value
EXIT_INTERRUPTED = 130  # 128 + SIGINT: Ctrl-C outside a run's own handler
EXIT_PIPE = 141  # 128 + SIGPIPE: stdout was closed by its reader
