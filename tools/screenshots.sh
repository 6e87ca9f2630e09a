#!/usr/bin/env bash
# The README's pictures: a run of FSM 455 (5 states) and a short search, recorded and rendered in
# rerun's viewer. A development tool, not part of `make test`. Needs a Vulkan driver (Debian: apt-get
# install mesa-vulkan-drivers; XVFB=1 also needs xvfb). Takes a few minutes (the search runs 200
# simulations of 1200 steps, from a race of random designs, every top-k slot given to a candidate the
# estimator sees, so that the estimate-vs-measured plot fills). Recordings are kept in runs/screenshots
# (delete them to record again).
#
#   tools/screenshots.sh [OUT_DIR]          # default docs/img
#
# By default the viewer renders headless (tools/screenshot.py), paused at a chosen step. XVFB=1 renders
# the ordinary window instead, on a virtual display (Xvfb needs -extension Composite, else the window
# stays black; GL fails there, Vulkan works), and saves it with --screenshot-to (at twice the size,
# the time cursor wherever playback is); the PNGs are then scaled down to 1920 px.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-docs/img}
REC=runs/screenshots
BIN=.venv/bin
export PATH="$PWD/$BIN:$PATH"
mkdir -p "$OUT" "$REC"

FSM455=$(head -1 tests/data/chocolate_foraging_elites.txt | sed 's/^--fsm-config [0-9]* *//')
[ -f "$REC/run.rrd" ] || pfsm simulate -m foraging --fsm "$FSM455" --runs 1 --rrd "$REC/run.rrd" > /dev/null
[ -f "$REC/search.rrd" ] || pfsm search --mission foraging --budget 200 --runs 5 --steps 1200 --top-k 3 \
    --invisible-slots 0 --neighbours 20 --test-runs 5 --workers 2 --seed 4 --out "$REC/search" \
    --rrd "$REC/search.rrd" > /dev/null
BUDGET=$(python -c "import json,sys; print(json.loads(open('$REC/search/events.jsonl').readlines()[-1])['budget_used'])")

shot() {  # shot RRD PNG TIMELINE AT
    if [ "${XVFB:-0}" = 1 ]; then
        Xvfb :99 -screen 0 1920x1080x24 -extension Composite > /dev/null 2>&1 & local xvfb=$!
        sleep 2
        DISPLAY=:99 WGPU_BACKEND=vulkan rerun --window-size 1900x1050 "$1" --screenshot-to "$2" > /dev/null 2>&1 || true
        kill "$xvfb"
        python -c "from PIL import Image; im = Image.open('$2'); im.thumbnail((1920, 1920)); im.save('$2')"
    else
        python tools/screenshot.py "$1" "$2" --timeline "$3" --at "$4" 2> /dev/null
    fi
    # a palette PNG: the viewer's flat colours survive, the file shrinks to a few hundred KB
    python -c "from PIL import Image; Image.open('$2').convert('RGB').quantize(256).save('$2', optimize=True)"
    echo "$2: $(du -k "$2" | cut -f1) KB"
}

shot "$REC/run.rrd" "$OUT/run.png" step 1500
shot "$REC/search.rrd" "$OUT/search.png" simulations "$BUDGET"
