"""The canonical flight table: column names, units, and metadata conventions.

Every stage reads and writes this table (docs/formats.md). Data are float64 columns
on a uniform time grid of step `ts` seconds; metadata is a plain dict.
"""

from __future__ import annotations

import functools

import numpy as np

from . import __version__
from .errors import DataError, SettingError

SCHEMA = "payloadctl.flight"
SCHEMA_VERSION = 2

#: canonical column -> unit
UNITS: dict[str, str] = {
    "time": "s",
    "vn": "m/s",
    "ve": "m/s",
    "vd": "m/s",
    "vn_sp": "m/s",
    "ve_sp": "m/s",
    "vd_sp": "m/s",
    "an_sp": "m/s^2",
    "ae_sp": "m/s^2",
    "ad_sp": "m/s^2",
    "swing_n": "rad",
    "swing_e": "rad",
    "hover_thrust": "1",
    "qw": "1",
    "qx": "1",
    "qy": "1",
    "qz": "1",
    "battery_v": "V",
}
COLUMNS = tuple(UNITS)
#: columns a stage adds (not read from logs) -> unit
DERIVED_UNITS: dict[str, str] = {
    "swing_n_est": "rad", "swing_e_est": "rad", "swing_n_est_std": "rad", "swing_e_est_std": "rad",
    "swing_n_measured": "rad", "swing_e_measured": "rad",
}


def unit(column: str) -> str:
    """The unit of a canonical or derived column, "" for any other."""
    return UNITS.get(column, DERIVED_UNITS.get(column, ""))


#: largest magnitude each kind of signal may reach (the unit decides the kind)
PHYSICAL_LIMITS = {"m/s": 100.0, "m/s^2": 100.0, "rad": np.pi, "V": 100.0}
#: quaternion components and the normalised hover thrust lie in [-1, 1] and [0, 1] (with slack)
UNIT_RANGE = {"qw": (-1.01, 1.01), "qx": (-1.01, 1.01), "qy": (-1.01, 1.01), "qz": (-1.01, 1.01),
              "hover_thrust": (0.0, 1.5)}


@functools.cache  # the onboard runner checks every measurement each tick by it
def physical_range(name: str) -> tuple[float, float]:
    """(low, high) a signal of this name can physically take, in its unit (`unit`): the range a
    flight table's columns are checked against on load and the onboard runner's measurements
    each tick; (-inf, inf) for a signal of no known kind."""
    limit = PHYSICAL_LIMITS.get(unit(name), np.inf)
    return UNIT_RANGE.get(name, (-limit, limit))

#: columns without which identification cannot run
REQUIRED = ("time", "vn", "ve", "vd", "an_sp", "ae_sp", "ad_sp", "swing_n", "swing_e")


