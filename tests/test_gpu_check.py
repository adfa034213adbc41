"""bench/gpu_check.py at its tiny size on the CPU: every step of the eager configurations measured through the real
SD-VAE path (diffusers' AutoencoderKL saved and loaded back), the CUDA-graph ones skipped with the reason, and a
budget too small for the costlier steps leaving a JSON that says which were skipped or cut and why."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("diffusers", reason="the GPU check loads the SD-VAE through the `official` extra: "
                                        "pip install -e '.[official]' (make install brings it)")

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "gpu_check.py"
STEPS = ("drive_step", "rollout16_ddim2", "rollout16_ddpm250", "rank32", "cem_official")


def gpu_check(out: Path, *flags) -> dict:
    subprocess.run([sys.executable, str(SCRIPT), "--tiny", "--out", str(out), *flags], check=True,
                   capture_output=True, text=True, timeout=300)
    return json.loads(out.read_text())


@pytest.mark.slow
def test_the_tiny_check_measures_every_step_on_the_cpu(tmp_path):
    result = gpu_check(tmp_path / "gpu_check.json")
    assert result["machine"]["device"] == "cpu" and result["sizes"]["model"] == "CDiT-Ti/2"
    assert set(result["configs"]) == {"eager-bf16", "graphs-bf16", "eager-fp32", "graphs-fp32"}
    for graphs in ("graphs-bf16", "graphs-fp32"):
        assert result["configs"][graphs] == {"skipped": "CUDA graphs need a CUDA device"}
    for eager in ("eager-bf16", "eager-fp32"):
        rows = result["configs"][eager]
        assert all(rows[step]["seconds"] > 0 for step in STEPS), rows
        assert rows["drive_step"]["warm_up_s"] > 0 and "warm_up_s" not in rows["rank32"]   # eager: only the first
        assert rows["rollout16_ddpm250"]["table5_s"] == 30.3 and rows["peak_rss_gib"] > 0
        assert rows["cem_official"]["ddpm250_estimate_s"] == pytest.approx(rows["cem_official"]["seconds"] * 125,
                                                                          rel=0.01)


@pytest.mark.slow
def test_a_spent_budget_says_what_it_left_out(tmp_path):
    result = gpu_check(tmp_path / "gpu_check.json", "--budget-s", "0.001")
    for eager in ("eager-bf16", "eager-fp32"):   # each configuration tries its first step, is cut, and goes on
        rows = result["configs"][eager]
        assert rows["drive_step"] == {"cut": "no time left"} and not set(STEPS[1:]) & set(rows), rows
