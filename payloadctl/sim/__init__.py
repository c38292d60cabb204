"""The simulator: a PX4-like velocity-controlled multirotor carrying a suspended payload.

    from payloadctl.sim import SimParams, simulate, random_step_schedule, Schedule
    result = simulate(SimParams(length=1.0, mass=0.2), random_step_schedule(600, seed=0), 600, seed=0)

Physics in `plant` (Lagrange, full nonlinear), velocity PID in `controller`, the compiled
time loop in `integrate`, disturbances and the joystick sensor in `sensors`.
"""

from .controller import VelocityGains
from .schedule import Schedule, random_step_schedule
from .simulator import SimParams, SimResult, disturbance_scenario, simulate

__all__ = ["SimParams", "SimResult", "Schedule", "VelocityGains", "disturbance_scenario", "random_step_schedule", "simulate"]
