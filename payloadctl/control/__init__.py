"""Swing-damping control: condensed linear MPC on identified or white-box models.

`mpc` designs a controller from a `linear.LinearModel` (Riccati terminal cost, Kalman gain,
default horizon, self-tests); `structured` fits the pendulum-under-thrust-lag model the MPC
predicts with to an identified model; `export` is the identified-model-to-controller workflow
(`to_controller`); `condensed` (numpy only) turns a controller file into its QP and `solver`
sets it up in OSQP (both the onboard runner's); `shaper` designs ZV/ZVD input shapers;
`closed_loop` flies the simulator with the runner in the loop; `offboard` is the MAVLink front
end, `connection` parses its MAVLink connection strings. Nothing here imports the runner;
submodules are imported on use.
"""
