# sg_stereo: set up the virtual environment, run the main job, run the tests.
#   make venv    .venv with the CPU build of torch first, then the package (editable) and its dev extras
#   make train   the main job: SG-GwcNet-g on a generated synthetic set, configs/synthetic_sg_gwcnet-g.yaml
#                (ARGS="--flag value ..." adds flags)
#   make test    the test suite (PYTEST_ARGS="-k resume" to select); installs chromium + chromium-driver for the
#                browser test first when missing and it can (root, apt-get), else says that test will skip

PYTHON ?= python3
VENV ?= .venv
TORCH_VERSION ?= 2.13.0
STAMP := $(VENV)/.sg_stereo_installed

.PHONY: venv train test browser clean-outputs

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install torch==$(TORCH_VERSION)
	$(VENV)/bin/pip install -e ".[dev]"
	touch $(STAMP)

train: $(STAMP)
	$(VENV)/bin/python scripts/train.py --config configs/synthetic_sg_gwcnet-g.yaml $(ARGS)

# tests/test_demo.py drives the Gradio demo in headless Chromium: Debian's chromium + chromium-driver are
# installed here when missing and possible (root with apt-get); otherwise one line says that test will skip.
browser:
	@if ! command -v chromedriver >/dev/null 2>&1 && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing chromium and chromium-driver (apt-get) for the browser test tests/test_demo.py"; \
	    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver; } \
	        >/dev/null 2>&1 || echo "warning: apt-get could not install chromium and chromium-driver"; \
	fi
	@command -v chromedriver >/dev/null 2>&1 || echo "note: tests/test_demo.py (the browser demo) will be SKIPPED: \
	no chromedriver on PATH; install Debian's chromium and chromium-driver (apt-get install chromium chromium-driver) to run it"

test: $(STAMP) browser
	$(VENV)/bin/python -m pytest -q $(PYTEST_ARGS)

clean-outputs:
	rm -rf outputs/sg-gwcnet-g-synthetic .cache/synthetic
