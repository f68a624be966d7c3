#!/usr/bin/env bash
# Set up a virtual environment and segment the bundled example scan.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip
# the CPU build first, so pip never pulls a CUDA build (TORCH_INDEX: an index that serves it, e.g.
# https://download.pytorch.org/whl/cpu where the default index has only the CUDA build)
python -m pip install -q torch==2.13.0 ${TORCH_INDEX:+--index-url "$TORCH_INDEX"}
python -m pip install -q -e .
lrgseg segment examples/sample_tabletop.ply -o examples/sample_tabletop.lrgseg.ply --force
lrgseg info examples/sample_tabletop.lrgseg.ply
