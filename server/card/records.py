"""The records a shipped model's card is read from, and which of them it may use: its own metrics.json, the
stricter evaluations its card.yaml names (used only when their provenance names the manifest's sha256 of the world
model), and the planning record of a shipped policy evaluated with this world model."""
from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Optional

MAX_RECORD_BYTES = 512 << 10
MAX_CARD_FILE_BYTES = 64 << 10
FOREIGN = "its provenance names other weights than the manifest's"
UNREADABLE = "absent or unreadable"


class Plan(NamedTuple):
    """A shipped policy's planning record made with this world model."""
    where: str     # checkpoints/<policy>/metrics.json
    table: dict    # its table2, whose ``methods`` is a mapping
    config: dict   # the policy's config (for its waypoint spacing)


@dataclass
class Records:
    """The evaluation records a card may read, the stricter first, and what the card says of each it looked at."""
    evals: list[tuple[str, dict]] = field(default_factory=list)   # (where, record)
    listing: list[dict] = field(default_factory=list)

    def find(self, *keys) -> Optional[tuple[str, Any]]:
        """(where, value) of the first record that holds the path ``keys``."""
        for where, rec in self.evals:
            v = dig(rec, *keys)
            if v is not None:
                return where, v
        return None

    def one_shot(self, k: int) -> list[tuple[str, dict]]:
        """(where, one_shot.k<k>) of each record that has that horizon."""
        blocks = [(where, dig(rec, "one_shot", f"k{k}")) for where, rec in self.evals]
        return [(where, b) for where, b in blocks if isinstance(b, dict)]

    def rollout(self, feedback: str) -> Optional[tuple[str, dict]]:
        """(where, rollout) of the first step-by-step rollout (block 1) with this feedback."""
        for where, rec in self.evals:
            for r in rec.get("rollouts") or []:
                if isinstance(r, dict) and r.get("feedback") == feedback and r.get("block", 1) == 1:
                    return where, r
        return None

    @functools.cached_property
    def fps(self) -> Optional[float]:
        found = self.find("settings", "rollout_fps")
        return found[1] if found and finite(found[1]) and found[1] > 0 else None

    @functools.cached_property
    def train_maps(self) -> Optional[int]:
        for _, rec in self.evals:
            seeds = dig(rec, "provenance", "dataset", "map_seeds", "train")
            if isinstance(seeds, list) and seeds:
                return len(seeds)
        return None


def read_records(repo: Path, evaluations, sha256, metrics_path: str, metrics) -> Records:
    """The records card.yaml's ``evaluations`` name (paths from the repository; each used only when it is of the
    weights ``sha256``), then the checkpoint's own metrics (already read, kept raw on the card)."""
    records = Records()
    for item in evaluations or []:
        rel = str(item.get("path", "")) if isinstance(item, dict) else str(item)
        what = str(item.get("what", "")) if isinstance(item, dict) else ""
        record = read_json(repo, rel)
        why = UNREADABLE if record is None else None
        if record is not None and (not sha256 or dig(record, "provenance", "weights", "world_model", "sha256")
                                   != sha256):
            why = FOREIGN
        records.listing.append(record_note(rel, what, why))
        if why is None:
            records.evals.append((rel, record))
    usable = isinstance(metrics, dict)
    records.listing.append(record_note(metrics_path, "the checkpoint's own evaluation (nwm eval), shown raw below",
                                       None if usable else UNREADABLE))
    if usable:
        records.evals.append((metrics_path, metrics))
    return records


def find_plan(manifest_path: Path, name: str, train_steps) -> Optional[Plan]:
    """The first shipped policy's planning record whose ``world_model`` names this model (and its train steps,
    where the manifest has them: a record of the name's earlier weights is not of these)."""
    from nwm.checkpoints import read_manifest
    try:
        policies = read_manifest(manifest_path).get("policies") or {}
    except Exception:  # noqa: BLE001 - no policies, no planning figure
        return None
    for pname, entry in policies.items():
        rel = (entry or {}).get("metrics") or f"{pname}/metrics.json"
        rec = read_json(manifest_path.parent, rel)
        if not rec or not names_model(str(rec.get("world_model", "")), name, train_steps):
            continue
        table = rec.get("table2")
        if isinstance(table, dict) and isinstance(table.get("methods"), dict):
            return Plan(f"checkpoints/{rel}", table, dig(entry, "components", "policy", "config") or {})
    return None


def find_meters(root: Path, name: str) -> list[tuple[str, dict]]:
    """The hallucination meter's records of this model (docs/results/meter_*.json): its validation world first,
    then the test maps, then other datasets."""
    found = []
    for path in sorted((root / "docs" / "results").glob("meter_*.json")):
        rec = read_json(root, str(path.relative_to(root)))
        if rec and rec.get("model") == name:
            found.append((str(path.relative_to(root)), rec))
    order = {"validation": 0, "test": 1}
    return sorted(found, key=lambda r: order.get(dig(r[1], "world", "world"), 2))


def names_model(said: str, name: str, train_steps) -> bool:
    """Whether a record's ``world_model`` ("embedded-ti (47,000 steps: ...)") is this model at these steps."""
    if not (said == name or said.startswith(name + " ")):
        return False
    return not isinstance(train_steps, int) or f"{train_steps:,} steps" in said


def record_note(path: str, what: str, why: Optional[str] = None) -> dict:
    """What the card says of a record: used unless there is a reason (``why``) not to."""
    return {"path": clip(path, 200), "what": clip(what, 300), "used": why is None, "why": why}


def read_json(base: Path, rel: str) -> Optional[dict]:
    """A record under ``base`` (never outside it), at most MAX_RECORD_BYTES; None when absent or unreadable."""
    try:
        base = base.resolve()
        path = (base / rel).resolve()
        if base not in path.parents or not path.is_file() or path.stat().st_size > MAX_RECORD_BYTES:
            return None
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def read_yaml(path: Path) -> dict:
    """A checkpoint's card.yaml, or {} (absent, unreadable or not a mapping)."""
    try:
        import yaml
        if not path.is_file() or path.stat().st_size > MAX_CARD_FILE_BYTES:
            return {}
        data = yaml.safe_load(path.read_text())
    except Exception:  # noqa: BLE001 - a broken card file leaves the derived card
        return {}
    return data if isinstance(data, dict) else {}


# --- reading values: a record may lack any key, or hold the wrong type there ------------------------------
def dig(d, *keys):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def whole(v) -> Optional[int]:
    """A count, or None where the record holds something else."""
    return v if isinstance(v, int) else None


def mapping(v) -> dict:
    return v if isinstance(v, dict) else {}


def clip(s, n: int) -> str:
    """``s`` within the schema's bound of n characters (server.responses.ModelCard)."""
    s = str(s)
    return s if len(s) <= n else s[: n - 1] + "…"
