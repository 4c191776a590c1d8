"""The viewer during a build: ``python -m tamp.build ... --view`` (live) and ``--record`` (a replay file).

:class:`LiveSession` is what the build command holds for the length of a
build: its :attr:`LiveSession.on_event` goes into ``BuildOptions.on_event``;
with ``view`` it serves the scene and redraws it after every event (the
slider follows the block in progress, the arm stands where the trajectory
about to run ends); with ``record`` it writes the replay file when the build
ends, stopped or not.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from tamp.pipeline import BuildEvent
from tamp.structure import Structure
from tamp.view.data import Tracker
from tamp.view.scene import open_viewer


def replay_path(report: Path) -> Path:
    """The replay file next to a report: ``NAME.replay.json`` for ``NAME.json`` (what ``tamp.view`` looks for)."""
    report = Path(report)
    return report.with_name(report.stem + ".replay.json")


class LiveSession:
    """Gathers a build (``on_event``); serves it live when ``view``; writes it to ``record`` at :meth:`close`."""

    def __init__(self, structure: Structure, *, view: bool = False, record: Path | None = None, port: int = 8080,
                 host: str = "127.0.0.1", wait_at_end: bool | None = None) -> None:  # fmt: skip
        self.tracker = Tracker(structure)
        self.record = record
        self.server: Any = None
        self.scene: Any = None
        self.url = ""
        self.wait_at_end = sys.stdin.isatty() if wait_at_end is None else wait_at_end
        if view:
            self.server, self.scene = open_viewer(self.tracker.data, port=port, host=host)
            self.tracker.on_change = self.scene.refresh
            self.url = f"http://{host}:{self.server.get_port()}"
            print(f"viewer at {self.url}", flush=True)

    @property
    def active(self) -> bool:
        return self.server is not None or self.record is not None

    def on_event(self, ev: BuildEvent) -> None:
        """The ``BuildOptions.on_event`` callback.  A viewer's own fault never stops the build."""
        try:
            self.tracker(ev)
        except Exception as exc:  # noqa: BLE001 - the arm is moving: tell, do not raise into the build
            print(f"warning: viewer: {type(exc).__name__}: {exc}", file=sys.stderr)

    def close(self) -> None:
        """Write the replay (where recording); keep serving until Ctrl-C at a terminal (where viewing); stop."""
        try:
            if self.record is not None:
                self.tracker.data.write_replay(self.record)
                print(f"wrote {self.record} (python -m tamp.view {self.record})")
            if self.server is not None and self.wait_at_end:
                print(f"build over; the viewer stays at {self.url} until Ctrl-C", flush=True)
                try:
                    while True:
                        time.sleep(3600)
                except KeyboardInterrupt:
                    pass
        finally:
            if self.scene is not None:
                self.scene.close()
            if self.server is not None:
                self.server.stop()
