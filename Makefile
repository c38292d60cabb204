# payloadctl: reproducible analyses. `make example` runs the main job on the bundled example.
PAYLOADCTL ?= payloadctl
OUT ?= out

.PHONY: example test fixtures benchmarks clean

example:
	bash examples/run.sh $(OUT)

test:
	python -m pytest -q

fixtures:
	bash fixtures/make.sh

benchmarks:
	for b in benchmarks/bench_*.py; do python $$b || exit 1; done

clean:
	rm -rf $(OUT)

# honest (out-of-sample) against thesis-protocol NMAE on the real flights in ../shared (MODELS)
honest-table:
	python benchmarks/honest_vs_thesis.py

# best and elbow picks of search on the real flights in ../shared (SEARCH)
search-table:
	python benchmarks/bench_search.py --real-flights
