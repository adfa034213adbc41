"""The card of a shipped model, composed from its manifest entry, its records and card.yaml: the summary, the
lineage, the headline figures (server.card.figures) and the limits, each part naming its source."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

from server.card.architecture import architecture_of, arch_words, latent_words, shape_limits
from server.card.figures import headline, horizon_words, meter_figures, planning_figures, unpaired
from server.card.records import (Plan, Records, clip, dig, find_meters, find_plan, finite, mapping, read_records,
                                 read_yaml, record_note)

FEEDBACK_WORDS = {"latent": "latent feedback", "decode": "decode → re-encode"}
METRIC_NAMES = {"lpips": "LPIPS", "dreamsim": "DreamSim", "fid": "FID"}


class Shipped:
    """The card of a shipped model: its manifest entry, metrics.json, card.yaml and the records it names."""

    def __init__(self, card: dict):
        from nwm import checkpoints as ck
        self.name = str(card.get("name") or "")
        self.manifest_path = Path(ck.MANIFEST)
        self.entry = card.get("manifest") or {}
        components = self.entry.get("components") or {}
        self.wm, self.ae = mapping(components.get("world_model")), mapping(components.get("autoencoder"))
        self.trained_on = self.entry.get("trained_on") or {}
        self.card_path = f"checkpoints/{self.name}/card.yaml"
        self.extra = read_yaml(self.manifest_path.parent / self.name / "card.yaml")
        self.arch = architecture_of(card)
        metrics_rel = self.entry.get("metrics") or f"{self.name}/metrics.json"
        self.records: Records = read_records(self.manifest_path.parent.parent, self.extra.get("evaluations"),
                                             self.wm.get("sha256"), f"checkpoints/{metrics_rel}", card.get("metrics"))

    def describe(self) -> dict:
        figures = headline(self.records)
        plan = find_plan(self.manifest_path, self.name, self.wm.get("train_steps"))
        if plan:
            figures += planning_figures(plan)
        meters = find_meters(self.manifest_path.parent.parent, self.name)
        figures += meter_figures(meters)
        note = None
        if not figures:
            note = ("The record holds none of the figures this card shows" if self.records.evals
                    else "No evaluation record ships with this model") + "; the raw record is below."
        lineage, records = self.lineage(), self.records.listing
        if plan:
            records = records + [record_note(plan.where, "the planning record of the policy evaluated with this "
                                             "world model")]
        records = records + [record_note(where, "a hallucination meter record (nwm eval --meter)") for where, _ in meters]
        return {"summary": self.summary(), "lineage": lineage,
                "lineage_note": None if lineage else "The manifest records no training steps for this model.",
                "headline": figures, "headline_note": note, "limits": self.limits(plan),
                "records": records}

    def summary(self) -> str:
        steps, data, world = self.wm.get("train_steps"), self.trained_on.get("root"), self.extra.get("world")
        trained = f" Trained {steps:,} steps" if isinstance(steps, int) else " Trained"
        trained += (f" on {data}" + self.maps_words()) if data else ""
        trained += f": {world}" if world else ""
        return clip(f"A {arch_words(self.arch)}.{trained}.", 600)

    def maps_words(self) -> str:
        maps = self.records.train_maps
        return f" ({maps} training maps)" if maps else ""

    def card_file(self) -> str:
        """Where card.yaml's words come from: the source it names, and the file."""
        where = self.extra.get("source")
        return f"{where} ({self.card_path})" if where else self.card_path

    # -- lineage: the manifest's stages, and card.yaml's words on those before its last
    def lineage(self) -> list[dict]:
        ae_ft, wm_ft = fine_tune_of(self.ae), fine_tune_of(self.wm)
        stages = [self.autoencoder_stage(ae_ft)]
        if wm_ft:
            earlier = [s for s in self.extra.get("lineage") or [] if isinstance(s, dict)]
            stages += [stage(s.get("stage", ""), s.get("steps", ""), s.get("what", ""), self.card_file())
                       for s in earlier]
            stages.append(self.fine_tune_stage(wm_ft, earlier))
        else:
            stages.append(self.training_stage())
        stages.append(self.decoder_stage(ae_ft))
        return [s for s in stages if s][:12]

    def autoencoder_stage(self, ae_ft: Optional[dict]) -> Optional[dict]:
        steps = ae_ft.get("train_steps") if ae_ft else self.ae.get("train_steps")
        if not isinstance(steps, int):
            return None
        size, kind = self.arch.get("image_size"), dig(self.ae, "config", "kind")
        shape = f" ({size}x{size} frames to {latent_words(self.arch)} latents)" if size else ""
        what = f"the {kind} autoencoder" if kind else "the autoencoder"
        return stage("autoencoder", f"0 → {steps:,}", f"{what} trained {steps:,} steps{shape}",
                     "manifest: components.autoencoder")

    def fine_tune_stage(self, wm_ft: dict, earlier: list[dict]) -> dict:
        """The manifest's last stage of the world model, numbered after card.yaml's earlier fine-tunes."""
        ft_steps, base, total = wm_ft.get("fine_tune_steps"), wm_ft.get("train_steps"), self.wm.get("train_steps")
        tunes = sum(str(s.get("stage", "")).startswith("fine-tune") for s in earlier)
        recipe = recipe_words(dig(self.entry, "train_config", "train") or {})
        what = (f"fine-tuned {ft_steps:,} steps" if isinstance(ft_steps, int) else "fine-tuned") \
            + (f" ({recipe})" if recipe else "") + from_words(wm_ft)
        return stage(f"fine-tune {tunes + 1}" if tunes else "fine-tune",
                     f"{base:,} → {total:,}" if isinstance(base, int) and isinstance(total, int) else "",
                     what, "manifest: components.world_model.fine_tuned_from, train_config.train",
                     dig(self.extra, "notes", "world_model"), self.card_file())

    def training_stage(self) -> Optional[dict]:
        total, data = self.wm.get("train_steps"), self.trained_on.get("root")
        if not isinstance(total, int):
            return None
        return stage("training", f"0 → {total:,}", "trained from scratch" + (f" on {data}" if data else ""),
                     "manifest: components.world_model.train_steps")

    def decoder_stage(self, ae_ft: Optional[dict]) -> Optional[dict]:
        # The autoencoder's fine-tune started from a file named after the shipped world model: it follows it.
        n = ae_ft.get("fine_tune_steps") if ae_ft else None
        if not isinstance(n, int):
            return None
        return stage("decoder", f"+{n:,}", f"the autoencoder fine-tuned {n:,} more steps" + from_words(ae_ft)
                     + "; the world model unchanged", "manifest: components.autoencoder.fine_tuned_from",
                     dig(self.extra, "notes", "decoder"), self.card_file())

    # -- limits
    def limits(self, plan: Optional[Plan]) -> list[dict]:
        said = [*shape_limits(self.arch), self.offset_limit(), blur_limit(self.records),
                rollout_limit(self.records), self.data_limit(),
                *({"text": clip(str(text), 400), "source": self.card_path} for text in self.extra.get("limits") or []),
                cem_limit(plan) if plan else None, skipped_limit(self.records)]
        return [x for x in said if x][:12]

    def offset_limit(self) -> Optional[dict]:
        lo, hi, fps = self.trained_on.get("min_offset"), self.trained_on.get("max_offset"), self.records.fps
        if not isinstance(hi, int):
            return None
        secs = f" ({hi / fps:g} s at {fps:g} fps)" if fps else ""
        return {"text": f"It was trained to jump {lo if isinstance(lo, int) else 1} to {hi} frames ahead{secs}; a "
                        "longer jump is outside its training, and a longer imagination compounds its own frames.",
                "source": "manifest: trained_on"}

    def data_limit(self) -> Optional[dict]:
        data = self.trained_on.get("root")
        return {"text": f"It knows only the data it was trained on: {data}{self.maps_words()}.",
                "source": "manifest: trained_on"} if data else None


