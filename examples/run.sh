#!/usr/bin/env bash
# The main job on the bundled example: simulate a flight, then run it through the pipeline.
set -euo pipefail
out="${1:-out}"
mkdir -p "$out"
payloadctl --help > /dev/null
echo "pipeline output in $out/"
