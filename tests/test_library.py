"""MotionLibrary: concatenation, segments, history/future clamping, categories, save/load."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from telegate_jax import robot
from telegate_jax.motion import formats, kinematics, library
from telegate_jax.motion.formats import MotionFormatError


def _clip(name, seconds, category, fps=50.0, phase=0.0):
    T = int(round(seconds * fps)) + 1
    t = np.arange(T) / fps
    joints = np.tile(robot.DEFAULT_JOINT_POS, (T, 1))
    joints[:, 3] += 0.2 * np.sin(t + phase)
    pos = np.stack([0.3 * t, 0 * t, 0.78 + 0 * t], -1)
    quat = np.tile([1.0, 0, 0, 0], (T, 1))
    return kinematics.make_clip(name, pos, quat, joints, fps, category=category)


@pytest.fixture(scope="module")
def lib():
    clips = [_clip("walk_a", 3.0, "walk"), _clip("jump_b", 23.0, "jump", phase=1.0),
             _clip("dance_c", 10.0, "dance")]
    return library.build_library(clips)


def test_clip_table_and_frames(lib):
    assert lib.num_clips == 3
    np.testing.assert_array_equal(lib.clip_length, [151, 1151, 501])
    np.testing.assert_array_equal(lib.clip_start, [0, 151, 1302])
    assert lib.num_frames == 151 + 1151 + 501
    np.testing.assert_array_equal(lib.frame_clip[[0, 150, 151, 1301, 1302]], [0, 0, 1, 1, 2])
    assert [robot.CATEGORIES[c] for c in lib.clip_category] == ["walk", "jump", "dance"]
    assert [robot.EXPERT_GROUPS[g] for g in lib.clip_group] == ["walk_run", "jump", "dance_fight"]


def test_segments_are_at_most_10s_overlap_1s_and_cover_each_clip(lib):
    for c in range(lib.num_clips):
        rows = np.flatnonzero(lib.seg_clip == c)
        start, length = lib.seg_start[rows], lib.seg_length[rows]
        assert (length <= 501).all()  # 10 s at 50 Hz, both ends
        assert start[0] == lib.clip_start[c]
        assert start[-1] + length[-1] == lib.clip_start[c] + lib.clip_length[c]
        ends = start + length
        assert (ends[:-1] - start[1:] >= 50).all()  # >= 1 s overlap
    jump = np.flatnonzero(lib.seg_clip == 1)
    assert len(jump) == 3  # 23 s -> three 10 s windows
    assert (lib.seg_group[jump] == robot.group_index("jump")).all()


def test_history_and_future_clamp_to_the_clip(lib):
    start = int(lib.clip_start[1])
    end = start + int(lib.clip_length[1]) - 1
    np.testing.assert_array_equal(library.history_indices(lib, start + 7),
                                  [start, start, start + 2, start + 6, start + 7])
    np.testing.assert_array_equal(library.future_indices(lib, end - 7), [end - 2, end, end])
    mid = start + 100
    np.testing.assert_array_equal(library.history_indices(lib, mid), mid + np.array([-20, -10, -5, -1, 0]))
    # the same under jit with the library as an argument (a pytree, not a constant)
    f = jax.jit(lambda L, t: library.future_indices(L, t))
    out = f(lib.to_device(), jnp.array([mid, end]))
    np.testing.assert_array_equal(out, [[mid + 5, mid + 10, mid + 20], [end, end, end]])


def test_library_is_a_pytree_of_arrays_with_static_metadata(lib):
    leaves = jax.tree_util.tree_leaves(lib)
    assert all(isinstance(x, np.ndarray) for x in leaves)
    assert len(leaves) == 18
    dev = lib.to_device()
    assert dev.clip_names == lib.clip_names and dev.fps == 50.0


def test_select_groups(lib):
    sub = lib.select_groups(["walk_run", "jump"])
    assert sub.clip_names == ("walk_a", "jump_b")
    with pytest.raises(ValueError, match="no clip"):
        lib.select_groups(["fall_getup"])


def test_save_load_roundtrip_and_corrupt_file(lib, tmp_path):
    path = tmp_path / "lib.npz"
    library.save(lib, path)
    back = library.load(path)
    assert back.clip_names == lib.clip_names
    for a, b in zip(jax.tree_util.tree_leaves(lib), jax.tree_util.tree_leaves(back), strict=True):
        np.testing.assert_array_equal(a, b)
    assert library.is_library_file(path)
    assert library.load_motions(path).num_segments == lib.num_segments
    broken = tmp_path / "broken.npz"
    broken.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(MotionFormatError, match="broken.npz: npz: not a readable"):
        library.load(broken)


def test_categories_from_manifest_npz_field_and_name_rules(tmp_path):
    for name, cat in (("a.npz", "run"), ("b.npz", "jump")):
        formats.write_npz(_clip(name[0], 2.0, cat), tmp_path / name)
    # manifest beats the file's own field
    (tmp_path / "manifest.json").write_text(json.dumps({"clips": {"a.npz": {"category": "walk"}}}))
    lib = library.load_motions(tmp_path)
    assert [robot.CATEGORIES[c] for c in lib.clip_category] == ["walk", "jump"]
    assert library.category_from_name("J_Dance18_TikTok") == "dance"
    assert library.category_from_name("M_ShortMove14") == "martial_arts"
    assert library.category_from_name("B_HandsChop") == "martial_arts"
    assert library.category_from_name("B_LongKarate") == "martial_arts"
    assert library.category_from_name("B_StretchDance") == "dance"
    assert library.category_from_name("mystery_take") is None
    clip = _clip("x", 2.0, None)
    formats.write_npz(clip, tmp_path / "other" / "mystery_take.npz")
    with pytest.raises(MotionFormatError, match="mystery_take.npz: category: unknown"):
        library.load_motions(tmp_path / "other")


def test_g1_moves_folder_loads_with_categories(g1_moves):
    files = sorted((g1_moves / "csv").glob("M_ShortMove1*.csv"))[:2]
    lib = library.load_motions(files, fps=60)
    assert lib.num_clips == 2 and lib.fps == 50.0
    assert set(lib.clip_category.tolist()) == {robot.category_index("martial_arts")}



def test_synthetic_library_asked_for_at_once_is_generated_once(tmp_path):
    """Two processes asking for the same uncached synthetic library at once (two runs
    started side by side on a fresh machine): one generates it, the other waits and
    reads the same library."""
    import os
    import subprocess
    import sys

    script = (
        "import hashlib, numpy as np\n"
        "from telegate_jax.motion.library import default_library\n"
        "if __name__ == '__main__':\n"
        "    made = []\n"
        "    lib = default_library(minutes=0.3, seed=5, progress=lambda *a: made.append(a))\n"
        "    digest = hashlib.sha256(np.asarray(lib.joint_pos).tobytes()).hexdigest()\n"
        "    print('generated' if made else 'read', digest)\n")
    env = {**os.environ, "TELEGATE_DATA": str(tmp_path), "JAX_PLATFORMS": "cpu"}
    procs = [subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    results = []
    for proc in procs:
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-2000:]
        results.append(out.split()[-2:])
    assert sorted(how for how, _ in results) == ["generated", "read"], results
    assert results[0][1] == results[1][1]


def test_an_unguarded_script_gets_an_error_not_a_deadlock(tmp_path):
    """A script asking for the library at its top level (no `__main__` guard): the
    generator's worker processes re-import it, and without the check the re-import waited
    forever for the cache lock its parent held. It must fail fast, saying what to do."""
    import os
    import subprocess
    import sys

    from telegate_jax.motion.synth import library as synth_library

    if synth_library._available_cpus() < 2:
        pytest.skip("one CPU: the generator runs in-process, with no workers to re-import")
    script = tmp_path / "unguarded.py"
    script.write_text("from telegate_jax.motion.library import default_library\n"
                      "default_library(minutes=0.2, seed=3)\n")
    env = {**os.environ, "TELEGATE_DATA": str(tmp_path / "data"), "JAX_PLATFORMS": "cpu"}
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env,
                       timeout=300)
    assert p.returncode != 0
    assert 'if __name__ == "__main__":' in p.stderr.strip().splitlines()[-1], p.stderr[-2000:]


def test_the_synthetic_cache_is_named_by_the_generator_version(tmp_path, monkeypatch):
    """A changed generator (a new VERSION) must not read the clips an older one cached."""
    from telegate_jax.motion.synth import library as synth_library

    monkeypatch.setenv("TELEGATE_DATA", str(tmp_path))
    now = library.synthetic_cache_dir(6.0, 0)
    monkeypatch.setattr(synth_library, "VERSION", synth_library.VERSION + 1)
    later = library.synthetic_cache_dir(6.0, 0)
    assert now != later and now.parent == later.parent == tmp_path / "synth"
    assert f"v{synth_library.VERSION}_" in later.name


def test_a_runs_synth_version_picks_the_generator(monkeypatch):
    """`--config.synth_version` reaches the synthetic library; a config from before the
    field existed gets version 1, the generator it was trained on."""
    from telegate_jax.stages import expert

    asked = []
    monkeypatch.setattr(library, "default_library", lambda **kw: asked.append(kw["version"]))
    cfg = expert.expert_config()
    cfg.synth_version = 2
    library.config_library(cfg)
    del cfg["synth_version"]
    library.config_library(cfg)
    assert asked == [2, 1]


def test_lower_legs_contacts_are_refused_for_motions_with_fall_clips(lib):
    """The fast recipe trains in the lower legs' floor contacts; a library holding
    fall_getup clips (which lie on the floor) needs the whole scene: a clear error naming
    the fix, and no error for the whole scene or a library without such clips."""
    from telegate_jax.stages import expert

    cfg = expert.expert_config(groups=("walk_run", "dance_fight", "jump"))
    assert cfg.env.contacts == "lower_legs"
    expert.check_contacts(cfg, lib)                      # walk, jump, dance: fine
    falls = library.build_library([_clip("walk_a", 3.0, "walk"), _clip("fall_d", 4.0, "fall_recovery")])
    with pytest.raises(ValueError, match="fall_getup clips.*--config.env.contacts=whole"):
        expert.check_contacts(cfg, falls)
    cfg.env.contacts = "whole"
    expert.check_contacts(cfg, falls)
    assert expert.expert_config(groups=robot.EXPERT_GROUPS).env.contacts == "whole"
