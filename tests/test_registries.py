"""The registries (label formats, rig targets, control systems) are the single source of their names:
every list of them elsewhere (schemas, openapi.yaml, the proto's comments, the client, the CLI help)
agrees with them both ways; and a format, a target and a system registered at run time are served
over REST and gRPC."""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from lipsync.control import ALL_SYSTEMS, Synthesis, System
from lipsync.control import systems as control_systems
from lipsync.errors import FieldError, LabelParseError
from lipsync.labels import LabelFormat, LabelLine
from lipsync.labels import registry as label_formats
from lipsync.rigs import Target, TargetOutput
from lipsync.rigs import registry as targets
from lipsync.segments import Segment
from service_support import PHONES, segments

ROOT = Path(__file__).resolve().parents[1]
PROTO = ROOT / "service/lipsync/api/proto/lipsync/v1/lipsync.proto"


def _openapi() -> dict[str, Any]:
    return yaml.safe_load((ROOT / "openapi.yaml").read_text())


def _proto_values(field: str) -> list[list[str]]:
    """The documented values of every ``string <field> = N;`` of the proto whose comment lists them
    (``// a (default when empty) | b | c: more``), each as a list of names."""
    lines = PROTO.read_text().splitlines()
    out = []
    for i, line in enumerate(lines):
        if re.fullmatch(rf"\s*string {field} = \d+;", line) and i and "|" in lines[i - 1]:
            text = lines[i - 1].strip().removeprefix("//").split(":")[0].split("(docs/")[0]
            out.append([re.sub(r"\(.*?\)", "", v).strip().rstrip(".") for v in text.split("|")])
    return out


def _family(pattern: str) -> str:
    return pattern.replace("<k>", "K")  # phmm_iter<k> is written phmm_iterK in the proto


def _query_enum(doc: dict[str, Any], name: str) -> set[tuple[str, ...]]:
    """The enums of every query parameter called ``name`` in the OpenAPI document."""
    found = set()
    for item in doc["paths"].values():
        for op in item.values():
            for p in op.get("parameters", []) if isinstance(op, dict) else []:
                if p.get("name") == name and "enum" in p.get("schema", {}):
                    found.add(tuple(p["schema"]["enum"]))
    return found


def _stream_body_enum(doc: dict[str, Any], name: str) -> tuple[str, ...]:
    body = doc["paths"]["/v1/trajectories/stream"]["post"]["requestBody"]["content"]
    schema = next(c["schema"] for c in body.values() if "properties" in c.get("schema", {}))
    return tuple(schema["properties"][name]["enum"])


# --- every list agrees with its registry -------------------------------------------------------------

def test_label_format_lists() -> None:
    import lipsync_client.models as cm
    from lipsync.api import schemas

    names = label_formats.names()
    assert set(names) == {"htk", "hts", "mbrola", "textgrid", "festival", "espeak", "ctm", "gentle", "polly",
                          "azure", "marytts"}
    assert cm.LABEL_FORMATS == names
    assert cm.SUFFIX_FORMATS == {s: f.name for s, f in label_formats.by_suffix().items()}
    assert tuple(schemas.Labels.model_json_schema()["properties"]["format"]["enum"]) == names
    doc = _openapi()
    assert tuple(doc["components"]["schemas"]["Labels"]["properties"]["format"]["enum"]) == names
    body = doc["paths"]["/v1/trajectories"]["post"]["requestBody"]["content"]
    raw = [ct for ct in body if ct not in ("application/json", "multipart/form-data")]
    assert raw == [f.media_types[0] for f in label_formats.formats()]
    assert _proto_values("format") == [list(names)]


def test_client_guess_format_follows_the_registry_suffixes() -> None:
    from lipsync_client.models import guess_format

    for suffix, fmt in label_formats.by_suffix().items():
        text = "0 1 a\n" if fmt.name in ("htk", "hts") else ""
        assert guess_format(f"x{suffix}", text) == fmt.name


def test_target_lists() -> None:
    import lipsync_client.models as cm
    from lipsync.api import schemas

    names = targets.names()
    assert names == ("parameters", "arkit", "oculus", "azure", "mouth", "landmarks")
    assert cm.TARGETS == names
    assert tuple(schemas.TrajectoryIn.model_json_schema()["properties"]["target"]["enum"]) == names
    doc = _openapi()
    assert tuple(doc["components"]["schemas"]["TrajectoryIn"]["properties"]["target"]["enum"]) == names
    assert _query_enum(doc, "target") == {names}
    assert _stream_body_enum(doc, "target") == targets.streaming_names()
    assert _proto_values("target") == [list(names), list(targets.streaming_names())]


