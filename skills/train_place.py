"""``python -m skills.train_place``: Train a placing policy
(kept as a command; the code is :mod:`skills.placing.train`)."""

from __future__ import annotations

from skills.placing.train import main

if __name__ == "__main__":
    raise SystemExit(main())
