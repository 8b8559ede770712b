"""Turn on JAX's persistent compilation cache (CLIs and tests call `enable()`), and seed
XLA's GPU autotune results into it.

The cache lives in $TELEGATE_JAX_CACHE, else $XDG_CACHE_HOME/telegate_jax/jax, else
~/.cache/telegate_jax/jax. Compiling the MJX step takes minutes on a 2-core CPU; a
warm cache turns that into seconds for every later process.

On a GPU most of a cold compile is XLA's autotuning: it times candidate kernels for
every matmul fusion and keeps the fastest. jax points XLA's per-fusion autotune cache
at `<cache>/xla_gpu_per_fusion_autotune_cache_dir`: one small file per fusion, named by a
hash of the GPU model's description and the fusion's HLO (older XLA: `<hash>.textproto`;
jaxlib 0.11: `<hash of the device and build>/<hash>.pb`, a binary protobuf). Those results hold on every
machine with the same GPU model and XLA build, so the package may ship them
(`xla_autotune/jaxlib-<version>.zip`, made with `python -m telegate_jax.jax_cache
export-autotune`), and `enable()` copies in the entries the cache lacks. A fresh machine
then compiles with autotuning on but skips the timing of the fusions the archive holds;
the others are tuned as before. Entries of another card or config never match a key, so
they are never read. $TELEGATE_XLA_AUTOTUNE names another archive, or `off` for none.
XLA fails a compile on an entry it cannot parse and promises no compatibility of these
files across its versions, so an archive serves only the jaxlib that made it.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
import zipfile
import zlib
from pathlib import Path

# jax's name for the folder inside the cache dir (jax._src.compiler), and the setting
# that turns it on (its default)
AUTOTUNE_SUBDIR = "xla_gpu_per_fusion_autotune_cache_dir"
SHIPPED_DIR = Path(__file__).resolve().parent / "xla_autotune"
MANIFEST = "MANIFEST.json"


def cache_dir() -> Path:
    env = os.environ.get("TELEGATE_JAX_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "telegate_jax" / "jax"


def enable(path: str | os.PathLike | None = None) -> Path:
    import jax

    where = Path(path) if path else cache_dir()
    where.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(where))
    # cache everything that took noticeable time to compile, whatever its size
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # a jax without the setting has no per-fusion folder to seed
    caches = getattr(jax.config, "jax_persistent_cache_enable_xla_caches", "") or ""
    source = autotune_source()
    if source is not None and (caches == "all" or AUTOTUNE_SUBDIR in caches):
        seed_autotune(where, source)
    return where


def jaxlib_version() -> str:
    import jaxlib.version

    return jaxlib.version.__version__


def shipped_autotune(version: str | None = None) -> Path:
    return SHIPPED_DIR / f"jaxlib-{version or jaxlib_version()}.zip"


def autotune_source() -> Path | None:
    """The archive `enable()` seeds from: $TELEGATE_XLA_AUTOTUNE (a path, or `off`), else
    the package's own for the running jaxlib, else None."""
    env = os.environ.get("TELEGATE_XLA_AUTOTUNE", "")
    if env.lower() in ("off", "0", "none"):
        return None
    if env:
        if not Path(env).is_file():
            raise FileNotFoundError(f"TELEGATE_XLA_AUTOTUNE={env}: no such file (a path to an "
                                    "archive of `python -m telegate_jax.jax_cache export-autotune`, or off)")
        return Path(env)
    shipped = shipped_autotune()
    return shipped if shipped.is_file() else None


# XLA names an entry by a hash of its key: older builds write `<base64 SHA-256>.textproto`
# (autotuner_util.cc), jaxlib 0.11 `<16 hex>/<32 hex>.pb`; its own temporary files go to a
# tmp/ folder, and ours are dot-files, so neither matches
ENTRY_DIR = re.compile(r"^[A-Za-z0-9_\-]+$")
ENTRY_FILE = re.compile(r"^[A-Za-z0-9_\-+=]+\.(textproto|pb)$")


def is_entry_name(name: str) -> bool:
    """An archive member or a path relative to the autotune folder that names an entry:
    a file, alone or in one folder, never `..` or absolute."""
    parts = name.split("/")
    if len(parts) > 2 or not ENTRY_FILE.match(parts[-1]):
        return False
    return len(parts) == 1 or (ENTRY_DIR.match(parts[0]) is not None and parts[0] != "tmp")