def test_system_lists() -> None:
    import lipsync_client.models as cm
    from lipsync.cli.control import synthesize_cmd, train_cmd

    names = control_systems.names()
    assert names == ("phmm", "hmm", "conc", "tda", "baseline", "baseline_cd")
    builtin = tuple(c.name for c in control_systems.classes() if c.__module__ == "lipsync.control.builtin")
    assert builtin == ALL_SYSTEMS and set(builtin) <= set(control_systems.trainable_names())
    assert cm.SYSTEMS == names
    doc = _openapi()
    assert _query_enum(doc, "system") == {names}
    assert _stream_body_enum(doc, "system") == control_systems.streaming_names()
    fam = [_family(f) for f in control_systems.families()]
    live = [n for n in control_systems.streaming_names()]
    assert _proto_values("system") == [[*names, *fam], [*live, *fam]]
    # the CLI's help texts (static, so that `lipsync --help` does not import the control model)
    helps = {}
    for cmd in (train_cmd, synthesize_cmd):
        meta = cmd.__annotations__["system"]
        listed = _typer_help(meta).rsplit(": ", 1)[-1].rstrip(".")
        helps[cmd.__name__] = [n.strip() for n in listed.split(",")]
    assert helps["train_cmd"] == ["all", *control_systems.trainable_names()]
    assert set(helps["synthesize_cmd"]) == {*names, *control_systems.families()}


def _typer_help(annotation: Any) -> str:
    import typing

    if isinstance(annotation, str):  # from __future__ import annotations: evaluate the Annotated[...]
        import lipsync.cli.control as mod

        annotation = eval(annotation, vars(mod))  # noqa: S307 (our own source)
    return next(m.help for m in typing.get_args(annotation)[1:] if hasattr(m, "help"))


def test_every_registered_name_resolves() -> None:
    for n in label_formats.names():
        assert label_formats.get(n).name == n
    for n in targets.names():
        assert targets.get(n).name == n
    for n in control_systems.names():
        assert control_systems.get(n).matches(n)
    assert control_systems.get("phmm_iter3").name == "phmm"
    with pytest.raises(Exception, match="unknown system"):
        control_systems.get("phmm_iter0")


# --- toy registrations, served over REST and gRPC ---------------------------------------------------

def _parse_toy(text: str) -> list[LabelLine]:
    """``phone,start,end`` (seconds) per line."""
    out, errors = [], []
    for i, line in enumerate(text.splitlines(), 1):
        parts = line.split(",")
        try:
            out.append(LabelLine(i, Segment(parts[0], float(parts[1]), float(parts[2]))))
        except (IndexError, ValueError):
            errors.append(FieldError("labels", "expected phone,start,end", i))
    if errors:
        raise LabelParseError("bad toy labels", errors)
    return out


TOY_FORMAT = LabelFormat(name="toycsv", media_types=("text/x-toy-label",), default_phone_set="arpabet",
                         parse_lines=_parse_toy, suffixes=(".toy",), description="toycsv (test)")


def _toy_convert(params: Any, times: Any, gestures: Sequence[Segment], parameters: Sequence[str],
                 rigs: Any) -> TargetOutput:
    return TargetOutput("toy_energy", ["energy"], times, np.linalg.norm(params, axis=1, keepdims=True))


TOY_TARGET = Target(name="toy_energy", description="toy_energy (test)", units="parameter units",
                    columns=lambda _: ["energy"], convert=_toy_convert)


class ToyHalf(System):
    """Half the HMM trajectory."""

    name = "toy_half"
    description = "half the hmm trajectory (test)"
    needs = ("iterations",)
    trainable = False

    def synthesize(self, segs: Sequence[Segment]) -> Synthesis:
        hmm = self.model.synthesize(segs, "hmm")
        return Synthesis(0.5 * np.asarray(hmm.frames), hmm.frame_rate, hmm.gestures, self.system)


@pytest.fixture()
def toys(service_models: Path) -> Iterator[Any]:
    """The three toys registered, and a fresh service (its clones' systems include the toy system)."""
    from lipsync.core import LipsyncService
    from lipsync.settings import Settings

    label_formats.register(TOY_FORMAT)
    targets.register(TOY_TARGET)
    control_systems.register(ToyHalf)
    svc = LipsyncService(Settings(models=service_models, workers=0), start_renderer=False)
    try:
        yield svc
    finally:
        svc.close()
        label_formats.unregister("toycsv")
        targets.unregister("toy_energy")
        control_systems.unregister("toy_half")
    assert "toycsv" not in label_formats.names() and "toy_half" not in control_systems.names()


