"""The model card a person reads (server/card.py, GET /api/models/current and /api/models/{name}/card): a summary,
the lineage, headline figures with intervals and baselines, what the model cannot do, and the raw record as shipped;
each figure read from the record it names, and an untrained model's card saying in words why it has none."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

pytest.importorskip("viser")
from fastapi.testclient import TestClient  # noqa: E402

from polling import wait_ready  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "checkpoints" / "embedded-ti"
HUMAN = ("summary", "lineage", "lineage_note", "headline", "headline_note", "limits", "records")


def record(path: str) -> dict:
    return json.loads((ROOT / path).read_text())


def dig(d, dotted: str):
    for k in dotted.split("."):
        d = d[k]
    return d


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    if not (SHIPPED / "world_model.pt").is_file():
        pytest.skip("the shipped embedded-ti weights are absent")
    from server.app import create_app
    from server.settings import Settings
    app = create_app(Settings(shipped="embedded-ti", data_dir=str(tmp_path_factory.mktemp("card")),
                              default_sampler_steps=2))
    with TestClient(app) as c:
        wait_ready(c, timeout=120)
        yield c


def check_figures_come_from_their_records(card: dict) -> None:
    for fig in card["headline"]:
        where, key = fig["source"].split(": ", 1)
        if key.startswith("one_shot.") and key != "one_shot.shuffled_actions":
            assert fig["value"] == pytest.approx(dig(record(where), key) * (100 if "hit" in key else 1)), fig
        if key.startswith("table2."):
            assert fig["value"] == pytest.approx(dig(record(where), key)["mean"]), fig
        if key.startswith("scored."):
            assert fig["value"] == pytest.approx(dig(record(where), key)["auroc_worst_quarter"]["value"]), fig


def test_the_shipped_card_says_what_the_model_is_its_lineage_figures_and_limits(client):
    card = client.get("/api/models/current").json()
    assert card["name"] == "embedded-ti" and card["trained"]
    # what it is: the architecture and its size, the frames and latents, the data
    s = card["summary"]
    assert "CDiT-Ti/2" in s and "6.4 M parameters" in s and "64x64" in s and "4x16x16" in s and "data/embedded" in s
    # the lineage: the manifest's own stages, and the earlier ones from docs/model.md, said to be from there
    lineage = card["lineage"]
    tune = next(x for x in lineage if x["steps"] == "39,000 → 47,000")
    assert tune["source"].startswith("manifest") and "8,000 steps" in tune["what"]
    assert any(x["steps"] == "0 → 16,000" and "docs/model.md" in x["source"] for x in lineage)
    assert lineage[-1]["stage"] == "decoder" and lineage[-1]["source"].startswith("manifest")
    # the headline figures: each with its baseline and an interval where the record has one
    figs = {f["name"]: f for f in card["headline"]}
    assert 4 <= len(figs) <= 11 and card["headline_note"] is None
    psnr = figs["Frame PSNR 4 frames ahead (1 s)"]
    assert psnr["baseline"]["name"] == "copy-last frame" and psnr["difference"]["paired"]
    assert 0 < psnr["difference"]["lo"] < psnr["difference"]["mean"] < psnr["difference"]["hi"]
    assert psnr["verdict"] == "better" and "±" in psnr["said"] and psnr["n"] == 500
    retrieval = next(f for n, f in figs.items() if n.startswith("Pose retrieval"))
    assert retrieval["interval"]["lo"] < retrieval["value"] < retrieval["interval"]["hi"]
    assert any(n.startswith("Action check") for n in figs)
    plan = next(f for n, f in figs.items() if n.startswith("Planning ATE"))
    assert "NoMaD" in plan["baseline"]["name"] and plan["se"] > 0
    assert plan["source"].startswith("checkpoints/nomad-tiny/metrics.json")
    meter = next(f for n, f in figs.items() if n.startswith("Hallucination meter on the validation world"))
    assert meter["baseline"] == {"name": "chance", "value": 0.5, "se": None} and meter["verdict"] == "better"
    assert meter["interval"]["lo"] < meter["value"] < meter["interval"]["hi"] and meter["unit"] == "AUROC"
    meters = [n for n in figs if n.startswith("Hallucination meter on")]   # each world it was scored on, in order
    assert [n.split(":")[0] for n in meters] == ["Hallucination meter on the validation world",
                                                 "Hallucination meter on the test maps",
                                                 "Hallucination meter on the bullet dataset"]
    far = figs["Frame PSNR 8 frames ahead (2 s)"]
    assert far["verdict"] == "worse"                      # the record shows the blur null winning there: it says so
    check_figures_come_from_their_records(card)
    # what it cannot do, read from the config, the manifest, the record and card.yaml
    limits = " ".join(x["text"] for x in card["limits"])
    assert "64x64" in limits and "6.4 M parameters" in limits and "blurs" in limits and "embedded world" in limits
    assert {x["source"] for x in card["limits"]} >= {"config", "checkpoints/embedded-ti/card.yaml"}
    # the raw record, as shipped
    assert card["metrics"] == record("checkpoints/embedded-ti/metrics.json")
    assert [r["path"] for r in card["records"] if r["used"]][:3] == [
        "docs/results/test_eval.json", "checkpoints/embedded-ti/metrics.json", "checkpoints/nomad-tiny/metrics.json"]
    assert "docs/results/meter_validation.json" in [r["path"] for r in card["records"] if r["used"]]
    # the card of the model not hosted says the same
    other = client.get("/api/models/embedded-ti/card").json()
    assert {k: other[k] for k in HUMAN} == {k: card[k] for k in HUMAN}


def test_an_untrained_model_s_card_says_so_in_words(client):
    card = client.get("/api/models/untrained-tiny/card").json()
    assert "untrained" in card["summary"].lower() and "random" in card["summary"]
    assert card["lineage"] == [] and "Not trained" in card["lineage_note"]
    assert card["headline"] == [] and "no evaluation record" in card["headline_note"]
    assert "noise" in card["limits"][0]["text"]
    hosted = client.post("/api/models/select", json={"name": "untrained-tiny"}).json()   # its loaded card
    assert hosted["name"] == "untrained-tiny" and hosted["summary"] == card["summary"]
    assert {k: hosted[k] for k in HUMAN if k != "records"} == {k: card[k] for k in HUMAN if k != "records"}


def test_a_record_without_intervals_gives_binomial_ones_and_a_foreign_record_is_not_used(tmp_path, monkeypatch):
    """Only metrics.json (no paired differences): proportions get a binomial interval, differences none; a
    stricter record of other weights (its sha256) is named as not used."""
    import nwm.checkpoints as ck
    from server import model_host as mh
    from server.responses import ModelCard
    manifest = record("checkpoints/manifest.json")
    (tmp_path / "checkpoints" / "m").mkdir(parents=True)
    shutil.copy(SHIPPED / "metrics.json", tmp_path / "checkpoints" / "m" / "metrics.json")
    (tmp_path / "docs").mkdir()
    other = record("docs/results/test_eval.json")
    other["provenance"]["weights"]["world_model"]["sha256"] = "0" * 64
    (tmp_path / "docs" / "eval.json").write_text(json.dumps(other))
    (tmp_path / "checkpoints" / "m" / "card.yaml").write_text("evaluations:\n  - path: docs/eval.json\n")
    entry = {**manifest["models"]["embedded-ti"], "metrics": "m/metrics.json"}
    path = tmp_path / "checkpoints" / "manifest.json"
    path.write_text(json.dumps({"default": "m", "models": {"m": entry}}))
    monkeypatch.setattr(ck, "MANIFEST", path)
    monkeypatch.setattr(ck, "read_manifest", lambda manifest=path: json.loads(Path(manifest).read_text()))
    monkeypatch.setattr(ck, "shipped_names", lambda manifest=None: ["m"])
    card = ModelCard.model_validate(mh.card_of("m")).model_dump()
    assert card["records"][0] == {"path": "docs/eval.json", "what": "", "used": False,
                                  "why": "its provenance names other weights than the manifest's"}
    figs = {f["name"]: f for f in card["headline"]}
    psnr = figs["Frame PSNR 4 frames ahead (1 s)"]
    shots = record("checkpoints/embedded-ti/metrics.json")["one_shot"]
    assert psnr["value"] == pytest.approx(shots["k4"]["model_psnr"]) and psnr["difference"] is None
    assert psnr["verdict"] == "no interval"
    coarse = figs["Pose retrieval 4 frames ahead (1 s), coarse candidates"]      # the older record has no hard set
    assert coarse["value"] == pytest.approx(100 * shots["k4"]["model_hit"])
    assert coarse["interval"]["kind"].startswith("Wilson")
    assert coarse["verdict"] == "better"                 # its interval clears the copy-last frame's hit rate
    assert card["lineage"][0]["stage"] == "autoencoder"   # no card.yaml lineage: only the manifest's stages
    assert all(x["source"].startswith("manifest") for x in card["lineage"])


def test_the_scene_s_model_tab_shows_the_summary_and_headline_figures(client):
    from polling import wait_for
    from server.scene.tab_model import card_markdown
    from viser_protocol import SUBPROTOCOL, ProtocolClient
    card = client.post("/api/models/select", json={"name": "embedded-ti"}).json()   # hosted, or kept and hosted again
    text = card_markdown(card)
    assert card["summary"] in text and all(f["said"] in text for f in card["headline"])
    assert "one_shot" not in text and "metrics" not in text      # no key dump
    scene = client.app.state.scene
    with client.websocket_connect("/viser/ws/tab-card", subprotocols=[SUBPROTOCOL]) as sock:
        ProtocolClient(sock).handshake()
        view = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == "tab-card"), None))
        wait_for(lambda: card["summary"] in view.md_card.content, what="the shipped card in the Model tab")
        assert client.post("/api/models/select", json={"name": "untrained-tiny"}).status_code == 200
        wait_for(lambda: "No figures" in view.md_card.content, what="the untrained card after the switch")
        assert client.post("/api/models/select", json={"name": "embedded-ti"}).status_code == 200
        wait_for(lambda: card["summary"] in view.md_card.content, what="the shipped card again")
