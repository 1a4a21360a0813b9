# sg_stereo: set up the virtual environment, run the main job, run the tests.
#   make venv    .venv with the CPU build of torch first, then the package (editable) and its dev extras
#   make train   the main job: SG-GwcNet-g on a generated synthetic set, configs/synthetic_sg_gwcnet-g.yaml
#                (ARGS="--flag value ..." adds flags)
#   make test    the test suite (PYTEST_ARGS="-k resume" to select)

PYTHON ?= python3
VENV ?= .venv
TORCH_VERSION ?= 2.13.0
STAMP := $(VENV)/.sg_stereo_installed

.PHONY: venv train test clean-outputs

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install torch==$(TORCH_VERSION)
	$(VENV)/bin/pip install -e ".[dev]"
	touch $(STAMP)

train: $(STAMP)
	$(VENV)/bin/python scripts/train.py --config configs/synthetic_sg_gwcnet-g.yaml $(ARGS)

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q $(PYTEST_ARGS)

clean-outputs:
	rm -rf outputs/sg-gwcnet-g-synthetic .cache/synthetic
