"""Seeding XLA's per-fusion GPU autotune results into the persistent cache
(`telegate_jax.jax_cache`): exported entries come back byte for byte, present ones are
kept, another jaxlib's archive is left alone, and a damaged archive is refused by name."""

import json
import os
import subprocess
import sys
import zipfile

import pytest

from telegate_jax import jax_cache

# names as XLA writes them: older builds the web-safe base64 of a SHA-256, then .textproto;
# jaxlib 0.11 a folder per device and build, then a binary protobuf per fusion
ENTRIES = {"q0aZ-3_kV1bT2xYw9PzL8mNcR4sH6uJeG5fD7oIpAtE=.textproto": b"config { block_m: 64 }\n",
           "Zx81-Lm_0aQ2wE3rT4yU5iO6pA7sD8fG9hJ0kLzXcVb=.textproto": b"gemm { algorithm: 7 }\n",
           "ed0e56ab8b2a0ecb/0ca94e82701348a96ee70848c857a727.pb": b"\x0a\x02\x08\x40\xff\x00",
           "ed0e56ab8b2a0ecb/c449f8e623637950b3bab97ebee374dc.pb": b"\x12\x03\x10\x07\x80"}


def fake_cache(root):
    folder = root / jax_cache.AUTOTUNE_SUBDIR
    (folder / "tmp").mkdir(parents=True)    # XLA's own temporary folder: not an entry
    (folder / "tmp" / "c449f8e623637950b3bab97ebee374dc.pb").write_bytes(b"half")
    for name, data in ENTRIES.items():
        (folder / name).parent.mkdir(exist_ok=True)
        (folder / name).write_bytes(data)
    return root


def entries_of(cache):
    folder = cache / jax_cache.AUTOTUNE_SUBDIR
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in jax_cache.autotune_entries(cache)}


@pytest.fixture
def archive(tmp_path):
    out = tmp_path / "autotune.zip"
    manifest = jax_cache.export_autotune(fake_cache(tmp_path / "made"), out, note="test")
    assert manifest["entries"] == 4 and manifest["jaxlib"] == jax_cache.jaxlib_version()
    return out


def test_exported_entries_seed_an_empty_cache_byte_for_byte_and_keep_present_ones(tmp_path, archive):
    fresh = tmp_path / "fresh"
    assert jax_cache.seed_autotune(fresh, archive) == 4
    folder = fresh / jax_cache.AUTOTUNE_SUBDIR
    assert entries_of(fresh) == ENTRIES
    assert sorted(p.name for p in folder.rglob("*") if p.is_file()) == sorted(
        n.split("/")[-1] for n in ENTRIES)      # no temporary file left behind
    assert jax_cache.seed_autotune(fresh, archive) == 0
    # entries the machine tuned itself win over the archive's
    names = list(ENTRIES)
    for name in names[0], names[2]:
        (folder / name).write_bytes(b"tuned here")
    (folder / names[1]).unlink()
    (folder / names[3]).unlink()
    assert jax_cache.seed_autotune(fresh, archive) == 2
    assert entries_of(fresh) == dict(ENTRIES, **{names[0]: b"tuned here", names[2]: b"tuned here"})


def test_another_jaxlibs_archive_is_not_used(tmp_path, archive, capsys):
    assert jax_cache.seed_autotune(tmp_path / "fresh", archive, version="0.0.1") == 0
    assert not (tmp_path / "fresh" / jax_cache.AUTOTUNE_SUBDIR).exists()
    assert "not used" in capsys.readouterr().err


def test_a_damaged_archive_is_refused_naming_the_file(tmp_path, archive):
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(archive.read_bytes()[:-40])
    with pytest.raises(ValueError, match="truncated.zip"):
        jax_cache.seed_autotune(tmp_path / "a", truncated)
    bare = tmp_path / "bare.zip"
    with zipfile.ZipFile(bare, "w") as z:
        z.writestr(next(iter(ENTRIES)), "x")
    with pytest.raises(ValueError, match="bare.zip: no MANIFEST.json"):
        jax_cache.seed_autotune(tmp_path / "b", bare)
    escaping = tmp_path / "escaping.zip"
    with zipfile.ZipFile(escaping, "w") as z:
        z.writestr(jax_cache.MANIFEST, json.dumps({"jaxlib": jax_cache.jaxlib_version()}))
        z.writestr(next(iter(ENTRIES)), "config {}\n")
        z.writestr("../outside.textproto", "config {}\n")
    with pytest.raises(ValueError, match="escaping.zip: '../outside.textproto'"):
        jax_cache.seed_autotune(tmp_path / "c" / "cache", escaping)
    assert not (tmp_path / "c").exists()      # checked before anything is written
    for bad in ("ab/../../outside.pb", "/abs/0ca94e82.pb", "a/b/0ca94e82.pb", "tmp/0ca94e82.pb",
                "ed0e56ab/notes.txt"):
        assert not jax_cache.is_entry_name(bad), bad


