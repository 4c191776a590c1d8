"""Every console script the package declares exists and answers --help (issue 20)."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def test_every_user_command_has_a_console_script() -> None:
    expected = {"tamp-build", "tamp-calibrate", "tamp-ursim", "tamp-train-place", "tamp-evaluate-place",
                "tamp-ship-policy"}  # fmt: skip
    assert expected <= set(SCRIPTS)


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_console_script_help(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    module, _, func = SCRIPTS[name].partition(":")
    main = getattr(importlib.import_module(module), func)
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage:") and len(out.splitlines()) > 2
