"""`generate_library`: the synthetic default data set, one npz per clip plus a manifest.

Determinism: the split of a category's minutes into clip lengths is drawn from
`SeedSequence([seed, category index])`, and every clip from its own
`SeedSequence([seed, category index, clip index, attempt])`, so the files do not
depend on the number of worker processes or their scheduling; the manifest has
no timestamps and is written with sorted keys.

Every clip is checked with `checks.analyse` before it is written. A clip that
breaks a bound is re-drawn with the next `attempt` (recorded in the manifest as
`attempts`); after `MAX_ATTEMPTS` the generation fails loudly rather than drop
the clip.
"""

from __future__ import annotations

import functools
import json
import multiprocessing as mp
import os
import re
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from telegate_jax import robot
from telegate_jax.motion import checks, kinematics
from telegate_jax.motion.formats import write_npz

# Paper, Sec. IV (motion dataset): minutes per category of the 2.5 h capture.
CATEGORY_MINUTES = {"walk": 40.0, "run": 24.0, "dance": 24.0, "martial_arts": 20.0,
                    "fall_recovery": 26.0, "jump": 16.0}
CLIP_SECONDS = (4.0, 12.0)
# a fall, rest and get-up needs time to stay inside the joint speed limits
MIN_SECONDS = {"fall_recovery": 8.0}
MAX_ATTEMPTS = 6
MANIFEST = "manifest.json"
# The generator's versions; a changed generator gets a new one, so caches and manifests
# never mix them. 2 runs at 2.0-2.8 m/s instead of 2.0-4.0, with at most 0.24 m of pelvis
# travel over a stance foot (`locomotion.RUN_SPEEDS`, `RUN_STANCE_TRAVEL`); everything else
# as 1. VERSION: the default.
VERSIONS = (1, 2)
VERSION = 1


def check_version(version) -> int:
    if version not in VERSIONS:
        raise ValueError(f"synthetic generator version {version!r}: known versions are {VERSIONS}")
    return int(version)


def _planner(category: str, version: int):
    from telegate_jax.motion.synth import dance, fall, jump, locomotion, martial
    return {"walk": locomotion.plan_walk,
            "run": functools.partial(locomotion.plan_run, speeds=locomotion.RUN_SPEEDS[version],
                                     stance_travel=locomotion.RUN_STANCE_TRAVEL[version]),
            "dance": dance.plan_dance, "martial_arts": martial.plan_martial_arts,
            "fall_recovery": fall.plan_fall_recovery, "jump": jump.plan_jump}[category]


def category_seconds(minutes: float, categories=None) -> dict[str, float]:
    """Seconds per chosen category: the paper's shares, scaled to `minutes` in total."""
    cats = list(robot.CATEGORIES) if categories is None else list(categories)
    for c in cats:
        robot.category_index(c)
    if not cats:
        raise ValueError("no categories chosen")
    share = np.array([CATEGORY_MINUTES[c] for c in cats])
    return {c: float(s) for c, s in zip(cats, minutes * 60.0 * share / share.sum())}


def clip_lengths(total: float, rng: np.random.Generator, lo: float, hi: float) -> list[float]:
    """Split `total` seconds into clips of lo..hi seconds (at least one clip of lo)."""
    if total <= lo:
        return [lo]
    n = int(np.clip(round(total / (0.5 * (lo + hi))), np.ceil(total / hi), np.floor(total / lo)))
    n = max(n, 1)
    d = total * (w := rng.uniform(0.7, 1.3, n)) / w.sum()
    for _ in range(20):   # clip into [lo, hi] and give the excess to the others
        d = np.clip(d, lo, hi)
        d *= total / d.sum()
        if d.min() >= lo - 1e-9 and d.max() <= hi + 1e-9:
            break
    return [float(np.clip(x, lo, hi)) for x in d]


def _clip_seed(seed: int, cat_idx: int, index: int, attempt: int) -> list[int]:
    return [int(seed), int(cat_idx), int(index), int(attempt)]


def make_synthetic_clip(category: str, seed: int, index: int, seconds: float,
                        version: int = VERSION):
    """(Clip, params, attempts): the first draw of this clip that passes the checks."""
    from telegate_jax.motion.synth.ik import Solver
    cat_idx = robot.category_index(category)
    name = f"{category}_{index:03d}"
    solver = Solver()
    failures = []
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng(np.random.SeedSequence(_clip_seed(seed, cat_idx, index, attempt)))
        motion, params = _planner(category, check_version(version))(rng, seconds)
        q = solver.solve(motion.plan(params))
        clip = kinematics.make_clip(name, q[:, :3], q[:, 3:7], q[:, 7:], 50.0, fps_out=None,
                                    category=category, source="telegate_jax.motion.synth")
        problems = checks.analyse(clip).problems()
        if not problems:
            return clip, params, attempt + 1, failures
        failures.append(problems)
    raise RuntimeError(f"{name}: no feasible draw in {MAX_ATTEMPTS} attempts: {failures}")


