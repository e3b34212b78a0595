# Two commands for a fresh machine (each sets up .venv itself):
#   make demo   - the main job on the embedded default: closed-loop episodes across the five regimes,
#                 guard and shield on as `asciivla deploy` runs them (`asciivla demo --no-shield --no-guard`: the raw controller)
#   make test   - the test suite
VENV := .venv
STAMP := $(VENV)/.asciivla-stamp

$(STAMP): pyproject.toml constraints.txt scripts/setup_venv.sh
	bash scripts/setup_venv.sh

.PHONY: setup demo test bench clean
setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/asciivla demo

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) runs .pytest_cache
