"""The hallucination meter in the explorer: a rollout's spread over its S samples, read against the hosted model's
calibration (docs/meter.md). Where there is no truth (a user's dataset, an uploaded image, an official checkpoint)
the spread is the only word on a frame: the calibration turns it into an expected error and a flag, measured on
the validation world (`nwm eval --meter`, nwm.evaluation.meter, which also owns what a spread is)."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from nwm.evaluation.meter import frame_spreads

CALIBRATION_FILE = "meter.json"   # beside a shipped model's weights: checkpoints/<name>/meter.json
DEFAULT_SAMPLES = 4               # the meter's S for a model with no calibration (what the page's cost line states)
UNCALIBRATED = ("not calibrated for this model: the spread is shown, but no expected error and no flag (calibrate "
                "one with `nwm eval --meter --meter-calibration FILE` on a validation world)")


@dataclass(frozen=True)
class Calibration:
    """What `nwm eval --meter` chose on a validation world for one model: S, the spread, the flag's threshold and
    the curve from spread to expected PSNR (its bins' mean spreads and mean PSNRs)."""
    model: str
    samples: int
    spread: str
    threshold: float
    spread_means: tuple
    expected_psnr: tuple
    calibrated_on: str
    record: str
    sampler: str = ""   # e.g. "ddim2": the rollouts it was measured on

    @classmethod
    def read(cls, path: Path) -> "Calibration":
        d = json.loads(Path(path).read_text())
        points = [(s, p) for s, p in zip(d["spread_means"], d["expected_psnr"]) if s is not None and p is not None]
        return cls(model=d["model"], samples=int(d["samples"]), spread=d["spread"], threshold=float(d["threshold"]),
                   spread_means=tuple(s for s, _ in points), expected_psnr=tuple(p for _, p in points),
                   calibrated_on=d["calibrated_on"], record=d.get("record", ""), sampler=d.get("sampler", ""))

    def expected(self, spread: np.ndarray) -> np.ndarray:
        """Expected PSNR [dB] of frames of these spreads: the curve, linear between its bins, flat beyond."""
        return np.interp(spread, self.spread_means, self.expected_psnr)


@lru_cache(maxsize=8)
def calibration_for(model_name: str) -> Optional[Calibration]:
    """The shipped calibration of a model (None: it has none, or the file is not this model's)."""
    from nwm.checkpoints import CheckpointError, resolve_shipped
    try:
        entry = resolve_shipped(model_name)
    except (CheckpointError, ValueError):
        return None
    weights = next(iter(entry.get("components", {}).values()), None)
    path = Path(weights["path"]).parent / CALIBRATION_FILE if weights else None
    if path is None or not path.is_file():
        return None
    calibration = Calibration.read(path)
    return calibration if calibration.model == model_name else None


def card_entry(model_name: str) -> dict:
    """The model card's word on the meter: its calibration (S, spread, threshold, where it was measured), or why
    there is none; the page reads S from it."""
    c = calibration_for(model_name)
    if c is None:
        return {"calibrated": False, "samples": DEFAULT_SAMPLES, "note": UNCALIBRATED}
    return {"calibrated": True, "samples": c.samples, "spread": c.spread, "threshold": c.threshold,
            "calibrated_on": c.calibrated_on, "record": c.record}


@dataclass
class MeterReading:
    """The meter on one rollout: each frame's spread over the samples, and where calibrated for this S, the
    expected PSNR and the frames flagged as likely hallucinations."""
    samples: int
    spread_kind: str
    spread: list
    expected_psnr: Optional[list] = None
    flagged: list = field(default_factory=list)
    threshold: Optional[float] = None
    calibrated_on: Optional[str] = None
    note: Optional[str] = None

    def to_json(self) -> dict:
        return dict(self.__dict__)


def read(pred: np.ndarray, latents: torch.Tensor, calibration: Optional[Calibration],
         sampler: str = "") -> MeterReading:
    """The meter on a rollout's S samples: ``pred`` (S, P, H, W, 3) uint8 frames, ``latents`` (S, P, C, h, w),
    rolled out with ``sampler`` ("ddim2"; another than the calibration's makes its expected error approximate)."""
    s = int(pred.shape[0])
    levels = torch.from_numpy(pred).permute(0, 1, 4, 2, 3).float()               # (S, P, 3, H, W)
    kind = calibration.spread if calibration else "pixel_std"
    spread = frame_spreads(latents.float().cpu(), levels, s)[kind].numpy()
    reading = MeterReading(samples=s, spread_kind=kind, spread=[round(float(v), 4) for v in spread])
    if calibration is None:
        reading.note = UNCALIBRATED
    elif s != calibration.samples:
        reading.note = (f"calibrated for {calibration.samples} samples, this rollout has {s}: the spread is shown, "
                        f"but no expected error and no flag (roll out with {calibration.samples} samples)")
    else:
        reading.expected_psnr = [round(float(v), 2) for v in calibration.expected(spread)]
        reading.flagged = np.flatnonzero(spread >= calibration.threshold).tolist()
        reading.threshold, reading.calibrated_on = calibration.threshold, calibration.calibrated_on
        if sampler and calibration.sampler and sampler != calibration.sampler:
            reading.note = (f"calibrated at {calibration.sampler}, this rollout ran {sampler}: the expected error "
                            "and the flag are approximate")
    return reading
