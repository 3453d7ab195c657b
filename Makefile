# The README's two commands: `make demo` and `make test`.  Both set up what they need.
PYTHON ?= python3
VENV ?= .venv
BIN = $(VENV)/bin

.PHONY: demo test bench debian-deps clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $@

demo: $(BIN)/.installed
	$(BIN)/trinav demo

test: $(BIN)/.installed
	$(BIN)/python -m pytest -q

bench: $(BIN)/.installed
	$(BIN)/python bench/bench.py

# Debian packages some tests use (gpsd as a real NMEA client, socat for pty pairs,
# gpsd-clients' gpsdecode for the benchmark); tests that need them skip without them.
debian-deps:
	apt-get update -qq
	DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends gpsd gpsd-clients socat

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
