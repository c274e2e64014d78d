#!/usr/bin/env bash
# `make demo`: the whole pipeline on the shipped fixture (a ROS2 mcap bag of a synthetic room).
set -euo pipefail
OUT=${1:-demo-out}
RNBF=${RNBF:-.venv/bin/rnbf}
mkdir -p "$OUT"
echo "== rnbf info fixtures/scene_mcap"
$RNBF info fixtures/scene_mcap
echo "== rnbf ingest fixtures/scene_mcap $OUT/dataset"
$RNBF ingest fixtures/scene_mcap "$OUT/dataset" --force
