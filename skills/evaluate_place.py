"""``python -m skills.evaluate_place``: Evaluate a placing controller
(kept as a command; the code is :mod:`skills.placing.evaluate`)."""

from __future__ import annotations

from skills.placing.evaluate import main

if __name__ == "__main__":
    raise SystemExit(main())
