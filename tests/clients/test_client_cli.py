"""``lipsync-client`` (``lipsync_client.cli.main``) without a server: bad usage is refused with exit 2
before any work (no TTS run, no call), an unreachable server is exit 3, never a traceback. The
client is replaced by a :class:`Spy` that fails any call it was not given an answer for, and the
TTS front end by one that fails if run, so "before any work" is checked, not assumed."""

from __future__ import annotations

import json
import socket
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from lipsync_client import Boundaries, PhoneBoundary, Trajectories, cli

LAB = "0 2000000 pau\n2000000 2800000 m\n2800000 4500000 aa\n4500000 6000000 pau\n"
TRAJ = Trajectories("stub", "phmm", 50.0, ["jaw", "lips"], 0.0, [[0.0, 1.0], [0.5, 1.5]])


class Spy:
    """Stands in for a client: returns ``answers[name]`` for a call of ``name``, fails any other."""

    def __init__(self, answers: dict[str, Any] | None = None) -> None:
        self.answers = answers or {}
        self.calls: list[tuple[str, dict[str, Any]]] = []

    def __getattr__(self, name: str) -> Callable[..., Any]:
        def call(*args: Any, **kw: Any) -> Any:
            self.calls.append((name, kw))
            if name not in self.answers:
                raise AssertionError(f"the CLI called {name} although it should have stopped before")
            return self.answers[name]

        return call

    def close(self) -> None:
        pass


@pytest.fixture
def spy(monkeypatch: pytest.MonkeyPatch) -> Iterator[Spy]:
    client = Spy()
    monkeypatch.setattr(cli, "make_client", lambda args: client)

    def no_tts(*args: Any, **kw: Any) -> Any:
        raise AssertionError("the CLI ran the TTS front end although it should have stopped before")

    monkeypatch.setattr(cli, "speak", no_tts)
    yield client


@pytest.fixture
def lab(tmp_path: Path) -> Path:
    path = tmp_path / "u.lab"
    path.write_text(LAB)
    return path


def run(argv: Sequence[str]) -> int:
    """main's exit status, whether it returns it or argparse exits with it."""
    try:
        return cli.main(list(argv))
    except SystemExit as exc:
        return int(exc.code or 0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize("argv", [
    ["render", "{lab}", "--audio", "{tmp}/missing.wav", "-o", "{tmp}/x.mp4"],
    ["render", "{lab}", "-o", "{tmp}/nonexistdir/x.mp4"],
    ["trajectories", "{lab}", "-o", "{tmp}/nonexistdir/t.csv"],
    ["trajectories", "{lab}", "-o", "{tmp}/t.txt"],
    ["trajectories", "{lab}", "-o", "{tmp}/t"],
    ["boundaries", "{lab}", "-o", "{tmp}/nonexistdir/b.json"],
    ["boundaries", "{lab}", "-o", "{tmp}/b.csv"],
    ["say", "Hello.", "-o", "{tmp}/nonexistdir/s.mp4"],
    ["say", "Hello.", "-o", "{tmp}/s.mp4", "--wav", "{tmp}/nonexistdir/s.wav"],
    ["say", "Hello.", "-o", "{tmp}/s.mp4", "--frame-rate", "60"],
    ["say", "Hello.", "-o", "{tmp}/s.csv", "--size", "256"],
    ["say", "Hello.", "-o", "{tmp}/s.json", "--fps", "30"],
    ["say", "Hello.", "--boundaries", "-o", "{tmp}/s.mp4"],
    ["say", "Hello.", "--boundaries", "--frame-rate", "60", "-o", "{tmp}/s.json"],
    ["--timeout", "0", "speakers"],
    ["--timeout", "-1", "speakers"],
    ["--timeout", "nan", "speakers"],
    ["--render-timeout", "0", "speakers"],
])
def test_bad_usage_exits_2_before_any_work(argv: list[str], spy: Spy, lab: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    argv = [a.format(lab=lab, tmp=tmp_path) for a in argv]
    assert run(argv) == 2
    assert spy.calls == []
    err = capsys.readouterr().err
    assert "Traceback" not in err and ("lipsync-client: " in err or "usage:" in err), err
    assert list(tmp_path.iterdir()) == [lab], "nothing written"


@pytest.mark.parametrize("url", ["127.0.0.1:18432", "localhost:8000", "ftp://127.0.0.1:8000", "http://"])
def test_a_url_without_http_scheme_is_a_usage_error(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["--url", url, "--retries", "0", "speakers"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lipsync-client: ") and "http://" in err and "Traceback" not in err


@pytest.mark.parametrize("protocol", ["rest", "grpc"])
@pytest.mark.parametrize("command", ["health", "speakers"])
def test_an_unreachable_server_exits_3(protocol: str, command: str,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    port = _free_port()
    where = ["--url", f"http://127.0.0.1:{port}"] if protocol == "rest" else ["--grpc", f"127.0.0.1:{port}"]
    assert run([*where, "--retries", "0", "--timeout", "5", command]) == 3
    err = capsys.readouterr().err
    assert err.startswith("lipsync-client: ") and f"127.0.0.1:{port}" in err and "Traceback" not in err


def test_trajectories_are_written_by_suffix(spy: Spy, lab: Path, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    spy.answers["trajectories"] = TRAJ
    monkeypatch.chdir(tmp_path)  # a bare file name: its folder is the current one
    assert run(["trajectories", str(lab), "-o", "t.csv"]) == 0
    assert run(["trajectories", str(lab), "-o", "T.JSON"]) == 0
    assert (tmp_path / "t.csv").read_text().splitlines()[0] == "time,jaw,lips"
    assert json.loads((tmp_path / "T.JSON").read_text())["frames"] == TRAJ.frames
    assert [name for name, _ in spy.calls] == ["trajectories", "trajectories"]


def test_say_options_reach_the_call_they_apply_to(spy: Spy, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    class Speech:
        engine, segments, duration = "fake", [("pau", 0.0, 0.2), ("m", 0.2, 0.3)], 0.3

    def fake_tts(text: str, engine: str, voice: str | None, wav: Path) -> Speech:
        Path(wav).write_bytes(b"RIFF")
        return Speech()

    monkeypatch.setattr(cli, "speak", fake_tts)
    spy.answers["trajectories"] = TRAJ
    spy.answers["boundaries"] = Boundaries("stub", "phmm", [PhoneBoundary("m", 0.2, 0.3, 0.18, 0.28)])
    assert run(["say", "Hi.", "--frame-rate", "60", "-o", str(tmp_path / "s.csv")]) == 0
    assert run(["say", "Hi.", "--boundaries", "-o", str(tmp_path / "b.json")]) == 0
    (_, traj), (_, bounds) = spy.calls
    assert traj["frame_rate"] == 60.0 and "frame_rate" not in bounds
    assert json.loads((tmp_path / "b.json").read_text())["phones"][0]["gesture_start"] == 0.18
