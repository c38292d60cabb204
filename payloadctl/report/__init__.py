"""`payloadctl report`'s computing core: the numbers of a flight's report (report.json), its
figures (SVG text from matplotlib) and its page (one self-contained HTML string).

Pure functions of arrays and documents: nothing here reads or writes a file (cli/report.py
runs the stages and writes what these return through store.atomic)."""
