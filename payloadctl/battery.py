"""Lithium-polymer packs: the voltages a pack of a given cell count can show.

A cell reads 4.2 V full (4.35 V high-voltage cells), 3.7 V nominal, and is empty near 3.3 V at
rest; under a hover load it sags a few tenths lower. A voltage outside the pack's range is a
sensor, scaling or logging fault, never a battery state.
"""

from __future__ import annotations

import numpy as np

#: per-cell voltage range [V]: empty under load (2.8) to a full high-voltage cell (4.35)
CELL_V_MIN = 2.8
CELL_V_MAX = 4.35
CELL_V_NOMINAL = 3.7
#: the largest pack a multirotor flies [cells] (24S, about 100 V)
MAX_CELLS = 24


def pack_range(cells: int) -> tuple[float, float]:
    """(lowest, highest) plausible terminal voltage [V] of a pack of `cells` cells in series."""
    return CELL_V_MIN * cells, CELL_V_MAX * cells


def cells_for(voltage: float) -> int | None:
    """The cell count whose pack range holds `voltage` [V] nearest its nominal voltage, or None."""
    fits = [n for n in range(1, MAX_CELLS + 1) if pack_range(n)[0] <= voltage <= pack_range(n)[1]]
    return min(fits, key=lambda n: abs(voltage - CELL_V_NOMINAL * n)) if fits else None


def implausible_voltage(voltage, cells: int | None = None) -> str | None:
    """Why the finite samples of `voltage` [V] cannot come from a pack of `cells` cells (from the
    profile; None: the cell count their median fits), or None when they can."""
    v = np.asarray(voltage, float)
    v = v[np.isfinite(v)]
    if not len(v):
        return None
    median = float(np.median(v))
    assumed = cells if cells is not None else cells_for(median)
    if assumed is None:
        return f"median {median:.3g} V fits no pack of 1 to {MAX_CELLS} cells ({CELL_V_MIN}-{CELL_V_MAX} V per cell)"
    low, high = pack_range(assumed)
    worst = float(v.min()) if v.min() < low else float(v.max())
    if low <= worst <= high:
        return None
    return (f"{worst:.3g} V is outside the {low:.1f}-{high:.1f} V of a {assumed}-cell pack "
            f"({CELL_V_MIN}-{CELL_V_MAX} V per cell{'' if cells is not None else ', cell count from the median'})")
