"""``python -m skills.sweep``: Sweep placing-policy training on Ray Tune
(kept as a command; the code is :mod:`skills.placing.sweep`)."""

from __future__ import annotations

from skills.placing.sweep import main

if __name__ == "__main__":
    raise SystemExit(main())
