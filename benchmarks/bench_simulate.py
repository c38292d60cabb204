"""Wall time of a 10-minute flight simulated at 200 Hz and written to a PX4 ULog (goal: < 5 s).

Prints the figure for the first flight in a fresh process (compiled kernels loaded from
numba's on-disk cache; compiled first if the cache is cold) and for a second flight, the
bytes per flight second, and the --duration that makes a 100 MB ULog.
"""

from __future__ import annotations

import io
import time
from pathlib import Path

from payloadctl.logs.ulog_writer import write_sim_ulog
from payloadctl.sim import SimParams, random_step_schedule, simulate
from payloadctl.store.profile import read_profile

PROFILE = read_profile(Path(__file__).resolve().parents[1] / "examples" / "honeybee.toml")
DURATION = 600.0


def flight(seed: int) -> tuple[float, float, int]:
    t0 = time.perf_counter()
    result = simulate(SimParams(axes="ne", wind_mean=0.5), random_step_schedule(DURATION, seed, axes="ne"), DURATION, seed)
    t1 = time.perf_counter()
    buf = io.BytesIO()
    write_sim_ulog(buf, result, PROFILE)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, len(buf.getvalue())


def main() -> None:
    for label, seed in (("first (fresh process)", 0), ("second", 1)):
        sim, write, size = flight(seed)
        print(f"simulate 600 s at 200 Hz (3D, single pendulum) + ULog, {label}: {sim + write:.2f} s "
              f"(simulate {sim:.2f} s, write {write:.2f} s), {size / 1e6:.1f} MB")
    per_s = size / DURATION
    print(f"ULog size: {per_s / 1e3:.1f} kB per flight second; 100 MB needs --duration {1e8 / per_s:.0f}")


if __name__ == "__main__":
    main()