def blur_limit(records: Records) -> Optional[dict]:
    """The first horizon where the blur null beats the model on PSNR beyond the 95 % interval, and how sharp
    its frames are there."""
    for where, rec in records.evals:
        shots = rec.get("one_shot") or {}
        for k in sorted(int(key[1:]) for key in shots if key.startswith("k") and key[1:].isdigit()):
            block = shots[f"k{k}"]
            d = dig(block, "differences", "model-blur", "psnr")
            if not (isinstance(d, dict) and finite(d.get("hi")) and d["hi"] < 0):
                continue
            sharp, ae = block.get("model_sharpness"), block.get("ae_sharpness")
            text = (f"Its imagination blurs with distance: {horizon_words(k, records.fps)} a blurred average of views "
                    f"around the true pose scores a higher PSNR than its frame ({d['mean']:+.2f} ± {d['se']:.2f} dB)")
            if finite(sharp):
                text += f", and its sharpness ratio is {sharp:.2f} (the truth 1" + (
                    f", the autoencoder {ae:.2f})" if finite(ae) else ")")
            return {"text": clip(text + ".", 400), "source": f"{where}: one_shot.k{k}.differences.model-blur"}
    return None


def rollout_limit(records: Records) -> Optional[dict]:
    """From which step a rollout's PSNR is within error of the mean frame's (the 95 % interval reaches 0), for
    each feedback of the first record that has them."""
    for where, rec in records.evals:
        said = []
        for r in rec.get("rollouts") or []:
            d = dig(r, "differences", "model-mean", "psnr")
            if not isinstance(d, list) or r.get("block", 1) != 1:
                continue
            first = next((i + 1 for i, s in enumerate(d) if isinstance(s, dict) and finite(s.get("lo"))
                          and s["lo"] <= 0), None)
            fb = FEEDBACK_WORDS.get(r.get("feedback"), str(r.get("feedback")))
            said.append(f"from step {first} of {len(d)} with {fb}" if first else
                        f"never within {len(d)} steps with {fb}")
        if said:
            return {"text": clip("Imagining step by step, it is no better than the training set's mean frame "
                                 "(PSNR, the 95 % interval of the difference reaching 0) " + "; ".join(said) + ".",
                                 400),
                    "source": f"{where}: rollouts[].differences.model-mean.psnr"}
    return None


