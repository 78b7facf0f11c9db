VENV ?= .venv
PYTHON := $(VENV)/bin/python

.PHONY: install test lint format demo quickstart clean

install:
	bash scripts/install.sh

test:
	$(PYTHON) -m pytest tests

# demo: the released model (checkpoints/) on a freshly rendered synthetic
# split of an unseen seed: tools/test.py metrics and tools/demo.py pictures
demo:
	PYTHON=$(PYTHON) bash scripts/demo.sh

lint:
	$(PYTHON) -m flake8 projects tools tests configs
	$(PYTHON) -m isort --check-only --diff projects tools tests configs
	$(PYTHON) -m yapf --diff --recursive projects tools tests configs

format:
	$(PYTHON) -m isort projects tools tests configs
	$(PYTHON) -m yapf --in-place --recursive projects tools tests configs

# quickstart: render a small synthetic KITTI-format tree, convert it, train
# the tiny config on this machine (CPU), evaluate the last checkpoint with
# KittiMetric and the depth metric. Sizes can be overridden, e.g.
# `make quickstart QUICKSTART_EPOCHS=4`.
QUICKSTART_DATA ?= data/synthetic_kitti_quickstart
QUICKSTART_WORK_DIR ?= work_dirs/quickstart
QUICKSTART_CONFIG ?= configs/dfm/dfm_tiny_1xb2-24e_synthetic.py
QUICKSTART_TRAIN ?= 64
QUICKSTART_VAL ?= 16
QUICKSTART_EPOCHS ?= 2
QUICKSTART_SCALE ?= 0.5
QUICKSTART_DATA_OPTIONS = \
	train_dataloader.dataset.data_root=$(QUICKSTART_DATA)/ \
	val_dataloader.dataset.data_root=$(QUICKSTART_DATA)/ \
	test_dataloader.dataset.data_root=$(QUICKSTART_DATA)/ \
	val_evaluator.0.ann_file=$(QUICKSTART_DATA)/kitti_infos_val.pkl \
	test_evaluator.0.ann_file=$(QUICKSTART_DATA)/kitti_infos_val.pkl

quickstart:
	@start=$$(date +%s); set -e; \
	$(PYTHON) tools/make_synthetic_kitti.py --out-dir $(QUICKSTART_DATA) \
		--num-train $(QUICKSTART_TRAIN) --num-val $(QUICKSTART_VAL) \
		--image-scale $(QUICKSTART_SCALE) --max-object-depth 25 --overwrite; \
	$(PYTHON) tools/create_data.py kitti --root-path $(QUICKSTART_DATA) \
		--no-progress; \
	$(PYTHON) tools/train.py $(QUICKSTART_CONFIG) \
		--work-dir $(QUICKSTART_WORK_DIR) --cfg-options \
		$(QUICKSTART_DATA_OPTIONS) train_cfg.max_epochs=$(QUICKSTART_EPOCHS) \
		train_cfg.val_begin=$$(($(QUICKSTART_EPOCHS) + 1)); \
	$(PYTHON) tools/test.py $(QUICKSTART_CONFIG) \
		$(QUICKSTART_WORK_DIR)/epoch_$(QUICKSTART_EPOCHS).pth \
		--work-dir $(QUICKSTART_WORK_DIR)/test \
		--cfg-options $(QUICKSTART_DATA_OPTIONS); \
	echo; \
	echo "quickstart done in $$(( $$(date +%s) - start )) s"; \
	echo "data:        $(QUICKSTART_DATA)"; \
	echo "checkpoint:  $(QUICKSTART_WORK_DIR)/epoch_$(QUICKSTART_EPOCHS).pth"; \
	echo "train log:   $$(ls -d $(QUICKSTART_WORK_DIR)/2*/ | tail -n 1)"; \
	echo "metrics:     $$(ls $(QUICKSTART_WORK_DIR)/test/2*/2*.json | tail -n 1)"; \
	echo "test log:    $$(ls $(QUICKSTART_WORK_DIR)/test/2*/2*.log | tail -n 1)"
