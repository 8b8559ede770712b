"""Synthetic motion library: feasibility, coverage, determinism, manifest.

One small library (1 minute, all six categories) is generated per module and
shared by the tests; a second seed and a rerun of the first check determinism.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from telegate_jax import robot
from telegate_jax.motion import checks, formats
from telegate_jax.motion.synth import CATEGORY_MINUTES, category_seconds, generate_library
from telegate_jax.motion.synth.library import _available_cpus

MINUTES = 1.0


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth_a")
    manifest = generate_library(out, minutes=MINUTES, seed=0)
    clips = {f: formats.load_clip(out / f) for f in manifest["clips"]}
    return out, manifest, clips


@pytest.fixture(scope="module")
def reports(lib):
    return {f: checks.analyse(c) for f, c in lib[2].items()}


def _bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_every_clip_passes_the_checks(reports):
    bad = {f: r.problems() for f, r in reports.items() if r.problems()}
    assert not bad


def test_all_categories_present_with_paper_shares(lib):
    _, manifest, clips = lib
    cats = {c.category for c in clips.values()}
    assert cats == set(robot.CATEGORIES)
    want = category_seconds(MINUTES)
    got = manifest["seconds_per_category"]
    for c in robot.CATEGORIES:
        # clips are 4-12 s (falls >= 8 s): small libraries round to whole clips
        assert got[c] == pytest.approx(want[c], abs=2.5), c
    assert sum(got.values()) == pytest.approx(60.0 * MINUTES, rel=0.1)
    assert set(CATEGORY_MINUTES) == set(robot.CATEGORIES)


def test_clip_lengths_and_rate(lib):
    for f, c in lib[2].items():
        assert c.fps == 50.0
        assert 4.0 - 1e-6 <= c.seconds <= 12.5, f


def test_same_seed_is_byte_identical(lib, tmp_path):
    out, _, _ = lib
    generate_library(tmp_path, minutes=MINUTES, seed=0, workers=1)  # other worker count too
    assert _bytes(tmp_path) == _bytes(out)


def test_other_seed_differs(lib, tmp_path):
    out, _, _ = lib
    generate_library(tmp_path, minutes=MINUTES, seed=1)
    a, b = _bytes(out), _bytes(tmp_path)
    common = set(a) & set(b) - {"manifest.json"}
    assert common and all(a[f] != b[f] for f in common)
    assert a["manifest.json"] != b["manifest.json"]


def test_refuses_to_overwrite(lib):
    out, _, _ = lib
    with pytest.raises(FileExistsError):
        generate_library(out, minutes=MINUTES, seed=0)


def test_categories_restrict_and_keep_total():
    secs = category_seconds(3.0, ["run", "jump"])
    assert set(secs) == {"run", "jump"}
    assert sum(secs.values()) == pytest.approx(180.0)
    assert secs["run"] / secs["jump"] == pytest.approx(24.0 / 16.0)
    with pytest.raises(ValueError):
        category_seconds(1.0, ["swim"])


def test_clips_start_and_end_standing(lib):
    for f, c in lib[2].items():
        for t in (0, -1):
            assert abs(c.root_pos[t, 2] - robot.DEFAULT_ROOT_HEIGHT) < 0.02, f
            assert np.abs(c.joint_pos[t] - robot.DEFAULT_JOINT_POS).max() < 0.2, f
            up = 1 - 2 * (c.root_quat[t, 1] ** 2 + c.root_quat[t, 2] ** 2)  # body z . world z
            assert up > 0.99, f


def test_flight_phases_in_run_and_jump(lib, reports):
    for f, c in lib[2].items():
        if c.category in ("run", "jump"):
            r = reports[f]
            assert r.flight_frames >= 5, f
            assert np.isfinite(r.flight_acc_error) and r.flight_acc_error < 0.1, f
        elif c.category in ("walk", "dance", "martial_arts", "fall_recovery"):
            assert reports[f].flight_frames == 0, f


def test_jump_apex_above_standing(lib):
    for f, c in lib[2].items():
        if c.category == "jump":
            apex = c.root_pos[:, 2].max() - robot.DEFAULT_ROOT_HEIGHT
            assert 0.1 <= apex <= 0.4, (f, apex)


def test_fall_clips_reach_the_floor(lib):
    falls = [c for c in lib[2].values() if c.category == "fall_recovery"]
    assert falls
    for c in falls:
        heights, _ = checks.geom_heights(c)
        assert 0.1 - 0.01 <= c.root_pos[:, 2].min() <= 0.2
        # something other than the feet rests on the floor (pelvis, hands, knees, back)
        model = checks._model()
        feet = [g for g in range(model.ngeom) if "foot" in (model.geom(g).name or "")]
        others = np.delete(heights, feet, axis=1)
        assert others.min() < 0.01


def test_manifest_matches_files(lib):
    out, manifest, clips = lib
    on_disk = json.loads((out / "manifest.json").read_text())
    assert on_disk == manifest
    npz = sorted(p.name for p in out.glob("*.npz"))
    assert npz == sorted(manifest["clips"])
    for f, entry in manifest["clips"].items():
        c = clips[f]
        assert entry["category"] == c.category == f.rsplit("_", 1)[0]
        assert entry["group"] == robot.GROUP_OF_CATEGORY[c.category]
        assert entry["seconds"] == pytest.approx(c.seconds, abs=1e-3)
        assert entry["seed"][0] == 0 and isinstance(entry["params"], dict)


def test_contact_sheet_renders_every_category(lib, tmp_path):
    import os

    if os.environ.get("MUJOCO_GL") not in ("osmesa", "egl"):
        pytest.skip("no offscreen OpenGL (install libosmesa6)")
    import matplotlib.image

    from telegate_jax.motion.synth.contact_sheet import contact_sheet

    out = tmp_path / "sheet.png"
    contact_sheet(lib[0], out, frames_per_clip=2)
    img = matplotlib.image.imread(out)
    assert img.shape[0] > 6 * 100 and img.shape[1] > 200  # six category rows
    assert img[..., :3].std() > 0.05  # a picture, not a blank canvas


def test_workers_are_not_forked_from_a_jax_process(tmp_path):
    """Training builds the library after JAX has started its threads: a forked child of a
    multithreaded process can deadlock (JAX warns at os.fork), so the pool must not fork."""
    import warnings

    import jax.numpy as jnp

    jnp.ones(2).block_until_ready()  # JAX's backend (and its threads) up in this process
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        generate_library(tmp_path, minutes=0.2, seed=0, categories=("walk",), workers=2)
    assert not [w for w in caught if "os.fork" in str(w.message)]
    assert list(tmp_path.glob("walk_*.npz"))


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs Linux CPU affinity")
def test_default_workers_follow_the_cpus_this_process_may_use():
    """One worker per CPU the process may run on (a container's limit, not the host's)."""
    code = ("import os; os.sched_setaffinity(0, {min(os.sched_getaffinity(0))}); "
            "from telegate_jax.motion.synth.library import _available_cpus; print(_available_cpus())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"
    assert _available_cpus() == len(os.sched_getaffinity(0))


def test_generator_version_2_changes_only_the_runs_speed_and_stance():
    """Version 2 draws the same run as version 1 with the speed's uniform draw mapped onto
    `RUN_SPEEDS[2]` and the stance shortened to `RUN_STANCE_TRAVEL[2]` of pelvis travel
    (every other draw, and every other category, unchanged)."""
    from telegate_jax.motion.synth import locomotion, make_synthetic_clip

    (lo1, hi1), (lo2, hi2) = locomotion.RUN_SPEEDS[1], locomotion.RUN_SPEEDS[2]
    _, p1, attempts1, _ = make_synthetic_clip("run", 0, 0, 4.0, version=1)
    _, p2, attempts2, _ = make_synthetic_clip("run", 0, 0, 4.0, version=2)
    assert attempts1 == attempts2 == 1
    assert lo2 <= p2["speed"] <= hi2
    u = (p1["speed"] - lo1) / (hi1 - lo1)
    assert p2["speed"] == pytest.approx(lo2 + u * (hi2 - lo2), abs=1e-3)   # rounded to 3 digits
    assert p1["yaw_rate"] == p2["yaw_rate"]
    stance = 2 * p2["Ts"] - p2["Tsw"]
    assert stance == 4 or stance * p2["speed"] / 50.0 <= locomotion.RUN_STANCE_TRAVEL[2]
    walk1, _, _, _ = make_synthetic_clip("walk", 0, 0, 4.0, version=1)
    walk2, _, _, _ = make_synthetic_clip("walk", 0, 0, 4.0, version=2)
    np.testing.assert_array_equal(walk1.joint_pos, walk2.joint_pos)


def test_unknown_generator_version_is_refused(tmp_path):
    from telegate_jax.motion import library

    with pytest.raises(ValueError, match=r"version 3: known versions are \(1, 2\)"):
        generate_library(tmp_path, minutes=0.1, version=3)
    with pytest.raises(ValueError, match="known versions"):
        library.synthetic_cache_dir(6.0, 0, 3)
    assert library.synthetic_cache_dir(6.0, 0, 2).name == "v2_seed0_6min"