def read_manifest(archive: zipfile.ZipFile, source: Path) -> dict:
    try:
        manifest = json.loads(archive.read(MANIFEST))
    except KeyError:
        raise ValueError(f"{source}: no {MANIFEST}; not an archive of "
                         "`python -m telegate_jax.jax_cache export-autotune`") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{source}: unreadable {MANIFEST} ({e})") from None
    if not isinstance(manifest, dict) or "jaxlib" not in manifest:
        raise ValueError(f"{source}: {MANIFEST} names no jaxlib version")
    return manifest


def archive_entries(archive: zipfile.ZipFile, source: Path) -> list[str]:
    """The archive's entry names, all checked before any is used."""
    names = [n for n in archive.namelist() if n != MANIFEST]
    for name in names:
        if not is_entry_name(name):
            raise ValueError(f"{source}: {name!r} is not an autotune entry's name")
    return names


def seed_autotune(cache: str | os.PathLike, source: str | os.PathLike,
                  version: str | None = None) -> int:
    """Copy into `cache`'s per-fusion autotune folder the entries of `source` that it
    lacks; returns how many. An archive of another jaxlib is skipped with a warning: XLA
    documents no compatibility of these files across its versions. A damaged archive
    raises ValueError naming it."""
    cache, source = Path(cache), Path(source)
    target = cache / AUTOTUNE_SUBDIR
    try:
        with zipfile.ZipFile(source) as archive:
            manifest = read_manifest(archive, source)
            running = version or jaxlib_version()
            if manifest["jaxlib"] != running:
                print(f"warning: {source} holds autotune results of jaxlib {manifest['jaxlib']}, "
                      f"this is {running}: not used", file=sys.stderr)
                return 0
            names = archive_entries(archive, source)
            target.mkdir(parents=True, exist_ok=True)
            have = set(entry_names(cache))
            added = 0
            for name in names:
                if name in have:
                    continue
                data = archive.read(name)   # the zip's CRC check refuses a damaged member
                if name.endswith(".textproto"):
                    try:
                        data.decode("utf-8")
                    except UnicodeDecodeError:
                        raise ValueError(f"{source}: {name} is not text; XLA would fail the "
                                         "compile on it") from None
                # write then rename, as XLA does, so that no reader sees half a file
                path = target / name
                path.parent.mkdir(exist_ok=True)
                tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
                tmp.write_bytes(data)
                os.replace(tmp, path)
                added += 1
    except (zipfile.BadZipFile, zlib.error, EOFError) as e:
        raise ValueError(f"{source}: not a readable autotune archive ({e})") from None
    return added


def entry_names(cache: str | os.PathLike) -> list[str]:
    """The cache's autotune entries, as paths relative to its autotune folder."""
    folder = Path(cache) / AUTOTUNE_SUBDIR
    if not folder.is_dir():
        return []
    return sorted(name for p in folder.rglob("*") if p.is_file()
                  and is_entry_name(name := p.relative_to(folder).as_posix()))


def autotune_entries(cache: str | os.PathLike) -> list[Path]:
    folder = Path(cache) / AUTOTUNE_SUBDIR
    return [folder / name for name in entry_names(cache)]


def device_kind() -> str:
    """The device this process computes on, named in an exported archive: the entries
    themselves do not say which GPU model tuned them."""
    import jax

    return jax.devices()[0].device_kind


def export_autotune(cache: str | os.PathLike, out: str | os.PathLike, note: str = "") -> dict:
    """Write the cache's per-fusion autotune entries to the archive `out` with a manifest
    (jaxlib version, entries per GPU model, date, `note`); returns the manifest."""
    entries = entry_names(cache)
    if not entries:
        raise ValueError(f"{Path(cache) / AUTOTUNE_SUBDIR}: no autotune entries (run a GPU "
                         "compile with this cache first)")
    manifest = {"jaxlib": jaxlib_version(), "entries": len(entries), "devices": [device_kind()],
                "created": time.strftime("%Y-%m-%d"), "note": note}
    folder = Path(cache) / AUTOTUNE_SUBDIR
    write_archive(out, manifest, {name: (folder / name).read_bytes() for name in entries})
    return manifest