class Flight:
    """A flight table: `data` holds float64 columns, `meta` the table metadata.

    Parameters
    ----------
    data : pandas.DataFrame or dict of str to numpy.ndarray
        The columns (docs/formats.md names and units); a dict is turned into a DataFrame on first
        use of `data` (so commands that only need columns, such as search, never import pandas).
    meta : dict, optional
        ts [s], source {name, sha256, format}, profile, history [{stage, version, params}],
        gaps [[start_s, end_s], ...], ground_truth (simulated flights).
    """

    def __init__(self, data, meta: dict | None = None):
        self._data = data
        self.meta = {} if meta is None else meta

    @property
    def data(self):
        if isinstance(self._data, dict):
            import pandas as pd

            self._data = pd.DataFrame(self._data)
        return self._data

    @property
    def names(self) -> list[str]:
        """The column names, in table order."""
        return list(self._data.keys()) if isinstance(self._data, dict) else list(self._data.columns)

    @property
    def ts(self) -> float:
        return float(self.meta["ts"])

    def __len__(self) -> int:
        return len(self.column("time")) if isinstance(self._data, dict) else len(self._data)

    def column(self, name: str, for_what: str | None = None) -> np.ndarray:
        """The column `name` as a float64 array.

        Parameters
        ----------
        name : str
            Column name.
        for_what : str, optional
            What needs the column ("the DMDc fit"), named in the DataError raised when it is absent.

        Returns
        -------
        numpy.ndarray
        """
        self.require([name], for_what)
        if isinstance(self._data, dict):
            return np.asarray(self._data[name], dtype=np.float64)
        return self._data[name].to_numpy(dtype=np.float64)

    def require(self, names, for_what: str | None = None) -> None:
        """DataError unless the table has every column of `names`.

        Parameters
        ----------
        names : list of str
            Column names.
        for_what : str, optional
            What needs them, named in the error.
        """
        present = set(self.names)
        missing = [n for n in names if n not in present]
        if missing:
            src = self.meta.get("source", {}).get("name", "flight table")
            raise DataError(
                (f"{for_what} needs column(s) {', '.join(missing)}, which the table lacks " if for_what
                 else f"the table lacks column(s) {', '.join(missing)} ")
                + "(produced by: ingest, from a log that has them)",
                src,
            )

    def with_stage(self, stage: str, params: dict, data=None) -> "Flight":
        """A new Flight with `stage` appended to the history (and optionally new data).

        Parameters
        ----------
        stage : str
            The stage's name (e.g. "smooth").
        params : dict
            Its parameters, recorded in the history.
        data : pandas.DataFrame or dict, optional
            New columns (default the same).

        Returns
        -------
        Flight
        """
        meta = dict(self.meta)
        meta["history"] = list(meta.get("history", [])) + [
            {"stage": stage, "version": __version__, "params": params}
        ]
        return Flight(self._data if data is None else data, meta)


    def cut(self, start: float | None = None, end: float | None = None) -> "Flight":
        """The rows with start <= time <= end [s, the table's clock: the autopilot's, as ingest
        --start/--end], metadata kept and the cut appended to the history (stage "cut").

        Parameters
        ----------
        start, end : float, optional
            Window bounds [s]; None leaves that side uncut.

        Returns
        -------
        Flight
            Self where neither bound is given.

        Raises
        ------
        DataError
            Where the window holds fewer than two rows (naming the table's time span).
        """
        if start is None and end is None:
            return self
        time = self.column("time")
        keep = np.ones(len(time), bool)
        eps = 1e-9 * max(1.0, float(np.max(np.abs(time)))) if len(time) else 0.0
        if start is not None:
            keep &= time >= start - eps
        if end is not None:
            keep &= time <= end + eps
        if keep.sum() < 2:
            span = f"{time[0]:.3f}..{time[-1]:.3f} s" if len(time) else "no rows"
            raise DataError(f"the window {'' if start is None else f'{start:g}'}..{'' if end is None else f'{end:g}'} s "
                            f"holds {int(keep.sum())} rows of the table's {span}")
        rows = np.flatnonzero(keep)
        first, stop = int(rows[0]), int(rows[-1]) + 1
        data = {name: self.column(name)[first:stop] for name in self.names}
        params = {"start": None if start is None else float(start), "end": None if end is None else float(end),
                  "first_s": float(time[first]), "last_s": float(time[stop - 1]), "rows": stop - first, "of_rows": len(time)}
        return self.with_stage("cut", params, data)


def new_meta(ts: float, source: dict, profile: dict | None = None, **extra) -> dict:
    """Metadata for a fresh table."""
    meta = {"ts": float(ts), "source": source, "profile": profile or {}, "history": [], "gaps": []}
    meta.update(extra)
    return meta


def check_uniform(time: np.ndarray, ts: float, rtol: float = 1e-6) -> None:
    """Raise DataError unless `time` is a uniform grid of step `ts`."""
    if len(time) < 2:
        raise DataError("flight table has fewer than two samples")
    steps = np.diff(time)
    if not np.all(np.abs(steps - ts) <= rtol * max(ts, 1.0) + 1e-9 * np.abs(time[1:])):
        raise DataError(f"time column is not a uniform grid of step ts = {ts} s")


def check_signals(outputs, inputs) -> None:
    """SettingError (setting "outputs" or "inputs") unless the outputs and the inputs are non-empty
    lists of distinct column names, none of them `time` and none both an output and an input."""
    for setting, names in (("outputs", list(outputs)), ("inputs", list(inputs))):
        if not names or not all(isinstance(n, str) and n for n in names):
            raise SettingError(f"the model needs at least one {setting[:-1]} column, got {names}", setting=setting)
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise SettingError(f"{setting} name {', '.join(twice)} more than once", setting=setting)
        if "time" in names:
            raise SettingError(f"time is the table's clock, not a signal ({setting})", setting=setting)
    both = [n for n in outputs if n in inputs]
    if both:
        raise SettingError(f"{', '.join(both)} cannot be both an output and an input: a model cannot be driven by "
                           "what it predicts", setting="inputs")
