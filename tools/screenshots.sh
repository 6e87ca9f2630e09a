#!/usr/bin/env bash
# The README's pictures: a run of FSM 455 (5 states) and `make run`'s search, recorded and rendered in
# rerun's viewer. A development tool, not part of `make test`. Needs a Vulkan driver (Debian: apt-get
# install mesa-vulkan-drivers; XVFB=1 also needs xvfb). The search picture is of `make run`'s own
# recording (runs/demo/search.rrd; run `make run` first, ~3 minutes), on the view a user sees when
# they open it. Recordings are kept in runs/screenshots (delete them to record again).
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
[ -f runs/demo/search.rrd ] || { echo "run make run first: it writes runs/demo/search.rrd" >&2; exit 2; }

shot() {  # shot RRD PNG [TIMELINE AT]
    if [ "${XVFB:-0}" = 1 ]; then
        Xvfb :99 -screen 0 1920x1080x24 -extension Composite > /dev/null 2>&1 & local xvfb=$!
        sleep 2
        DISPLAY=:99 WGPU_BACKEND=vulkan rerun --window-size 1900x1050 "$1" --screenshot-to "$2" > /dev/null 2>&1 || true
        kill "$xvfb"
        python -c "from PIL import Image; im = Image.open('$2'); im.thumbnail((1920, 1920)); im.save('$2')"
    else
        python tools/screenshot.py "$1" "$2" ${3:+--timeline "$3" --at "$4"} --settle "${SETTLE:-30}" 2> /dev/null
    fi
    # a palette PNG: the viewer's flat colours survive, the file shrinks to a few hundred KB
    python -c "from PIL import Image; Image.open('$2').convert('RGB').quantize(256).save('$2', optimize=True)"
    echo "$2: $(du -k "$2" | cut -f1) KB"
}

shot "$REC/run.rrd" "$OUT/run.png" step 1500
shot runs/demo/search.rrd "$OUT/search.png"  # no time given: where the viewer opens it (the search's end)
