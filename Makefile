# payloadctl: reproducible analyses. `make example` runs the main job on the bundled example.
PAYLOADCTL ?= payloadctl
OUT ?= out

.PHONY: example example-steps report example-log test fixtures benchmarks clean honest-table search-table

# the bundled example's report: every stage below as a file, then the page at out/report.html
example: report
	cp $(R)/report.html $(OUT)/report.html

# the same flight stage by stage with the tour's own settings (examples/run.sh)
example-steps:
	bash examples/run.sh $(OUT)

# ---- `make report FLIGHT=path/to/log.ulg PROFILE=vehicle.toml NOLOAD=noload.ulg [KNOWN_MASS=kg]` ----------
# `payloadctl report`'s chain as file targets in $(OUT)/<flight>/, each stage the single command the
# page lists (run in that folder), so a changed input reruns only what depends on it; the last step
# (report --reuse) keeps every artefact newer than its inputs and adds the swing estimate, the ARX
# baseline, report.json and report.html.
FLIGHT ?= examples/flight-l1.0-mp0.2.ulg
PROFILE ?= examples/honeybee.toml
NOLOAD ?= fixtures/noload.ulg
KNOWN_MASS ?= $(if $(filter examples/flight-l1.0-mp0.2.ulg,$(FLIGHT)),0.2,)
R := $(OUT)/$(basename $(notdir $(FLIGHT)))
RUN = cd $(R) && $(PAYLOADCTL)
LOG := $(abspath $(FLIGHT))
VEHICLE := $(abspath $(PROFILE))
# a number from a JSON artefact in $(R), as the report formats it: $(call field,length.json,cable_length_m)
field = $$(python3 -c 'import json, sys; print(format(json.load(open(sys.argv[1]))[sys.argv[2]], ".4f"))' $(1) $(2))
# the model's rollout starts [s], kept in prediction.parquet, for the white box's rollouts
STARTS = $$(python3 -c 'import json, pyarrow.parquet as pq; m = json.loads(pq.read_schema("prediction.parquet").metadata[b"payloadctl"]); print(",".join(format(s, "g") for s in m["starts_s"]))')

report: $(R)/report.html

$(R):
	mkdir -p $@

$(R)/flight.parquet: $(FLIGHT) $(PROFILE) | $(R)
	$(RUN) ingest $(LOG) --profile $(VEHICLE) --segment auto -o flight.parquet

$(R)/noload.parquet: $(NOLOAD) $(PROFILE) | $(R)
	$(RUN) ingest $(abspath $(NOLOAD)) --profile $(VEHICLE) --segment auto -o noload.parquet

$(R)/mass.json: $(R)/flight.parquet $(R)/noload.parquet $(PROFILE)
	$(RUN) estimate-mass flight.parquet --profile $(VEHICLE) --reference noload.parquet $(if $(KNOWN_MASS),--true-mass $(KNOWN_MASS),) -o mass.json

$(R)/smooth.parquet: $(R)/flight.parquet
	$(RUN) smooth flight.parquet -o smooth.parquet

$(R)/length.json: $(R)/flight.parquet $(R)/mass.json $(PROFILE)
	$(RUN) estimate-length flight.parquet --profile $(VEHICLE) --mass-estimate mass.json -o length.json

$(R)/search.parquet $(R)/model.json &: $(R)/smooth.parquet
	$(RUN) search smooth.parquet --method dmdc -o search.parquet --model model.json

$(R)/prediction.parquet: $(R)/model.json $(R)/smooth.parquet
	$(RUN) predict model.json smooth.parquet -o prediction.parquet

$(R)/prediction-whitebox.parquet: $(R)/mass.json $(R)/length.json $(R)/smooth.parquet $(R)/prediction.parquet
	$(RUN) predict --whitebox --mass-estimate mass.json --length-estimate length.json --start-seconds $(STARTS) smooth.parquet -o prediction-whitebox.parquet

$(R)/controller.json: $(R)/model.json $(R)/mass.json $(R)/length.json
	$(RUN) export-mpc model.json --mass-estimate mass.json --length-estimate length.json -o controller.json

$(R)/shaper.json: $(R)/controller.json $(PROFILE)
	$(RUN) export-shaper --from controller.json --profile $(VEHICLE) -o shaper.json

PLANT = --payload single --length $(call field,length.json,cable_length_m) --mass $(call field,mass.json,payload_mass_kg) \
    --vehicle-mass $(call field,mass.json,vehicle_mass_kg)

$(R)/closed-loop.parquet $(R)/closed-loop.json &: $(R)/controller.json $(R)/mass.json $(R)/length.json $(PROFILE)
	$(RUN) simulate $(PLANT) --duration 40 --seed 7 --min-step 2 --max-step 3 --controller controller.json --compare pid,zv,zvd --profile $(VEHICLE) -o closed-loop.parquet --json > closed-loop.json

$(R)/disturbance.parquet $(R)/disturbance.json &: $(R)/controller.json $(R)/mass.json $(R)/length.json $(PROFILE)
	$(RUN) simulate $(PLANT) --scenario disturbance --controller controller.json --compare pid,zv,zvd --profile $(VEHICLE) -o disturbance.parquet --json > disturbance.json

# the swing-vs-rise curve: the MPC with --reference-accel A (0.4, 1.6 m/s^2; 0.8 is controller.json) flown on the same steps
CURVE_ACCELS := 0.4 1.6

$(R)/controller-accel%.json: $(R)/model.json $(R)/mass.json $(R)/length.json
	$(RUN) export-mpc model.json --mass-estimate mass.json --length-estimate length.json --reference-accel $* -o controller-accel$*.json

$(R)/closed-loop-accel%.parquet $(R)/closed-loop-accel%.json: $(R)/controller-accel%.json $(R)/closed-loop.parquet $(PROFILE)
	$(RUN) simulate $(PLANT) --duration 40 --seed 7 --min-step 2 --max-step 3 --controller controller-accel$*.json --profile $(VEHICLE) -o closed-loop-accel$*.parquet --json > closed-loop-accel$*.json

$(R)/report.html: $(R)/prediction-whitebox.parquet $(R)/shaper.json $(R)/closed-loop.parquet $(R)/disturbance.parquet \
    $(foreach a,$(CURVE_ACCELS),$(R)/controller-accel$(a).json $(R)/closed-loop-accel$(a).parquet)
	$(PAYLOADCTL) report $(FLIGHT) --profile $(PROFILE) --reference $(NOLOAD) $(if $(KNOWN_MASS),--known-mass $(KNOWN_MASS),) -o $(OUT) --reuse

.DELETE_ON_ERROR:

test:
	python -m pytest -q

fixtures:
	bash fixtures/make.sh

# the bundled example flight (bit for bit)
example-log:
	$(PAYLOADCTL) simulate --payload single --length 1.0 --mass 0.2 --wind 0.5 --duration 200 --seed 7 \
	    --log-rate 50 --profile examples/honeybee.toml -o examples/flight-l1.0-mp0.2.ulg

benchmarks:
	for b in benchmarks/bench_*.py; do python $$b || exit 1; done

clean:
	rm -rf $(OUT)

# honest (out-of-sample) against thesis-protocol NMAE on the real flights in ../shared
honest-table:
	python benchmarks/honest_vs_thesis.py

# best and elbow picks of search on the real flights in ../shared
search-table:
	python benchmarks/bench_search.py --real-flights