def test_archives_of_two_gpus_merge_into_one_that_seeds_both(tmp_path, archive):
    other = tmp_path / "other"
    folder = other / jax_cache.AUTOTUNE_SUBDIR / "3f1c0d9e2b7a4c55"
    folder.mkdir(parents=True)
    (folder / "9e107d9d372bb6826bd81d3542a419d6.pb").write_bytes(b"\x0a\x01\x02")
    second = tmp_path / "second.zip"
    jax_cache.export_autotune(other, second)
    assert jax_cache.main(["merge-autotune", str(tmp_path / "both.zip"), str(archive), str(second)]) == 0
    fresh = tmp_path / "fresh"
    assert jax_cache.seed_autotune(fresh, tmp_path / "both.zip") == 5
    assert entries_of(fresh) == dict(ENTRIES, **{
        "3f1c0d9e2b7a4c55/9e107d9d372bb6826bd81d3542a419d6.pb": b"\x0a\x01\x02"})
    with zipfile.ZipFile(tmp_path / "both.zip") as z:
        manifest = json.loads(z.read(jax_cache.MANIFEST))
    assert manifest["entries"] == 5 and len(manifest["parts"]) == 2
    # archives of two jaxlibs do not merge
    old = tmp_path / "old.zip"
    with zipfile.ZipFile(old, "w") as z:
        z.writestr(jax_cache.MANIFEST, json.dumps({"jaxlib": "0.0.1", "device": "GPU"}))
    with pytest.raises(ValueError, match="old.zip: jaxlib 0.0.1"):
        jax_cache.merge_autotune(tmp_path / "x.zip", [archive, old])
    assert not (tmp_path / "x.zip").exists()


def test_export_of_a_cache_without_entries_says_so(tmp_path, capsys):
    assert jax_cache.main(["export-autotune", str(tmp_path / "x.zip"), "--cache", str(tmp_path)]) == 1
    assert "no autotune entries" in capsys.readouterr().err
    assert not (tmp_path / "x.zip").exists()


def test_enable_seeds_from_the_named_archive_and_off_turns_it_off(tmp_path, archive):
    def enable(cache, source):
        env = dict(os.environ, TELEGATE_JAX_CACHE=str(cache), TELEGATE_XLA_AUTOTUNE=source,
                   JAX_PLATFORMS="cpu")
        return subprocess.run([sys.executable, "-c", "from telegate_jax import jax_cache; "
                               "jax_cache.enable()"], env=env, capture_output=True, text=True, timeout=120)

    proc = enable(tmp_path / "on", str(archive))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert entries_of(tmp_path / "on") == ENTRIES
    proc = enable(tmp_path / "off", "off")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert jax_cache.autotune_entries(tmp_path / "off") == []
    proc = enable(tmp_path / "missing", str(tmp_path / "nowhere.zip"))
    assert proc.returncode != 0 and "nowhere.zip: no such file" in proc.stderr


def test_every_shipped_archive_is_whole_and_of_the_jaxlib_its_name_says():
    shipped = sorted(jax_cache.SHIPPED_DIR.glob("jaxlib-*.zip"))
    for path in shipped:
        with zipfile.ZipFile(path) as z:
            assert z.testzip() is None, path
            manifest = json.loads(z.read(jax_cache.MANIFEST))
            names = [n for n in z.namelist() if n != jax_cache.MANIFEST]
        assert path.name == f"jaxlib-{manifest['jaxlib']}.zip"
        assert manifest["entries"] == len(names) > 0 and jax_cache.archive_devices(manifest)
        assert all(jax_cache.is_entry_name(n) for n in names), path
