"""Runner tick timing: median and p99 of a full tick (estimator update, QP vector update,
OSQP solve) for horizons 30, 60, 100 and 20-80 delays, with and without the soft swing bound,
single-threaded BLAS. Models are DMDc fits (thesis eqs. 4.4-4.10, rank min(2q, 24)) of a
simulated training flight (l = 1 m), flown as identified (delay rows) and as export-mpc's
default structured control model fitted to them (both axes, "structured" rows); each runner flies the simulator's closed loop through a
schedule of 2-3 m/s steps, so the QP sees the states, references and active bounds of real use.

    python benchmarks/bench_runner.py [--steps 4]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--horizons", default="30,60,100")
    ap.add_argument("--delays", default="20,40,60,80")
    args = ap.parse_args()

    from payloadctl.control.closed_loop import RunnerHook, step_test_schedule
    from payloadctl.control.mpc import export_controller
    from payloadctl.control.structured import structured_model
    from payloadctl.models.fitting import identify
    from payloadctl.numerics import single_threaded_blas
    from payloadctl.runner import Runner
    from payloadctl.sim import SimParams, random_step_schedule, simulate
    from payloadctl.smoothing import smooth_flight
    from payloadctl.store.controller import seal

    params = SimParams(length=1.0)
    train = simulate(params, random_step_schedule(400, seed=1, min_step=2.0), 400, seed=1)
    flight = smooth_flight(train.to_flight(0.03))
    schedule, duration = step_test_schedule(args.steps, seed=0)

    class Timed(RunnerHook):
        def command(self, t, signals):
            t0 = time.perf_counter()
            out = super().command(t, signals)
            self.times.append(time.perf_counter() - t0)
            self.iters.append(self.runner.iterations)
            return out
    print(f"{'delays':>10} {'N':>4} {'bound':>5} | {'states':>6} {'vars':>4} {'rows':>4} | "
          f"{'median ms':>9} {'p99 ms':>7} {'max ms':>7} | {'iters med':>9} {'iters p99':>9}")
    with single_threaded_blas():
        for q in map(int, args.delays.split(",")):
            model = identify(flight, "dmdc", q, min(2 * q, 24))
            cm = model
            cases = [(q, cm, N, bound) for N in map(int, args.horizons.split(",")) for bound in (None, 11.5)]
            structured = structured_model(cm)
            cases += [("structured", structured, N, bound) for _, _, N, bound in cases]
            for label, control, N, bound in cases:
                doc, _ = export_controller(control, horizon=N, bounds={"swing_limit_deg": bound})
                runner = Runner(seal(doc))
                hook = Timed(runner)
                hook.times, hook.iters = [], []
                simulate(params, schedule, duration, seed=7, controller=hook)
                times, iters = hook.times, hook.iters
                t = 1e3 * np.array(times[10:])
                print(f"{label!s:>10} {N:4d} {'yes' if bound else 'no':>5} | {runner.A.shape[0]:6d} {runner.qp.hessian.shape[0]:4d} "
                      f"{runner.qp.A.shape[0]:4d} | {np.median(t):9.3f} {np.percentile(t, 99):7.3f} {t.max():7.2f} | "
                      f"{np.median(iters):9.0f} {np.percentile(iters, 99):9.0f}", flush=True)

if __name__ == "__main__":
    main()
