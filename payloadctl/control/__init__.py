"""Swing-damping control: condensed linear MPC on identified or white-box models.

`condensed` (numpy only) turns a controller design into the QP the runner solves each tick;
`mpc` designs a controller from a model (Riccati terminal cost, estimator gain, default
horizon); `lqr` is the unconstrained special case; `closed_loop` flies the simulator with the
runner in the loop; `codegen` emits OSQP's C solver; `offboard` is the MAVLink front end.
Submodules are imported on use, so the onboard runner loads only what it needs.
"""
