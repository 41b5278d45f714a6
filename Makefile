# The two commands of the README: `make demo` (main job on the built-in default case) and
# `make test` (the test suite). Both first run tools/bootstrap.sh, which installs everything.
PY := /usr/bin/python3
OUT ?= out/demo

.PHONY: install demo test bench

install:
	bash tools/bootstrap.sh

demo: install
	$(PY) -P -m yade_fe2 demo --out $(OUT)  # -P: the installed package, not the source tree

test: install
	cd tests && OMP_NUM_THREADS=1 $(PY) -m pytest -q -c ../setup.cfg --rootdir=.. .

bench: install
	$(PY) validation/bench_cell.py
