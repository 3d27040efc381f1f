# The two set-up commands of the README. Both create .venv when it is missing, so they work on a
# clean clone of a fresh machine.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: demo test lint bench weights clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# Stamp files make re-runs cheap; they are rebuilt whenever pyproject.toml changes.
$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install -q -e .
	touch $@

$(VENV)/.installed-test: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@ $(VENV)/.installed

demo: $(VENV)/.installed
	$(BIN)/monodiff9d demo --out demo_output

# The release weights in weights/ (see weights/README.md): the synthetic-trained depth network and segmenter,
# trained by the project's own commands from the recorded configs and seeds: the release set (4000 frames, about 7 min
# to generate with 2 workers), the 6000-step depth recipe (93 min on one core) and the segmenter on the same set
# (56 min); about 2.6 h in all. The pose model (configs/release_pose.yaml) is not part of it yet.
weights: $(VENV)/.installed
	$(BIN)/monodiff9d synth --out data/release --scenes 1000 --frames 4 --split train --seed 100 --workers 2
	$(BIN)/monodiff9d synth --out data/release --scenes 25 --frames 4 --split val --seed 101 --workers 2
	$(BIN)/monodiff9d train-depth --config configs/depth.yaml
	$(BIN)/monodiff9d train-segmenter --config configs/segmenter.yaml
	mkdir -p weights
	cp runs/depth/depth_net.pt weights/depth_net.pt.tmp && mv weights/depth_net.pt.tmp weights/depth_net.pt
	cp runs/segmenter/segmenter.pt weights/segmenter.pt.tmp && mv weights/segmenter.pt.tmp weights/segmenter.pt

test: $(VENV)/.installed-test
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/python -m pytest

lint: $(VENV)/.installed-test
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

bench: $(VENV)/.installed-test
	$(BIN)/python benchmarks/evaluator.py

clean:
	rm -rf $(VENV) demo_output .pytest_cache .ruff_cache
