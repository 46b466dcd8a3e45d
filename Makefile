# Quick start (see README):  make demo   |   make test
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test test-fast lint docs setup clean reference-logs

# the runtime set (what the daemon needs; a vehicle gets only that, systemd/install.sh) and the
# plot extra (matplotlib), so the demo's run folder has its plot.png
$(BIN)/.installed-run: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[plot]'
	touch $@

# plus the test tools, the training extra (TensorFlow CPU: the training smoke test), the PSDK
# shim's video, the docs site's, and the terrain extra (laspy, lazrs: the survey tests)
$(BIN)/.installed: $(BIN)/.installed-run
	$(BIN)/pip install -q -e '.[test,train,psdk,docs,plot,terrain]'
	touch $@

setup: $(BIN)/.installed

demo: $(BIN)/.installed-run
	$(BIN)/touchdownd demo

lint: $(BIN)/.installed
	$(BIN)/ruff check touchdownd tests

# the documentation site (mkdocs.yml) into site/, as CI builds it: a broken link, anchor or nav
# entry fails it, and so does a generated page (docs/index.md, docs/configuration.md) gone stale
docs: $(BIN)/.installed
	$(BIN)/python -m touchdownd.docsgen --check
	$(BIN)/mkdocs build --strict -d site

# the full suite, closed-loop scenarios included (what CI runs); the fault campaign, which
# measures the daemon's tick rate under fuzz, runs after it by itself (on 2 cores a
# neighbouring test halves that rate)
test: lint
	$(MAKE) -C psdk test
	$(BIN)/pytest -n 2 -q -m "not alone"
	$(BIN)/pytest -q -m alone

# everything but the slow closed-loop scenarios
test-fast: lint
	$(MAKE) -C psdk test
	$(BIN)/pytest -n 2 -q -m "not slow and not alone"

# after an intended change of behaviour: fly the reference runs again (say so in the commit)
reference-logs: $(BIN)/.installed-run
	$(BIN)/touchdownd reference --regenerate

clean:
	rm -rf $(VENV) runs site .pytest_cache .ruff_cache
	$(MAKE) -C psdk clean
