"""The robot: its parameters, the analytic model, the DC motor and the MuJoCo model."""
