"""The files `payloadctl report` writes into a flight's folder, by stage (shared by the command,
cli/report.py, and its page, cli/report_page.py)."""

from __future__ import annotations

#: a stage's artefact per stage name (the file names the single commands are run with)
ARTEFACTS = {
    "ingest": "flight.parquet", "ingest reference": "noload.parquet", "estimate-mass": "mass.json",
    "estimate-swing": "swing.parquet", "smooth": "smooth.parquet", "estimate-length": "length.json",
    "search": "search.parquet", "predict": "prediction.parquet", "predict white box": "prediction-whitebox.parquet",
    "export-mpc": "controller.json", "export-shaper": "shaper.json", "simulate steps": "closed-loop.parquet",
    "simulate disturbance": "disturbance.parquet",
}
#: the MPC's --reference-accel values [m/s^2] flown beside export-mpc's default (0.8, the "simulate steps"
#: stage itself) for the page's swing-vs-rise curve: each an export-mpc variant flown on the same steps
CURVE_ACCELS = (0.4, 1.6)
for _a in CURVE_ACCELS:
    ARTEFACTS[f"export-mpc accel {_a:g}"] = f"controller-accel{_a:g}.json"
    ARTEFACTS[f"simulate accel {_a:g}"] = f"closed-loop-accel{_a:g}.parquet"
#: extra files a stage writes besides its artefact
EXTRA = {"search": ("model.json",)}
REPORT_FILES = ("report.json", "report.html")
