# The two commands of the README. Both set up the machine first (scripts/setup.sh is idempotent).
.PHONY: setup demo test bench viewer-check

setup:
	bash scripts/setup.sh

demo: setup
	bash scripts/demo.sh

test: setup
	.venv/bin/python -m pytest -n 2 -q

# The bench extra brings pomdp-py, the planner benchmark's comparison. Headline ratios first
# (benchmarks/run_all.py); `make bench BENCH_ARGS=--hd` adds the 1920x1080 build.
bench: setup
	.venv/bin/python -m pip install -q -e ".[dev,bench]"
	.venv/bin/python benchmarks/run_all.py $(BENCH_ARGS)

# What a person sees: each demo recording served by Rerun's web viewer, screenshotted by headless
# Chromium (installed here with apt-get if missing) into out/viewer_check/ and checked. Run
# `make demo` first; not part of CI.
viewer-check: setup
	@command -v chromium >/dev/null || { echo "viewer-check: installing chromium"; SUDO=""; [ "$$(id -u)" -ne 0 ] && SUDO="sudo"; \
	  $$SUDO apt-get update -qq && $$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }
	.venv/bin/python scripts/viewer_check.py
