"""The robot config is read strictly: hostile or broken YAML gives one line, and
values that relax a safety check need ``allow_unsafe: true`` (issue 19, part 4)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tamp.backends.ur10_config import MAX_CONFIG_BYTES, MAX_CONFIG_DEPTH, SAFE_RANGES, load_ur10_config
from tamp.errors import TampError


def write(tmp_path: Path, data: str | bytes) -> Path:
    p = tmp_path / "ur10.yaml"
    if isinstance(data, bytes):
        p.write_bytes(data)
    else:
        p.write_text(data, encoding="utf-8")
    return p


def one_line_error(path: Path, match: str, **kw) -> str:
    """Load ``path``, expecting a one-line TampError that names it and matches ``match``."""
    with pytest.raises(TampError, match=match) as info:
        load_ur10_config(path, env={}, **kw)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg
    return msg


# ----------------------------------------------------------------------------- syntax


def test_a_duplicate_key_names_file_line_and_key(tmp_path):
    p = write(tmp_path, "host: 10.0.0.1\nspeed_scaling: 0.3\nhost: 10.0.0.2\n")
    one_line_error(p, r"ur10.yaml:3: host: duplicate key \(first given on line 1\)")


def test_a_duplicate_nested_key_is_refused(tmp_path):
    p = write(tmp_path, "gripper:\n  driver: none\n  port: 502\n  port: 503\n")
    one_line_error(p, r"ur10.yaml:4: port: duplicate key \(first given on line 3\)")


def test_an_alias_bomb_fails_fast(tmp_path):
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 10):
        prev, cur = chr(ord("a") + i - 1), chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [{', '.join(['*' + prev] * 9)}]")
    p = write(tmp_path, "\n".join(lines) + "\n")
    t0 = time.perf_counter()
    one_line_error(p, r"ur10.yaml:2: YAML alias \*a is not allowed")
    assert time.perf_counter() - t0 < 2.0


def test_a_single_alias_is_refused_too(tmp_path):
    p = write(tmp_path, "host: &h 10.0.0.1\ngripper:\n  host: *h\n")
    one_line_error(p, r"ur10.yaml:3: YAML alias \*h is not allowed")


def test_a_file_over_the_size_cap_is_refused(tmp_path):
    p = write(tmp_path, "# padding\n" * (MAX_CONFIG_BYTES // 10 + 1))
    one_line_error(p, r"larger than 64 KiB")


def test_non_utf8_bytes(tmp_path):
    p = write(tmp_path, b"host: 10.0.0.1\n# caf\xe9\n")
    one_line_error(p, r"ur10.yaml: not a UTF-8 text file \(byte 20\)")


def test_a_control_character_is_one_line(tmp_path):
    p = write(tmp_path, "host: 10.0.0.1\nspeed_scaling: 0.3\x00\n")
    one_line_error(p, r"ur10.yaml:2: not valid YAML \(character U\+0000 is not allowed\)")


@pytest.mark.parametrize(
    "text",
    ["a: " + "[" * 10000 + "]" * 10000 + "\n", "a: " + "{b: " * 10000 + "1" + "}" * 10000 + "\n"],
    ids=["lists", "mappings"],
)
def test_deep_nesting_10000_levels(tmp_path, text):
    t0 = time.perf_counter()
    one_line_error(write(tmp_path, text), rf"ur10.yaml:1: nested more than {MAX_CONFIG_DEPTH} levels deep")
    assert time.perf_counter() - t0 < 2.0


def test_unreadable_values_are_one_line(tmp_path):
    one_line_error(write(tmp_path, "host: 2024-13-45\n"), r"ur10.yaml: a value cannot be read")
    one_line_error(write(tmp_path, "frequency: " + "9" * 400 + "\n"), r"ur10.yaml:1: frequency: inf is outside")


def test_a_long_bad_value_is_shortened(tmp_path):
    msg = one_line_error(write(tmp_path, "host: [" + "1, " * 5000 + "1]\n"), r"host: expected str, got \[1, 1")
    assert len(msg) < 300


@pytest.mark.parametrize("kind", ["directory", "device"])
def test_a_path_that_is_not_a_regular_file(tmp_path, kind):
    path = tmp_path if kind == "directory" else Path("/dev/zero")
    if not path.exists():
        pytest.skip("no /dev/zero here")
    with pytest.raises(TampError, match=r"not a regular file") as info:
        load_ur10_config(path, env={})
    assert "\n" not in str(info.value)


# ----------------------------------------------------------------------------- safety


def test_watchdog_off_is_refused_without_confirmation(tmp_path):
    p = write(tmp_path, "host: 10.0.0.1\nwatchdog_hz: 0\n")
    msg = one_line_error(p, r"ur10.yaml:2: watchdog_hz: 0 turns the ur_rtde watchdog off")
    assert "allow_unsafe: true" in msg


def test_watchdog_off_is_accepted_with_confirmation(tmp_path):
    cfg = load_ur10_config(write(tmp_path, "watchdog_hz: 0\nallow_unsafe: true\n"), env={})
    assert cfg.watchdog_hz == 0.0 and cfg.allow_unsafe


def test_a_slow_watchdog_is_refused(tmp_path):
    one_line_error(write(tmp_path, "watchdog_hz: 0.5\n"), r"watchdog_hz: 0.5 relaxes a safety check.*>= 1")


@pytest.mark.parametrize(
    "key, value",
    [("stale_data_s", 5.0), ("path_tolerance", 2.0), ("tol_start", 0.3), ("stop_deceleration", 0.2)],
)
def test_other_relaxing_values_need_confirmation(tmp_path, key, value):
    assert key in SAFE_RANGES
    one_line_error(write(tmp_path, f"{key}: {value}\n"), rf"ur10.yaml:1: {key}: {value:g} relaxes a safety check")
    cfg = load_ur10_config(write(tmp_path, f"{key}: {value}\nallow_unsafe: true\n"), env={})
    assert getattr(cfg, key) == value


def test_safe_values_need_no_confirmation(tmp_path):
    cfg = load_ur10_config(write(tmp_path, "watchdog_hz: 125\nstale_data_s: 0.2\nstop_deceleration: 10\n"), env={})
    assert (cfg.watchdog_hz, cfg.allow_unsafe) == (125.0, False)


def test_allow_unsafe_false_does_not_confirm(tmp_path):
    one_line_error(write(tmp_path, "watchdog_hz: 0\nallow_unsafe: false\n"), r"watchdog_hz: 0 turns")


@pytest.mark.parametrize(
    "text, match",
    [
        ("speed_scaling: 1.5\n", r"ur10.yaml:1: speed_scaling: 1.5 is outside \[0.001, 1\]"),
        ("stop_deceleration: 100\n", r"ur10.yaml:1: stop_deceleration: 100 is outside"),
        ("watchdog_hz: -1\n", r"ur10.yaml:1: watchdog_hz: -1 is outside"),
    ],
)
def test_over_limit_values_are_refused_even_when_confirmed(tmp_path, text, match):
    one_line_error(write(tmp_path, text), match)
    one_line_error(write(tmp_path, text + "allow_unsafe: true\n"), match)


def test_overrides_are_checked_too(tmp_path):
    with pytest.raises(TampError, match=r"--watchdog-hz: 0 turns the ur_rtde watchdog off.*allow_unsafe"):
        load_ur10_config(env={"XDG_CONFIG_HOME": str(tmp_path)}, overrides={"watchdog_hz": 0})
    cfg = load_ur10_config(env={"XDG_CONFIG_HOME": str(tmp_path)}, overrides={"watchdog_hz": 0, "allow_unsafe": True})
    assert cfg.watchdog_hz == 0.0
