# optiloc — the verbs. Everything a target needs is installed by the target itself.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
NODE_STAMP := tests/node_modules/.installed
PORT    ?= /dev/ttyACM0
ADDR    ?= 1
BUS     ?= sim://

.PHONY: demo test lint firmware flash study bench venv clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev,plot,record]'
	touch $(STAMP)

$(NODE_STAMP): tests/package.json tests/package-lock.json
	cd tests && npm ci --no-audit --no-fund --silent
	touch $(NODE_STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m host.demo --bus '$(BUS)'

# one pytest worker per core (pytest-xdist); a file's tests stay together on one worker
test: $(STAMP) $(NODE_STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile tests

lint: $(STAMP)
	$(BIN)/ruff check .

firmware: $(STAMP)
	$(BIN)/python -m firmware.build --out build/firmware

flash: firmware
	$(BIN)/python -m firmware.flash --port '$(PORT)' --addr '$(ADDR)' --build build/firmware

study: $(STAMP)
	$(BIN)/host-sim study --plots out/study --json out/study/study.json

bench: $(STAMP) $(NODE_STAMP)
	$(BIN)/host-sim bench
	$(BIN)/python -m tests.bench.run_all

clean:
	rm -rf build out .pytest_cache .ruff_cache