def _job(args):
    category, seed, index, seconds, path, overwrite, version = args
    clip, params, attempts, failures = make_synthetic_clip(category, seed, index, seconds, version)
    write_npz(clip, path, overwrite=overwrite)
    return {"file": Path(path).name, "category": category,
            "group": robot.GROUP_OF_CATEGORY[category],
            "seed": _clip_seed(seed, robot.category_index(category), index, attempts - 1),
            "attempts": attempts, "rejected": failures,
            "seconds": round(clip.seconds, 4), "frames": clip.num_frames,
            "requested_seconds": round(seconds, 4), "params": params}


_CLIP_NAME = re.compile(r"^(" + "|".join(robot.CATEGORIES) + r")_\d{3}\.npz$")


def _prepare_out_dir(out_dir: Path, overwrite: bool):
    """Refuse to write into a folder holding clips or a manifest, unless `overwrite`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    old = [p for p in out_dir.iterdir() if _CLIP_NAME.match(p.name) or p.name == MANIFEST]
    if old and not overwrite:
        raise FileExistsError(
            f"{out_dir}: already holds {len(old)} synthetic clip file(s) / a manifest; "
            "refusing to overwrite (pass overwrite=True / --force)")
    for p in old:   # stale clips of a previous, larger library must not survive
        p.unlink()


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return round(float(x), 6)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def _available_cpus() -> int:
    """CPUs this process may run on (a container's or taskset's limit, not the host's)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def generate_library(out_dir, minutes: float = 6.0, seed: int = 0, categories=None,
                     overwrite: bool = False, progress=None, workers: int | None = None,
                     version: int = VERSION) -> dict:
    """Write the synthetic G1 motion library to `out_dir`; returns the manifest dict.

    minutes: total length, split over the categories by the paper's shares
        (`CATEGORY_MINUTES`); `categories` restricts the mix (shares kept, total kept).
    progress: optional callable(done, total, name) called as clips finish.
    workers: processes (default: one per available CPU, at most one per clip; ~0.1 GB
        each); results do not depend on it.
    version: the generator's version (`VERSIONS`).
    """
    version = check_version(version)
    if minutes <= 0:
        raise ValueError(f"minutes must be positive, got {minutes}")
    out_dir = Path(out_dir)
    _prepare_out_dir(out_dir, overwrite)
    jobs = []
    for cat, total in category_seconds(minutes, categories).items():
        cat_idx = robot.category_index(cat)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), cat_idx]))
        lo = max(CLIP_SECONDS[0], MIN_SECONDS.get(cat, 0.0))
        for i, secs in enumerate(clip_lengths(total, rng, lo, CLIP_SECONDS[1])):
            jobs.append((cat, int(seed), i, secs, str(out_dir / f"{cat}_{i:03d}.npz"), overwrite,
                         version))
    workers = min(_available_cpus(), len(jobs)) if workers is None else max(1, int(workers))
    # longest first, so the last job to finish is a short one
    order = sorted(range(len(jobs)), key=lambda k: -jobs[k][3])
    results = [None] * len(jobs)
    done = 0
    if workers == 1:
        for k in order:
            results[k] = _job(jobs[k])
            done += 1
            if progress:
                progress(done, len(jobs), results[k]["file"])
    else:
        # not fork: the caller has often started JAX's threads, and a forked child of a
        # multithreaded process can deadlock; forkserver forks from a clean server process
        methods = mp.get_all_start_methods()
        ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
        try:
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = {pool.submit(_job, jobs[k]): k for k in order}
                for fut in as_completed(futures):
                    k = futures[fut]
                    results[k] = fut.result()
                    done += 1
                    if progress:
                        progress(done, len(jobs), results[k]["file"])
        except BrokenProcessPool as err:
            raise RuntimeError(
                "a synthesis worker process died; if this was called from a script, put the "
                "call under `if __name__ == \"__main__\":` (worker processes re-import the main "
                "module), or pass workers=1") from err
    clips = {r["file"]: {k: v for k, v in r.items() if k != "file"} for r in results}
    totals = {}
    for r in results:
        totals[r["category"]] = round(totals.get(r["category"], 0.0) + r["seconds"], 4)
    manifest = _jsonable({
        "generator": "telegate_jax.motion.synth", "version": version, "seed": int(seed),
        "minutes": float(minutes), "fps": 50.0,
        "categories": list(category_seconds(minutes, categories)),
        "seconds_per_category": totals, "clips": clips,
    })
    payload = json.dumps(manifest, indent=1, sort_keys=True) + "\n"
    tmp = out_dir / f".{MANIFEST}.tmp{os.getpid()}"
    tmp.write_text(payload)
    os.replace(tmp, out_dir / MANIFEST)
    return manifest
