"""``python -m skills.ship_policy``: Ship a trained placing policy
(kept as a command; the code is :mod:`skills.placing.ship`)."""

from __future__ import annotations

from skills.placing.ship import main

if __name__ == "__main__":
    raise SystemExit(main())
