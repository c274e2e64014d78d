#!/usr/bin/env bash
# `make demo`: the whole pipeline on the shipped fixture (a ROS2 mcap bag of a synthetic room):
# inspect, ingest, train (small network, every frame), export a mesh, slices and an animation,
# and replay the CBF-QP safety filter along the recorded path.
set -euo pipefail
OUT=${1:-demo-out}
RNBF=${RNBF:-.venv/bin/rnbf}
PY=${PY:-.venv/bin/python}
mkdir -p "$OUT"
echo "== rnbf info fixtures/scene_mcap"
$RNBF info fixtures/scene_mcap
echo "== rnbf ingest"
$RNBF ingest fixtures/scene_mcap "$OUT/dataset" --force
echo "== rnbf train (a small 3 x 64 network, every frame, ~1 min on 2 cores)"
$RNBF train "$OUT/dataset" --out "$OUT/run" --force --clock every-frame --snapshot-every 1 \
  --set model.hidden_layers=3 --set model.hidden_dim=64 --set model.concat_layer=1 \
  --set sampling.rays_per_frame=100 --set optim.lr=0.0013
echo "== rnbf export-mesh"
$RNBF export-mesh "$OUT/run" --resolution 0.03 --crop-observed 0.15 --color images --out "$OUT/mesh.ply" --force
echo "== rnbf export-slice"
$RNBF export-slice "$OUT/run" --above-floor 0.3 --quiver --out "$OUT/slices" --force
$RNBF export-slice "$OUT/run" --above-floor 0.3 --every 1 --animation build.gif --out "$OUT/series" --force
echo "== rnbf cbf-check (the fixture's camera moves at up to 3 m/s: wider input bounds than the paper's robot)"
$RNBF cbf-check "$OUT/run" --gt fixtures/scene_mesh.ply --v-range "-0.5 4" --w-range "-10 10" --out "$OUT/cbf-check" --force
if $PY -c "import rerun" >/dev/null 2>&1; then
  echo "== rnbf view (a Rerun recording of the run and its cbf-check)"
  $RNBF view "$OUT/run" --check "$OUT/cbf-check" --force
else
  echo "== rnbf view skipped: rerun-sdk is an optional extra (make setup EXTRAS=view)"
fi
echo "== a picture of the mesh"
$PY scripts/render_mesh_png.py "$OUT/mesh.ply" "$OUT/mesh.png"
echo "demo outputs in $OUT/: dataset/, run/ (with run.rrd when rerun-sdk is installed), mesh.ply, mesh.png, slices/, series/build.gif, cbf-check/"
