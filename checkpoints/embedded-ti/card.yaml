# What the model card of embedded-ti says that its record cannot (read by server/card.py). Every figure on the
# card comes from a record (metrics.json, the evaluations below, the policy's planning record) by code; what is
# here is only the words no record holds: the lineage steps, notes and limits are marked on the card with this
# file as their source, and `world` ends the summary's sentence on the training data.

# Further evaluation records of these same weights, stricter than metrics.json (paired 95 % intervals). The server
# uses one only when its provenance names the manifest's sha256 of the world model; paths are from the repository.
evaluations:
  - path: docs/results/test_eval.json
    what: the stricter protocol (paired differences with 95 % intervals) on the test maps, scored once

# The world, in words: the manifest names only its folder.
world: the embedded world's procedural rooms, yards and mazes, rendered by nwm world make

# Where the words below (the lineage before the manifest's stage, the notes) come from.
source: docs/model.md

# The stages before the one the manifest records (it names only the last fine-tune, 39,000 -> 47,000 steps),
# from the lineage table of docs/model.md.
lineage:
  - stage: schedule
    steps: 0 → 16,000
    what: trained from scratch with the config's cosine schedule (configs/embedded_world_model.yaml)
  - stage: continuation
    steps: 16,000 → 24,000
    what: the cosine restarted to 24,000 steps
  - stage: fine-tune 1
    steps: 24,000 → 33,000
    what: 9,000 steps at lr 1e-4, warm-up 200, chosen on the validation maps
  - stage: fine-tune 2
    steps: 33,000 → 39,000
    what: 6,000 steps, the same recipe, chosen on the validation maps

# Notes on the stages the manifest does record (keys: world_model, decoder), from docs/model.md#the-decoder-fine-tune.
notes:
  decoder: on the world model's own rollouts (reconstruction + cycle loss, encoder frozen; configs/embedded_decoder.yaml)

# What it cannot do that no record states as a figure.
limits:
  - It has seen nothing but the embedded world's rendered rooms, yards and mazes; a real photograph (the page's
    unknown-environment upload) is far outside what it was trained on, and what it imagines there is a guess.
