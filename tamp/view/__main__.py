"""Command line: show a plan, a build report or a replay file in the browser.

    python -m tamp.view PLAN_OR_REPORT [--screenshot PNG] [--step K] [--html OUT.html] [--port P] [--host H]

Without ``--screenshot`` or ``--html`` it serves the viewer until Ctrl-C
(open the URL it prints); with ``--screenshot`` it renders the scene in a
headless Chromium, writes the PNG and exits; with ``--html`` it writes a
self-contained page that plays the build back offline
(:mod:`tamp.view.html`) and exits.  A bad file or flag is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from tamp.errors import SpecError, TampError
from tamp.view.browser import Browser
from tamp.view.data import load
from tamp.view.html import write_replay_html
from tamp.view.scene import open_viewer


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tamp.view", description=__doc__.split("\n\n")[0])
    parser.add_argument("file", type=Path, metavar="PLAN_OR_REPORT",
                        help="plan.json (tamp.build --plan-only), a build report or a replay file")  # fmt: skip
    parser.add_argument("--screenshot", type=Path, metavar="PNG", help="render a PNG in headless Chromium and exit")
    parser.add_argument("--html", type=Path, metavar="OUT.html",
                        help="write a self-contained page that plays the build back offline, and exit")  # fmt: skip
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="--html: the arm's motions at X times real time (default 1)")  # fmt: skip
    parser.add_argument("--step", type=int, metavar="K", help="show the scene after step K (default: the last)")
    parser.add_argument("--port", type=int, default=8080, help="port to serve on (the next free one if taken)")
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (default: loopback only)")
    parser.add_argument("--size", default="1280x800", metavar="WxH", help="screenshot size in pixels")
    return parser


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise SpecError(f"--size {text}: give WIDTHxHEIGHT in pixels, such as 1280x800") from None
    if not (200 <= w <= 4096 and 200 <= h <= 4096):
        raise SpecError(f"--size {text}: each side must be between 200 and 4096 pixels")
    return w, h


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.port <= 65535:
        raise SpecError(f"--port {args.port}: give a port between 1 and 65535")
    size = _size(args.size)
    shot = args.screenshot
    for flag, path, suffixes in (("--screenshot", shot, (".png",)), ("--html", args.html, (".html", ".htm"))):
        if path is None:
            continue
        if path.suffix.lower() not in suffixes:
            raise SpecError(f"{flag} {path}: give a file name ending in {suffixes[0]}")
        if not path.parent.is_dir() or not os.access(path.parent, os.W_OK):
            raise SpecError(f"{flag} {path}: cannot write in {path.parent}; choose another path")
    if shot is not None and args.html is not None:
        raise SpecError("--screenshot and --html: give one of them")
    if not 0.1 <= args.speed <= 20:
        raise SpecError(f"--speed {args.speed}: give a factor between 0.1 and 20")
    data = load(args.file)
    if args.html is not None:
        write_replay_html(data, args.html, speed=args.speed)
        print(f"wrote {args.html} ({data.summary()}; open it in a browser, no server needed)")
        return 0
    n = len(data.order)
    if args.step is not None and not 0 <= args.step <= n:
        raise SpecError(f"--step {args.step}: {args.file} has {n} steps; give 0 to {n}")
    server, scene = open_viewer(data, port=args.port, host=args.host)
    try:
        scene.show(n if args.step is None else args.step)
        url = f"http://{'127.0.0.1' if args.host in ('0.0.0.0', '::') else args.host}:{server.get_port()}"
        if shot is None:
            print(f"{data.summary()}\nviewer at {url} (Ctrl-C to stop)", flush=True)
            while True:
                time.sleep(3600)
        with Browser(url, width=size[0], height=size[1]) as browser:
            png = browser.settled_png()
        tmp = shot.with_name(shot.name + ".tmp")
        tmp.write_bytes(png)
        tmp.replace(shot)
        print(f"wrote {shot}")
        return 0
    finally:
        scene.close()
        server.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (``tamp-view``); returns the exit status: 0 done, 2 a bad file or flag, 130 Ctrl-C."""
    args = make_parser().parse_args(argv)
    try:
        return run(args)
    except KeyboardInterrupt:
        return 130
    except TampError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
