"""The one-command pipeline's wiring (each stage it calls is tested on its own elsewhere)."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _pipeline():
    spec = importlib.util.spec_from_file_location("pipeline", ROOT / "experiments" / "pipeline.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_dry_run_lists_every_stage_in_order_with_the_experts_wired_into_the_gate(tmp_path, capsys):
    out = tmp_path / "pl"
    assert _pipeline().main(["--out", str(out), "--dry-run"]) == 0
    stages = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("== ")]
    names = [ln[3:].split(":")[0] for ln in stages]
    assert names == ["expert walk_run", "expert dance_fight", "expert fall_getup", "expert jump",
                     "gate", "evaluate", "export", "teleop"]
    experts = ",".join(str(out / "experts" / g) for g in ("walk_run", "dance_fight", "fall_getup", "jump"))
    assert f"--config.experts={experts}" in stages[4]
    assert "--config.groups=jump" in stages[3] and "smoke.py" in stages[3]
    assert stages[5].count("--run ") == 5 and "telegate_jax.export" in stages[6]
    assert not out.exists()  # a dry run writes nothing


def test_finished_stages_are_skipped_and_interrupted_ones_resume(tmp_path, capsys):
    pl = _pipeline()
    out = tmp_path / "pl"
    done = out / "experts" / "walk_run"
    done.mkdir(parents=True)
    (done / "summary.json").write_text(json.dumps({"interrupted": False}))
    halted = out / "experts" / "dance_fight"
    (halted / "checkpoints" / "3").mkdir(parents=True)
    (halted / "summary.json").write_text(json.dumps({"interrupted": True}))
    dead = out / "experts" / "fall_getup"  # died before its first checkpoint
    dead.mkdir(parents=True)
    (dead / "metrics.csv").write_text("update\n1\n")
    assert pl.finished(done) and not pl.finished(halted) and not pl.finished(dead)
    assert pl.continue_flags(halted, dry_run=False) == ["--resume"]
    assert pl.continue_flags(dead, dry_run=False) == [] and not dead.exists()
    assert pl.main(["--out", str(out), "--dry-run"]) == 0
    printed = capsys.readouterr().out
    assert "expert walk_run: finished run" in printed and "== expert walk_run: /" not in printed
