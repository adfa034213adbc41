"""The model card a person reads: what the model is (``summary``), how it was trained (``lineage``), its
``headline`` figures with their intervals and the baselines they beat or lose to, what it cannot do (``limits``),
and which records they came from (``records``), beside the raw record (``metrics``, checkpoints/<name>/metrics.json)
kept as it is. ``describe(card)`` adds these fields to a card of ``server.model_host``; their schema, with its
bounds, is ``server.responses.ModelCard``.

Every figure is read from a record by the mapping below (``server.card.figures``), never written here:

- an evaluation record (``nwm eval``'s eval.json; the shipped metrics.json is one, and the checkpoint's
  ``card.yaml`` may name stricter ones of the same weights, used only when their provenance names the manifest's
  sha256 of the world model): ``one_shot.k<k>.<source>_<metric>`` for a value, ``one_shot.k<k>.n`` for its count,
  ``one_shot.k<k>.differences.<a>-<b>.<metric>`` for the paired difference and its 95 % interval (``ONE_SHOT``);
  ``one_shot.shuffled_actions`` for the action check; ``rollouts[feedback, block 1].per_step`` and
  ``.differences.model-mean.psnr`` for the last rollout step (``ROLLOUT``);
- a policy's planning record (checkpoints/<policy>/metrics.json, ``table2``) whose ``world_model`` names this
  model at its train steps: ``methods.<key>.ate`` (mean, se) against ``methods.policy.ate`` (``PLANNING``);
- the manifest: the architecture (``components.world_model.config``), the data (``trained_on``) and the recorded
  part of the lineage (``train_steps``, ``fine_tuned_from``, ``train_config.train``).

Sentences that no record holds (the lineage before the manifest's last stage, taken from docs/model.md; what the
world does not contain) live in ``checkpoints/<name>/card.yaml`` and are marked on the card with that source.
A record that lacks a figure leaves it out; a card without any says so in words (``headline_note``), as do the
cards of the untrained model and of checkpoints with no record.

The parts: ``records`` reads the records and checks their provenance, ``figures`` holds the mapping and the
interval maths, ``architecture`` states the model's shape, and ``compose`` puts a shipped model's card together.
"""
from __future__ import annotations

from server.card.architecture import arch_words, architecture_of, shape_limits
from server.card.compose import Shipped
from server.card.records import clip

__all__ = ["describe"]


def describe(card: dict) -> dict:
    """The human fields of a card (summary, lineage, headline, limits, records and their notes); never raises:
    a record it cannot read gives a card that says so."""
    try:
        return _describe(card)
    except Exception as e:  # noqa: BLE001 - a strange record must not break the model's loading
        return without_figures(
            f"{card.get('name', 'This model')}: its card could not be built from its record "
            f"({type(e).__name__}: {e}); the raw record is below.", "Not readable from the record.",
            "Not readable from the record.", [{"text": "Unknown: the record could not be read.", "source": "server"}])


def _describe(card: dict) -> dict:
    source = card.get("source")
    if source == "shipped":
        return Shipped(card).describe()
    arch = architecture_of(card)
    if source == "untrained" or not card.get("trained", True):
        return without_figures(
            f"An untrained {arch_words(arch)}. Its weights are random (seed 0): it exists to try the explorer's "
            "plumbing in tests and development.",
            "Not trained: random weights, so there is no lineage to show.",
            "No figures: an untrained model has no evaluation record, and what it imagines is noise.",
            [{"text": "Every frame it imagines is noise; no figure of it means anything.", "source": "untrained"},
             *shape_limits(arch)])
    where = card.get("path") or "a file"
    if source == "official":
        summary = (f"The official facebook/nwm checkpoint: a {arch_words(arch)} (read from "
                   f"{card.get('sd_vae', 'a local copy')}). Loaded from {where}.")
        lineage_note = ("Trained by the facebook/nwm authors; the file carries no lineage this server reads "
                        "(the paper describes it).")
    else:
        summary = f"A {arch_words(arch)}, loaded from {where}."
        lineage_note = "The checkpoint carries no lineage this server reads."
    return without_figures(
        summary, lineage_note, "No figures: this server holds no evaluation record of this checkpoint.",
        [{"text": "How well it imagines is not known here: nothing on this server has scored it.",
          "source": "no record"}, *shape_limits(arch)])


def without_figures(summary: str, lineage_note: str, headline_note: str, limits: list[dict]) -> dict:
    """The card of a model this server holds no record of (or cannot read one of): no lineage, figures or
    records, each absence said in words."""
    return {"summary": clip(summary, 600), "lineage": [], "lineage_note": lineage_note,
            "headline": [], "headline_note": headline_note, "limits": limits, "records": []}
