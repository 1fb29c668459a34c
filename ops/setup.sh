#!/usr/bin/env bash
# Creates .venv in the checkout and installs eiknn-hil with its test tools.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
# torch first and pinned: 2.13.0 is a local CPU wheel; anything else pulls a multi-GB CUDA build
.venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e ".[test]"
# compile the numba kernels once, into the one cache every command uses (hil/numba_cache.py): the first `hil demo`
# must not spend its first seconds compiling
.venv/bin/python -m hil.service.warmup
