VENV ?= .venv
PYTHON := $(VENV)/bin/python

.PHONY: install test lint format quickstart clean

install:
	bash scripts/install.sh

test:
	$(PYTHON) -m pytest tests

lint:
	$(PYTHON) -m flake8 projects tools tests configs
	$(PYTHON) -m isort --check-only --diff projects tools tests configs
	$(PYTHON) -m yapf --diff --recursive projects tools tests configs

format:
	$(PYTHON) -m isort projects tools tests configs
	$(PYTHON) -m yapf --in-place --recursive projects tools tests configs
