"""Names of the state, input and output vectors (the README's *Conventions*).

Declared once here, in a module that imports nothing, so that light modules
(scenarios, the CLI) and heavy ones (the analytic model, the run record)
share them.
"""

STATE_NAMES = ("theta", "psi", "dtheta", "dpsi", "phi", "dphi")
INPUT_NAMES = ("v_l", "v_r")
OUTPUT_NAMES = ("theta", "psi", "phi")
# indices of y = [theta, psi, phi] in x
OUTPUT_INDEX = (0, 1, 4)
