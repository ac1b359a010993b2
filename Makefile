# Two entry points that work on a fresh Debian machine with Python 3.11:
#   make demo   set up, then fit, evaluate and picture the demo table (a few minutes on 2 cores)
#   make test   set up, then run the whole test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-redsdf

.PHONY: setup demo test pieces bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@# Open3D needs libusb and libgomp at import time; install them where they are missing (needs root).
	@if ! ldconfig -p | grep -q 'libusb-1.0.so.0' || ! ldconfig -p | grep -q 'libgomp.so.1'; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 libgomp1; fi
	$(PYTHON) -m venv $(VENV)
	@# torch first, pinned: this is the CPU wheel; an unpinned torch would pull a multi-GB CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	touch $@

demo: $(STAMP)
	$(BIN)/redsdf fit table --out runs/table-minute --budget minute

# The suite runs in four pytest processes of about 100 tests each, two at a time (one per core; each one's output
# printed whole when it ends): in one process, a native crash (segmentation fault) came after about 320 tests, in
# whichever test ran then (twice in the whole-body tests, once in the scaling tests), while every file passes in a
# shorter run; its cause is not yet found. Until session 25 every environment a test or a cache let go kept its
# pybullet simulation connected (11 after tests/test_hri.py, test_wbc.py and test_contacts.py in one process; 5,
# those the caches hold, since BulletRobot disconnects when collected); whether that was the cause is not known.
TEST_FILES := $(sort $(wildcard tests/test_*.py))
# FIRST-LAST: the test files of each process, by position in TEST_FILES
TEST_PARTS := 1-9 10-18 19-27 28-999

test: pieces
	$(MAKE) --no-print-directory -j2 -O -k $(addprefix test-part-,$(TEST_PARTS))

test-part-%: $(STAMP)
	$(BIN)/python -m pytest -p no:cacheprovider --durations=8 $(wordlist $(firstword $(subst -, ,$*)),$(lastword $(subst -, ,$*)),$(TEST_FILES))

# The simulations collide TIAGo++ and the human as convex pieces that CoACD cuts on first use (4 min 20 s from an
# empty cache on the two cores, beside two other jobs; then cached in ~/.cache/redsdf): cut them once here, each
# body's links in two halves on the two cores, rather than in several test processes at once.
PIECES_JOBS := pieces-tiago-0 pieces-tiago-1 pieces-human-0 pieces-human-1
.PHONY: $(PIECES_JOBS)

pieces: $(STAMP)
	$(MAKE) --no-print-directory -j2 $(PIECES_JOBS)

# pieces-BODY-K: the convex pieces of every second link of BODY, from link K
$(PIECES_JOBS): $(STAMP)
	$(BIN)/python -c "from redsdf.envs.bullet import convex_pieces; from redsdf.geometry.articulated import load_articulated; \
	[convex_pieces(link.parts) for link in load_articulated('$(word 2,$(subst -, ,$@))').links[$(word 3,$(subst -, ,$@))::2]]"

bench: $(STAMP)
	mkdir -p runs
	$(BIN)/python benchmarks/bench_exact.py
	$(BIN)/python benchmarks/bench_generate.py --json runs/bench_generate.json
	$(BIN)/python benchmarks/bench_control_step.py --json runs/bench_control_step.json
	$(BIN)/python benchmarks/bench_mirror.py --json runs/bench_mirror.json

clean:
	rm -rf $(VENV) runs
