# payloadctl: reproducible analyses. `make example` runs the main job on the bundled example.
PAYLOADCTL ?= payloadctl
OUT ?= out

.PHONY: example example-log test fixtures benchmarks clean honest-table search-table

example:
	bash examples/run.sh $(OUT)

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
