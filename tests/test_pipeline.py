"""The one-command pipeline's wiring (each stage it calls is tested on its own elsewhere)."""

import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest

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


def test_a_stage_is_skipped_only_while_its_command_and_inputs_are_unchanged(tmp_path, capsys):
    pl = _pipeline()
    src = tmp_path / "in.txt"
    src.write_text("a")
    stamp = tmp_path / "stage" / pl.STAMP
    out = tmp_path / "out.txt"
    cmd = [sys.executable, "-c", f"open({str(out)!r}, 'a').write('x')"]
    pl.run_stage("s", cmd, False, stamp, [src])
    pl.run_stage("s", cmd, False, stamp, [src])  # unchanged: skipped
    assert out.read_text() == "x" and "s: up to date" in capsys.readouterr().out
    os.utime(src, (stamp.stat().st_mtime + 5,) * 2)  # the input changed after the stage ran
    pl.run_stage("s", cmd, False, stamp, [src])
    assert out.read_text() == "xx"
    pl.run_stage("s", cmd + ["--other"], False, stamp, [src])  # another command runs again
    assert out.read_text() == "xxx"
    assert not pl.up_to_date(stamp, cmd + ["--other"], [src, tmp_path / "missing"])
    failing = [sys.executable, "-c", "raise SystemExit(3)"]
    with pytest.raises(SystemExit, match="stage 's' failed"):
        pl.run_stage("s", failing, False, stamp, [src])
    assert not stamp.exists()  # a failed stage leaves no stamp behind