def cem_limit(plan: Plan) -> Optional[dict]:
    """Planning by the world model alone (CEM), where it ends farther from the goal than the policy beyond error."""
    methods = plan.table["methods"]
    cem, pol = dig(methods, "nwm_cem", "ate") or {}, dig(methods, "policy", "ate") or {}
    d = unpaired(cem, pol)
    if not d or d["lo"] <= 0:
        return None
    spacing = plan.config.get("metric_waypoint_spacing")
    metres = f" ({d['mean'] * spacing:.2f} m farther)" if finite(spacing) else ""
    return {"text": f"Planning with it alone (CEM) ends farther from the goal than the policy alone: ATE "
                    f"{cem['mean']:.2f} ± {cem['se']:.2f} vs {pol['mean']:.2f} ± {pol['se']:.2f} waypoint "
                    f"spacings{metres}; it helps by ranking the policy's samples.",
            "source": f"{plan.where}: table2.methods"}


def skipped_limit(records: Records) -> Optional[dict]:
    skipped = records.find("skipped_metrics")
    if not (skipped and isinstance(skipped[1], dict) and skipped[1]):
        return None
    said = ", ".join(METRIC_NAMES.get(k, k) for k in skipped[1])
    return {"text": f"Not scored on {said}: their weights were absent where it was evaluated.",
            "source": f"{skipped[0]}: skipped_metrics"}


def fine_tune_of(component: dict) -> Optional[dict]:
    ft = component.get("fine_tuned_from")
    return ft if isinstance(ft, dict) else None


def recipe_words(train: dict) -> str:
    """'lr 1e-4, cosine schedule, warm-up 200, batch 64, EMA 0.999': what train_config.train holds of these."""
    return ", ".join(x for x in (
        f"lr {number(train['lr'])}" if finite(train.get("lr")) else "",
        f"{train['lr_schedule']} schedule" if train.get("lr_schedule") else "",
        f"warm-up {train['warmup']}" if isinstance(train.get("warmup"), int) else "",
        f"batch {train['batch_size']}" if isinstance(train.get("batch_size"), int) else "",
        f"EMA {train['ema_decay']:g}" if isinstance(train.get("ema_decay"), (int, float)) else "") if x)


def from_words(fine_tune: dict) -> str:
    return f" from {fine_tune['checkpoint']}" if fine_tune.get("checkpoint") else ""


def number(x: float) -> str:
    """1e-4 rather than 0.0001."""
    if x and abs(x) < 1e-2:
        mantissa, exp = f"{x:.0e}".split("e")
        return f"{mantissa}e{int(exp)}"
    return f"{x:g}"


def stage(name, steps, what, source, note=None, note_source=None) -> dict:
    """A lineage stage; a note (card.yaml's words on a stage the manifest records) names its source after
    '; note: '."""
    if note:
        source += f"; note: {note_source}"
    return {"stage": clip(str(name), 40), "steps": clip(str(steps), 40), "what": clip(str(what), 400),
            "note": clip(str(note), 400) if note else None, "source": clip(str(source), 200)}
