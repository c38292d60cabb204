"""`payloadctl ingest`: a flight log into the canonical flight table."""

from __future__ import annotations

from pathlib import Path

import typer

from .errors import UsageError, options
from .app import app
from .common import JSON_OPTION, emit, info, output_option, parse_list, printable as p, reads, warn

FORMAT_HELP = "Log format: ulog, tlog, dataflash, mcap, ulog-csv (ulog2csv folder or file), csv (mapped by the profile's [csv]), thesis-csv. Default: detected from content."


@app.command("ingest")
def ingest(
    log: Path = reads(typer.Argument(..., help="Flight log: PX4 .ulg, MAVLink .tlog, DataFlash .bin, ROS 2 .mcap, a ulog2csv folder or CSV, or a thesis processed.csv.")),
    profile: Path = reads(typer.Option(None, "--profile", help="Vehicle profile TOML (swing sensor calibration, ts, format sections). Not needed for thesis-csv or hover-thrust-only CSVs.", dir_okay=False)),
    output: Path = output_option("Flight table to write (.parquet).", required=False, parquet=True),
    fmt: str = typer.Option(None, "--format", "-f", help=FORMAT_HELP),
    ts: float = typer.Option(None, "--ts", help="Sample step of the table [s]; default the profile's ts (0.03 s)."),
    start: float = typer.Option(None, "--start", help="Window start on the autopilot clock [s]; the first grid point."),
    end: float = typer.Option(None, "--end", help="Window end on the autopilot clock [s] (included when on the grid)."),
    segment: str = typer.Option(None, "--segment", help="'auto': the airborne part between take-off and landing (armed and in the air in any mode: the land detector, else 0.2 m above the ground level), less the slack-cable ends below 1.5 m; within --start/--end if given."),
    columns: str = typer.Option(None, "--columns", help="Comma-separated canonical columns to keep (each then required), e.g. 'hover_thrust'. Default: all the log gives."),
    max_gap: float = typer.Option(0.25, "--max-gap", help="Longest dropout to interpolate over [s]; longer gaps are an error."),
    inspect: bool = typer.Option(False, "--inspect", help="Describe the log (format, firmware, duration, topics with rates [Hz], profile mapping, what is missing) instead of ingesting."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Turn a flight log into the canonical flight table on a uniform time grid (time on the autopilot clock)."""
    from ..logs import inspect_log, read_log
    from ..store.flight import write_flight
    from ..store.profile import read_profile
    from .common import input_path

    input_path(log)
    prof = read_profile(profile) if profile is not None else None
    if inspect:
        report = inspect_log(log, prof, fmt)
        emit(report, as_json, _inspect_text(report))
        return
    if output is None:
        raise UsageError("ingest needs -o/--output FLIGHT.parquet (or --inspect)")
    if segment not in (None, "auto"):
        raise UsageError(f"--segment must be 'auto', got {segment!r}")
    with options({"profile": f"{log}: give --profile VEHICLE.toml (the Honeybee's: examples/honeybee.toml)"}):
        flight = read_log(log, prof, fmt=fmt, ts=ts, start=start, end=end, segment=segment, columns=parse_list(columns),
                          max_gap=max_gap)
    for text in flight.meta["warnings"]:
        warn(f"{log}: {text}")
    write_flight(output, flight)
    params = flight.meta["history"][-1]["params"]
    summary = {
        "output": str(output),
        "format": params["format"],
        "rows": len(flight.data),
        "ts": flight.ts,
        "start": params["start"],
        "end": params["end"],
        "segment_span": params["segment_span"],
        "columns": list(flight.data.columns),
        "gaps": flight.meta["gaps"],
        "warnings": flight.meta["warnings"],
    }
    if params["segment_span"]:
        summary["segment_auto"] = kept = params["segment_auto"]
        ends = [f"take-off at {kept['take_off']:.1f} s" if kept["take_off"] is not None else "the log starts in the air",
                f"landing at {kept['landing']:.1f} s" if kept["landing"] is not None else "the log ends in the air"]
        cut = [f"{kept['trimmed_start_s']:.1f} s after take-off" if kept["trimmed_start_s"] else "",
               f"{kept['trimmed_end_s']:.1f} s before landing" if kept["trimmed_end_s"] else ""]
        trims = f"; trimmed {' and '.join(c for c in cut if c)} (slack cable)" if any(cut) else ""
        info(f"segment auto: kept {kept['kept_s']:.1f} s of {kept['logged_s']:.1f} s logged "
             f"({params['segment_span']}): {', '.join(ends)}{trims}; {kept['reason']}")
    emit(
        summary,
        as_json,
        f"{output}: {len(flight.data)} rows x {len(flight.data.columns)} columns, "
        f"{params['start']:.3f}..{params['end']:.3f} s at ts = {flight.ts} s ({params['format']}); "
        f"{len(flight.meta['gaps'])} gap(s) interpolated",
    )


def _inspect_text(r: dict) -> str:
    """The human report; every string from the log is shown with its control characters escaped."""
    lines = [f"{p(r['path'])}: {r['format']}"]
    for k, v in r["info"].items():
        if v not in (None, {}, ""):
            lines.append(f"  {p(k)}: {p(v)}")
    if r["duration_s"] is not None:
        lines.append(f"  data: {r['start_s']:.3f}..{r['end_s']:.3f} s ({r['duration_s']:.1f} s)")
    if r["segment_auto"]:
        lines.append(f"  segment auto: {r['segment_auto'][0]:.3f}..{r['segment_auto'][1]:.3f} s")
    lines.append("  topics (rate Hz):")
    lines += [f"    {p(name):<40} {rate:g}" for name, rate in r["topics"].items()]
    lines.append("  mapping:")
    lines += [f"    {col:<13} <- {p(src)}" for col, src in r["mapping"].items()]
    lines.append(f"  missing: {', '.join(r['missing']) or 'nothing'}")
    need = r["estimate_swing"]
    lines.append(f"  swing sensor: {r['swing_sensor']}; estimate-swing needs {', '.join(need['needs'])}: "
                 + (f"the log lacks {', '.join(need['missing'])}" if need["missing"] else "all present"))
    if r["missing_required"]:
        lines.append(f"  missing required: {', '.join(r['missing_required'])} (ingest will refuse without --columns)")
    lines += [f"  warning: {p(w)}" for w in r["warnings"]]
    return "\n".join(lines)
