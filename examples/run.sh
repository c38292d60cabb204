#!/usr/bin/env bash
# The main job on the bundled example: a Honeybee flight carrying a 0.2 kg payload on a 1 m
# cable (examples/flight-l1.0-mp0.2.ulg, a PX4 ULog written by `payloadctl simulate`, so the
# truth is known), through the whole pipeline. Results land in OUT (default: out/).
#
#   bash examples/run.sh [OUT]        (or: make example)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="${1:-out}"
profile="$here/honeybee.toml"
log="$here/flight-l1.0-mp0.2.ulg"
noload="$here/../fixtures/noload.ulg"
mkdir -p "$out"
step() { printf '\n== %s\n' "$*" >&2; }

step "ingest the flight and a no-load reference flight"
payloadctl ingest "$log" --profile "$profile" --segment auto -o "$out/flight.parquet"
payloadctl ingest "$noload" --profile "$profile" -o "$out/noload.parquet"

step "smooth (thesis: loess 20 samples on the states, gaussian 8 on the input)"
payloadctl smooth "$out/flight.parquet" -o "$out/smooth.parquet"

step "white box: payload mass from hover thrust, cable length by regression (truth: 0.2 kg, 1.0 m)"
payloadctl estimate-mass "$out/flight.parquet" --profile "$profile" --reference "$out/noload.parquet" \
    --true-mass 0.2 -o "$out/mass.json" --plot "$out/mass.png"
payloadctl estimate-length "$out/flight.parquet" --profile "$profile" --method regression \
    --mass-estimate "$out/mass.json" --true-length 1.0 -o "$out/length.json" --plot "$out/length.png"

step "black box: exhaustive DMDc search, honest protocol (test window before training), elbow pick"
payloadctl search "$out/smooth.parquet" --method dmdc --delays 2:30 --rank 2:40 \
    --train-seconds 30,60,90,120 --select elbow -o "$out/search.parquet" --model "$out/model.json" \
    --plot "$out/search.png"

step "predict: 10 rollouts of 20 s on the held-out test window, black box and white box"
payloadctl predict "$out/model.json" "$out/smooth.parquet" -o "$out/prediction.parquet" --plot "$out/prediction.png"
payloadctl predict --whitebox --mass-estimate "$out/mass.json" --length-estimate "$out/length.json" \
    "$out/smooth.parquet" -o "$out/prediction-whitebox.parquet"

step "export the swing-damping MPC and fly it in closed loop against PID and ZV/ZVD input shaping (2-3 m/s steps)"
payloadctl export-mpc "$out/model.json" -o "$out/controller.json"
payloadctl simulate --payload single --length 1.0 --mass 0.2 --duration 80 --seed 7 --min-step 2 --max-step 3 \
    --controller "$out/controller.json" --compare pid,zv,zvd -o "$out/closed-loop.parquet"

printf '\nall outputs in %s/\n' "$out" >&2
