"""Render an .rrd in rerun's own viewer, headless (software Vulkan is enough), and save a PNG.

    python tools/screenshot.py FILE.rrd OUT.png [--timeline step --at 1500]

The viewer runs offscreen at 1920x1080 with the recording's blueprint; `--timeline/--at` pause the
time cursor there first (without them it stays where the viewer puts it). Needs `rerun` on PATH
and a Vulkan driver (Debian: mesa-vulkan-drivers). A development tool, not part of the tests.
"""

from __future__ import annotations

import argparse
import time

from rerun.experimental import ViewerClient


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rrd")
    parser.add_argument("png")
    parser.add_argument("--timeline")
    parser.add_argument("--at", type=int, help="sequence number on --timeline")
    parser.add_argument("--port", type=int, default=9913)
    parser.add_argument("--settle", type=float, default=4.0, help="seconds to let the viewer load and draw")
    args = parser.parse_args()
    viewer = ViewerClient.spawn(headless=True, port=args.port, hide_welcome_screen=True)
    try:
        viewer.open(args.rrd)
        time.sleep(args.settle)
        if args.timeline is not None:
            viewer.set_time(args.timeline, sequence=args.at, play_state="paused")
            time.sleep(args.settle / 2)
        viewer.save_screenshot(args.png)
    finally:
        viewer.quit()


if __name__ == "__main__":
    main()
