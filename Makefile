# The two commands of README.md. Both install whatever is missing first (scripts/setup.sh).
VENV  := .venv
STAMP := $(VENV)/.lbdrake-installed

.PHONY: demo test setup

$(STAMP): pyproject.toml scripts/setup.sh
	./scripts/setup.sh
	touch $(STAMP)

setup: $(STAMP)

# The blind-corner demo: seed 003 condition 3 with onboard sensing only, then connected.
demo: $(STAMP)
	$(VENV)/bin/lbdrake run diagrams/blind_corner.yaml --scenario condition_3 --set 'policy: onboard' --out out/demo/onboard
	$(VENV)/bin/lbdrake run diagrams/blind_corner.yaml --scenario condition_3 --set 'policy: connected' --out out/demo/connected

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q