TOY_TEXT = "".join(f"{p['phone']},{p['start']},{p['end']}\n" for p in PHONES)


def test_toys_over_rest(toys: Any) -> None:
    from fastapi.testclient import TestClient
    from lipsync.api.http import create_app

    client = TestClient(create_app(toys))
    control = toys.clones["tiny"].control
    hmm = control.synthesize(segments(PHONES), "hmm").frames
    assert "toy_half" in client.get("/v1/speakers/tiny").json()["systems"]

    r = client.post("/v1/trajectories", json={"labels": {"format": "toycsv", "text": TOY_TEXT},
                                              "system": "toy_half"})
    assert r.status_code == 200, r.text
    assert r.json()["system"] == "toy_half"
    np.testing.assert_allclose(np.array(r.json()["frames"]), 0.5 * hmm, atol=1e-5)

    r = client.post("/v1/trajectories?system=hmm&target=toy_energy", content=TOY_TEXT,
                    headers={"content-type": "text/x-toy-label"})
    assert r.status_code == 200, r.text
    assert r.json()["parameters"] == ["energy"]
    np.testing.assert_allclose(np.array(r.json()["frames"])[:, 0], np.linalg.norm(hmm, axis=1), atol=1e-4)

    bad = client.post("/v1/trajectories", json={"labels": {"format": "toycsv", "text": "pau;0;1\n"}})
    assert bad.status_code == 400 and bad.json()["errors"][0]["line"] == 1


def test_toys_over_grpc(toys: Any) -> None:
    import grpc
    from lipsync.api.grpc import GrpcServer
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

    server = GrpcServer(toys, "127.0.0.1", 0).start()
    try:
        with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
            stub = pb_grpc.LipsyncStub(ch)
            u = pb.Utterance(system="toy_half", labels=pb.Labels(format="toycsv", text=TOY_TEXT))
            r = stub.Trajectories(pb.TrajectoryRequest(utterance=u, target="toy_energy"))
    finally:
        server.stop(1)
    hmm = toys.clones["tiny"].control.synthesize(segments(PHONES), "hmm").frames
    assert r.system == "toy_half" and r.target == "toy_energy" and list(r.parameters) == ["energy"]
    np.testing.assert_allclose(np.array(r.values), np.linalg.norm(0.5 * hmm, axis=1), atol=1e-6)


def test_a_registered_name_cannot_be_registered_twice() -> None:
    with pytest.raises(ValueError):
        label_formats.register(label_formats.get("htk"))
    with pytest.raises(ValueError):
        targets.register(targets.get("arkit"))
    with pytest.raises(ValueError):
        control_systems.register(control_systems.get("tda"))


class ToyTrained(System):
    """A system with data of its own: the training corpus's mean frame, computed by its train hook."""

    name = "toy_mean"
    needs = ("iterations",)

    @classmethod
    def train(cls, model: Any, corpus: Any, config: Any) -> None:
        model.report["toy_mean"] = np.concatenate([u.frames for u in corpus.utterances]).mean(0).tolist()

    def synthesize(self, segs: Sequence[Segment]) -> Synthesis:
        n = round(segs[-1].end * self.model.frame_rate)
        mean = np.asarray(self.model.report["toy_mean"])
        return Synthesis(np.tile(mean, (n, 1)), self.model.frame_rate, list(segs), self.system)


def test_a_registered_system_is_trained_by_its_hook_and_offered() -> None:
    from lipsync.control import TrainConfig, train
    from lipsync.control.synthetic import make_corpus

    control_systems.register(ToyTrained)
    try:
        assert "toy_mean" in TrainConfig().systems
        corpus = make_corpus(6, seed=3)
        model = train(corpus, TrainConfig(systems=("hmm", "toy_mean"), n_iterations=0), progress=False)
        assert model.systems == ["hmm", "toy_mean"]
        syn = model.synthesize(segments(PHONES), "toy_mean")
        want = np.concatenate([u.frames for u in corpus.utterances]).mean(0)
        assert syn.frames.shape == (round(0.5 * model.frame_rate), len(want))
        np.testing.assert_allclose(syn.frames[0], want)
    finally:
        control_systems.unregister("toy_mean")
    assert "toy_mean" not in model.systems and "toy_mean" not in TrainConfig().systems
