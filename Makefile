# The README's two commands: `make demo` and `make test`.  Both set up what they need.
# `make lint` (ruff, strict mypy) runs in CI beside `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN = $(VENV)/bin

.PHONY: demo test lint bench debian-deps deb clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $@

demo: $(BIN)/.installed
	$(BIN)/trinav demo

test: $(BIN)/.installed
	$(BIN)/python -m pytest -q

# mypy sees the package as it is imported: trinav/ (daemon/) and trinav/drivers/ (drivers/),
# as symlinks, so the findings name trinav's modules and the lines of the files in git
TYPECHECK = build/typecheck
$(BIN)/.lint: pyproject.toml $(BIN)/.installed
	$(BIN)/pip install -q -e '.[lint]'
	touch $@

lint: $(BIN)/.lint
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	rm -rf $(TYPECHECK) && mkdir -p $(TYPECHECK)/trinav
	for f in daemon/*.py daemon/core daemon/service daemon/tools; do ln -s ../../../$$f $(TYPECHECK)/trinav/; done
	ln -s ../../../drivers $(TYPECHECK)/trinav/drivers
	cd $(TYPECHECK) && ../../$(BIN)/mypy --config-file ../../pyproject.toml -p trinav

bench: $(BIN)/.installed
	$(BIN)/python bench/bench.py

# Debian packages some tests use (gpsd as a real NMEA client, socat for pty pairs,
# gpsd-clients' gpsdecode for the benchmark); tests that need them skip without them.
debian-deps:
	apt-get update -qq
	DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends gpsd gpsd-clients socat

# `make deb`: the Debian package (debian/), built by dpkg-buildpackage in a copy of the files
# git knows (tracked, or new and not ignored), so the checkout stays clean.  Needs Debian's
# debhelper and dh-virtualenv; pip fetches the dependencies from PyPI.  The .deb lands in DEB_OUT.
DEB_BUILD ?= build/deb
DEB_OUT ?= .
deb:
	rm -rf $(DEB_BUILD)
	mkdir -p $(DEB_BUILD)/src
	git ls-files -z --cached --others --exclude-standard \
		| tar --null -T - --ignore-failed-read -cf - | tar -xf - -C $(DEB_BUILD)/src
	cd $(DEB_BUILD)/src && dpkg-buildpackage --build=binary --no-sign
	mv $(DEB_BUILD)/trinav_*.deb $(DEB_OUT)/

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