def write_archive(out: str | os.PathLike, manifest: dict, entries: dict[str, bytes]) -> None:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr(MANIFEST, json.dumps(manifest, indent=1))
        for name in sorted(entries):
            archive.writestr(name, entries[name])
    os.replace(tmp, out)


def merge_autotune(out: str | os.PathLike, sources: list[str | os.PathLike], note: str = "") -> dict:
    """One archive of the entries of `sources`, all of one jaxlib: made on several GPU
    models, it serves each (XLA keys every entry by the GPU's description). Where two hold
    the same entry, the first source's is kept. Returns the manifest."""
    entries: dict[str, bytes] = {}
    manifests = []
    for source in map(Path, sources):
        try:
            with zipfile.ZipFile(source) as archive:
                manifest = read_manifest(archive, source)
                for name in archive_entries(archive, source):
                    entries.setdefault(name, archive.read(name))
        except (zipfile.BadZipFile, zlib.error, EOFError) as e:
            raise ValueError(f"{source}: not a readable autotune archive ({e})") from None
        if manifests and manifest["jaxlib"] != manifests[0]["jaxlib"]:
            raise ValueError(f"{source}: jaxlib {manifest['jaxlib']}, but {sources[0]} is of "
                             f"{manifests[0]['jaxlib']}; an archive serves one jaxlib")
        manifests.append(manifest)
    if not manifests:
        raise ValueError("merge-autotune: no archives given")
    devices = sorted({d for m in manifests for d in archive_devices(m)})
    merged = {"jaxlib": manifests[0]["jaxlib"], "entries": len(entries), "devices": devices,
              "created": time.strftime("%Y-%m-%d"), "note": note, "parts": manifests}
    write_archive(out, merged, entries)
    return merged


def archive_devices(manifest: dict) -> list[str]:
    # archives of the first export named a single "device"
    return list(manifest.get("devices") or [manifest.get("device", "unknown GPU")])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m telegate_jax.jax_cache", description=(
        "The persistent compilation cache: where it is, and XLA's GPU autotune results in it."))
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="the cache folder, its autotune entries and their source")
    info.add_argument("--cache", default=None)
    export = sub.add_parser("export-autotune", help="archive the cache's autotune entries "
                            "(default: the package's file for this jaxlib)")
    export.add_argument("out", nargs="?", default=None)
    export.add_argument("--cache", default=None)
    export.add_argument("--note", default="", help="what was compiled (configs, env counts)")
    merge = sub.add_parser("merge-autotune", help="one archive of several (e.g. made on two "
                           "GPU models) of the same jaxlib")
    merge.add_argument("out")
    merge.add_argument("sources", nargs="+")
    merge.add_argument("--note", default="")
    args = parser.parse_args(argv)
    cache = Path(args.cache) if getattr(args, "cache", None) else cache_dir()
    if args.command == "info":
        names = entry_names(cache)
        folders: dict[str, int] = {}
        for name in names:
            folder = name.split("/")[0] if "/" in name else "."
            folders[folder] = folders.get(folder, 0) + 1
        # XLA keeps one folder per card description: one the archive lacks means its
        # entries did not match this card
        print(f"cache: {cache}")
        print(f"autotune entries: {len(names)}"
              + "".join(f"; {f}: {n}" for f, n in sorted(folders.items())))
        source = autotune_source()
        if source is None:
            print(f"seeds autotune entries from: nothing (no archive for jaxlib {jaxlib_version()})")
        else:
            with zipfile.ZipFile(source) as archive:
                manifest = read_manifest(archive, source)
            print(f"seeds autotune entries from: {source} ({manifest.get('entries')} entries of "
                  f"jaxlib {manifest['jaxlib']}, tuned on {', '.join(archive_devices(manifest))})")
        return 0
    out = args.out or shipped_autotune()
    try:
        if args.command == "merge-autotune":
            manifest = merge_autotune(out, args.sources, args.note)
        else:
            manifest = export_autotune(cache, out, args.note)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"wrote {out}: {manifest['entries']} entries tuned on "
          f"{', '.join(archive_devices(manifest))}, jaxlib {manifest['jaxlib']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
