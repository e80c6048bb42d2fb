#!/usr/bin/env bash
# The main job on the embedded default scene: generate it, inspect it (and, as the pipeline grows,
# build its map, search it, evaluate), then print where the outputs went.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${POMP_DEMO_DIR:-out/demo}
SCENE="$OUT/Home_901_1"
mkdir -p "$OUT"
if [ ! -f "$SCENE/annotations.json" ]; then
  .venv/bin/pomp-make-scene "$SCENE" --preset easy --seed 0
fi
.venv/bin/pomp-data inspect "$SCENE"
