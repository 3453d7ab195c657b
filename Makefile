# The README's two commands: `make demo` and `make test`.  Both set up what they need.
PYTHON ?= python3
VENV ?= .venv
BIN = $(VENV)/bin

.PHONY: demo test bench debian-deps deb clean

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
