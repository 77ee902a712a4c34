"""Every choice list and default the package offers, declared once.

The modules that implement a choice import its list from here (the MPC's
formulations, the LQR's designs, the plants, ...), and so does the command
line, which must not import NumPy or MuJoCo to build ``twsbr --help``. Two
lists name the members of an enum, which Python declares in its class body:
:data:`INTEGRATORS` (:class:`twsbr_mj.robot.mjmodel.Integrator`) and
:data:`MOTORS` (:class:`twsbr_mj.robot.motor.MotorBackend`);
tests/core/test_choices.py holds them to each other.
"""

from pathlib import Path

# lqt: the LQ preview tracker; policy: a learned policy; tube: the tube MPC, robust: the
# robust-gain state feedback (twsbr_mj.controllers.tube, .robust_gain)
CONTROLLERS = ("lqr", "mpc", "lqt", "policy", "tube", "robust")
TUBE_GAINS = ("robust", "dlqr")  # the tube MPC's correction gain
LQR_DESIGNS = ("dlqr", "continuous")  # the names for continuous=False / True
LQR_WEIGHTS = ("paper", "bryson")
MPC_FORMULATIONS = ("velocity", "prestabilised")
# what the MPC takes the disturbance to be (controllers.disturbance): implicit: the
# velocity form's own, read off x(k) - x(k-1) on all six states (the paper's);
# observer: an explicit input-disturbance observer, two slow states; none: no
# disturbance (the nominal model alone, not offset-free)
DISTURBANCE_MODELS = ("implicit", "observer", "none")
# the tube plans on its own nominal state, which has no implicit disturbance
TUBE_DISTURBANCE_MODELS = ("none", "observer")
# the disturbance observer's error pole per control period: at Ts = 0.1 s a time constant
# of 0.95 s, slow next to the balancing loop's modes (a few periods), so the estimate
# follows offsets and slow model error, not the state's fast motion
DEFAULT_OBSERVER_POLE = 0.9
# the tube MPC's: its loop through the observer and the plan stays linearly stable on
# all 64 corners of the +-20 % box at 0.95 (max spectral radius 0.980), not at 0.9 (one
# corner at 1.004; tests/controllers/test_disturbance.py)
TUBE_OBSERVER_POLE = 0.95
QP_BACKENDS = ("daqp", "osqp")
MPC_SOLVERS = ("auto", *QP_BACKENDS)  # auto: DAQP where it applies, else OSQP
PLANTS = ("mujoco", "analytic")
INTEGRATORS = ("euler", "implicitfast", "implicit", "rk4")
MOTORS = ("affine", "callback", "dcmotor")
# the wheel-floor friction cone: pyramidal (MuJoCo's default) or elliptic with
# impratio 100 (no tangential compliance: docs/fidelity.md, "Across a campaign's box")
CONTACT_CONES = ("pyramidal", "elliptic")
# the physics defaults (twsbr_mj.robot.mjmodel.SimOptions, models/twsbr.xml): RK4 at
# 2 ms with a 4 ms elliptic contact passes every fidelity check on all 64 corners of
# the robustness box at implicitfast-at-0.5-ms's cost per simulated second
DEFAULT_TIMESTEP = 0.002  # [s]
DEFAULT_INTEGRATOR = "rk4"
DEFAULT_CONTACT_TIMECONST = 0.004  # [s] solref time constant, 2 physics steps
DEFAULT_CONTACT_CONE = "elliptic"
DEFAULT_MOTOR = "affine"
ESTIMATORS = ("kf", "complementary", "none")
DEFAULT_TS = 0.1  # [s] the control period (the paper's)
DEFAULT_LIVE_PORT = 8765  # the Foxglove WebSocket default
PAPER_OUT = Path("out/paper")  # `twsbr bench paper`'s output folder
SWEEP_OUT = Path("out/sweep")  # `twsbr bench sweep`'s
