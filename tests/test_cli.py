"""The `nwm` command's parts that need no trained model."""
from nwm.cli import main
from nwm.doctor_cli import doctor_report


def test_doctor_reports_every_component_with_what_its_absence_disables(capsys):
    rows = doctor_report()
    names = [r[0] for r in rows]
    assert any(n.startswith("torch ") for n in names)
    for needle in ("CUDA", "diffusers", "SD-VAE", "official NWM weights", "LPIPS", "shipped"):
        assert any(needle in n for n in names), needle
    assert all(isinstance(note, str) and note for _, _, note in rows)
    assert main(["doctor"]) == 0
    assert "official NWM weights" in capsys.readouterr().out
