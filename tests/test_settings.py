"""Service settings: lists read comma-separated or as JSON, and every bad value (type, port range,
render options the renderer refuses, empty API keys) refused when the settings are made, named as the
operator wrote it (``LIPSYNC_<NAME>`` or ``--option``); ``lipsync serve`` then exits 2 with one line
per bad setting and no traceback, as it does for a port it cannot bind."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from lipsync.cli import app
from lipsync.errors import InvalidInput
from lipsync.render import FPS_CHOICES, MAX_SIZE, MIN_SIZE, validate_options
from lipsync.settings import Settings, load_settings
from service_support import free_port
from typer.testing import CliRunner


@pytest.fixture(autouse=True)
def _clean_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """No LIPSYNC_* variable of the machine running the tests leaks in."""
    for name in list(os.environ):
        if name.startswith("LIPSYNC_"):
            monkeypatch.delenv(name)


def _faults(**env: str) -> dict[str, str]:
    """The bad settings reported for the environment ``env``: field -> reason."""
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        with pytest.raises(InvalidInput) as info:
            load_settings()
    finally:
        for k, v in saved.items():
            if v is None:
                del os.environ[k]
            else:
                os.environ[k] = v
    return {e.field: e.reason for e in info.value.errors}


@pytest.mark.parametrize(
    "value,expected",
    [
        ("k1,k2", ["k1", "k2"]),
        ("k1, k2 ", ["k1", "k2"]),
        ('["k1", "k2"]', ["k1", "k2"]),
        ("[]", []),
        ("single", ["single"]),
    ],
)
def test_api_keys_comma_separated_or_json(
    monkeypatch: pytest.MonkeyPatch, value: str, expected: list[str]
) -> None:
    monkeypatch.setenv("LIPSYNC_API_KEYS", value)
    assert load_settings().api_keys == expected


def test_cors_origins_and_background_comma_separated(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LIPSYNC_CORS_ORIGINS", "http://a, https://b:8443")
    monkeypatch.setenv("LIPSYNC_BACKGROUND", "1,2,3")
    s = load_settings()
    assert s.cors_origins == ["http://a", "https://b:8443"] and s.background == (1, 2, 3)
    monkeypatch.setenv("LIPSYNC_CORS_ORIGINS", '["http://a"]')
    monkeypatch.setenv("LIPSYNC_BACKGROUND", "[4, 5, 6]")
    s = load_settings()
    assert s.cors_origins == ["http://a"] and s.background == (4, 5, 6)


@pytest.mark.parametrize("value", ['[""]', '["k1", "  "]', "k1,,k2", "k1,", " ", "", '["a b"]'])
def test_empty_or_blank_api_keys_are_refused(value: str) -> None:
    """An empty key would let the empty bearer token in; a blank variable would turn authentication
    off where a secret failed to be substituted."""
    faults = _faults(LIPSYNC_API_KEYS=value)
    assert list(faults) == ["LIPSYNC_API_KEYS"]


def test_an_api_key_is_never_echoed() -> None:
    faults = _faults(LIPSYNC_API_KEYS='["s3cret", 5]')
    assert "LIPSYNC_API_KEYS" in faults and "s3cret" not in faults["LIPSYNC_API_KEYS"]


@pytest.mark.parametrize(
    "env,name,word",
    [
        ({"LIPSYNC_PORT": "abc"}, "LIPSYNC_PORT", "integer"),
        ({"LIPSYNC_PORT": "0"}, "LIPSYNC_PORT", "greater than or equal to 1"),
        ({"LIPSYNC_PORT": "70000"}, "LIPSYNC_PORT", "less than or equal to 65535"),
        ({"LIPSYNC_GRPC_PORT": "99999"}, "LIPSYNC_GRPC_PORT", "65535"),
        ({"LIPSYNC_GRPC_PORT": "-2"}, "LIPSYNC_GRPC_PORT", "-1"),
        ({"LIPSYNC_WORKERS": "-3"}, "LIPSYNC_WORKERS", "greater than or equal to 0"),
        ({"LIPSYNC_HOST": ""}, "LIPSYNC_HOST", "at least 1"),
        ({"LIPSYNC_MAX_DURATION": "inf"}, "LIPSYNC_MAX_DURATION", "finite"),
        ({"LIPSYNC_DRAIN_TIMEOUT": "nan"}, "LIPSYNC_DRAIN_TIMEOUT", "finite"),
        ({"LIPSYNC_API_KEYS": "[1"}, "LIPSYNC_API_KEYS", "JSON"),
        ({"LIPSYNC_CORS_ORIGINS": "http://a,"}, "LIPSYNC_CORS_ORIGINS", "empty"),
        ({"LIPSYNC_FRAMING": "bogus"}, "LIPSYNC_FRAMING", "face"),
        ({"LIPSYNC_DEFAULT_FPS": "24"}, "LIPSYNC_DEFAULT_FPS", "25, 30, 50, 60"),
        ({"LIPSYNC_MIN_SIZE": "2000"}, "LIPSYNC_MIN_SIZE", f"{MIN_SIZE}..{MAX_SIZE}"),
        ({"LIPSYNC_MAX_SIZE": "100"}, "LIPSYNC_MAX_SIZE", f"{MIN_SIZE}..{MAX_SIZE}"),
        ({"LIPSYNC_MIN_SIZE": "600", "LIPSYNC_MAX_SIZE": "400"}, "LIPSYNC_MAX_SIZE", "below LIPSYNC_MIN"),
        ({"LIPSYNC_MIN_SIZE": "600"}, "LIPSYNC_DEFAULT_SIZE", "600..1080"),
        ({"LIPSYNC_DEFAULT_SIZE": "513"}, "LIPSYNC_DEFAULT_SIZE", "odd"),
        ({"LIPSYNC_BACKGROUND": "1,2,300"}, "LIPSYNC_BACKGROUND", "0..255"),
        ({"LIPSYNC_BACKGROUND": "red"}, "LIPSYNC_BACKGROUND", "three integers"),
        ({"LIPSYNC_MAX_FRAME_RATE": "0.5"}, "LIPSYNC_MAX_FRAME_RATE", "below LIPSYNC_MIN_FRAME_RATE"),
    ],
)
def test_bad_settings_name_the_variable(env: dict[str, str], name: str, word: str) -> None:
    faults = _faults(**env)
    assert list(faults) == [name] and word in faults[name], faults


def test_every_bad_setting_is_listed_once() -> None:
    faults = _faults(
        LIPSYNC_PORT="x", LIPSYNC_FRAMING="bogus", LIPSYNC_DEFAULT_FPS="24", LIPSYNC_BACKGROUND="a,b,c"
    )
    assert sorted(faults) == ["LIPSYNC_BACKGROUND", "LIPSYNC_DEFAULT_FPS", "LIPSYNC_FRAMING", "LIPSYNC_PORT"]


def test_options_are_named_as_options(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LIPSYNC_PORT", "1")  # overridden by the option: not the one at fault
    with pytest.raises(InvalidInput) as info:
        load_settings(port=70000, grpc_port=99999, workers=-3)
    assert [e.field for e in info.value.errors] == ["--port", "--grpc-port", "--workers"]


def test_good_render_settings_and_ports_are_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    good = {"LIPSYNC_FRAMING": "head_and_shoulders", "LIPSYNC_DEFAULT_FPS": "50", "LIPSYNC_MIN_SIZE": "300",
            "LIPSYNC_MAX_SIZE": "800", "LIPSYNC_DEFAULT_SIZE": "640", "LIPSYNC_GRPC_PORT": "0",
            "LIPSYNC_PORT": "65535"}
    for k, v in good.items():
        monkeypatch.setenv(k, v)
    s = load_settings()
    assert (s.framing, s.default_fps, s.min_size, s.max_size, s.default_size) == (
        "head_and_shoulders", 50.0, 300, 800, 640)
    assert (s.grpc_port, s.port) == (0, 65535)
    assert load_settings(grpc_port=-1).grpc_port == -1


def test_the_defaults_pass_the_renderer() -> None:
    """The render settings skip the renderer's checks while they hold their defaults (sparing the
    server the import): so the defaults themselves must pass them."""
    s = Settings()
    validate_options(size=s.default_size, fps=s.default_fps)
    assert MIN_SIZE <= s.min_size <= s.default_size <= s.max_size <= MAX_SIZE
    assert s.default_fps in FPS_CHOICES


# ---- lipsync serve ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "env,args,name",
    [
        ({"LIPSYNC_PORT": "abc"}, [], "LIPSYNC_PORT"),
        ({}, ["--port", "70000"], "--port"),
        ({}, ["--grpc-port", "99999"], "--grpc-port"),
        ({}, ["--workers", "-3"], "--workers"),
        ({"LIPSYNC_API_KEYS": '[""]'}, [], "LIPSYNC_API_KEYS"),
        ({"LIPSYNC_FRAMING": "bogus"}, [], "LIPSYNC_FRAMING"),
    ],
)
def test_serve_exits_2_on_a_bad_setting(env: dict[str, str], args: list[str], name: str) -> None:
    result = CliRunner().invoke(app, ["serve", *args], env=env)
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit)
    assert f"  {name}: " in result.output and "Traceback" not in result.output


@pytest.fixture()
def taken_port() -> Iterator[int]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


def _serve(models: Path, *args: str) -> subprocess.CompletedProcess[bytes]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("LIPSYNC_")}
    command = [sys.executable, "-m", "lipsync.cli", "serve", "--models", str(models), "--workers", "0", *args]
    return subprocess.run(command, capture_output=True, timeout=120, env=env)


def test_serve_exits_2_when_the_grpc_port_is_taken(service_models: Path, taken_port: int) -> None:
    proc = _serve(service_models, "--port", str(free_port()), "--grpc-port", str(taken_port))
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert b"--grpc-port" in proc.stderr and f":{taken_port}".encode() in proc.stderr
    assert b"Traceback" not in proc.stderr


def test_serve_exits_2_when_the_http_port_is_taken(service_models: Path, taken_port: int) -> None:
    proc = _serve(service_models, "--port", str(taken_port), "--grpc-port", "-1")
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert b"  --port: " in proc.stderr and b"Traceback" not in proc.stderr
