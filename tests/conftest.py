"""Shared test setup: CPU JAX with the persistent compilation cache, data locations."""

import os
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
from telegate_jax.gl import configure_offscreen  # noqa: E402

configure_offscreen()  # before anything imports mujoco

import pytest  # noqa: E402

from telegate_jax import jax_cache  # noqa: E402

jax_cache.enable()

REPO = Path(__file__).resolve().parents[1]


def g1_moves_dir() -> Path:
    """The real G1 clips: $TELEGATE_G1_MOVES, else ../shared/motions/g1_moves beside the repo."""
    env = os.environ.get("TELEGATE_G1_MOVES")
    return Path(env) if env else REPO.parent / "shared" / "motions" / "g1_moves"


def bench_module(name: str):
    """A script of bench/ (not a package) imported as a module; bench/ goes on sys.path as
    it would for `python bench/NAME.py`, so a script can import a sibling."""
    import importlib.util
    import sys

    if str(REPO / "bench") not in sys.path:
        sys.path.append(str(REPO / "bench"))

    spec = importlib.util.spec_from_file_location(name, REPO / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def g1_moves() -> Path:
    path = g1_moves_dir()
    if not (path / "csv").is_dir():
        pytest.skip(f"g1_moves clips not found at {path} (set TELEGATE_G1_MOVES)")
    return path


@pytest.fixture(scope="session")
def session_compiled() -> dict:
    """Compiled functions shared by every test of the session (see runner.run)."""
    return {}


@pytest.fixture(scope="session")
def tiny_expert_runs(tmp_path_factory, session_compiled):
    """Two tiny trained expert runs (walk_run, dance_fight) on train_helpers'
    two-group library: {group: run_dir}. Built once per session."""
    import train_helpers

    return train_helpers.train_tiny_experts(tmp_path_factory.mktemp("experts"), session_compiled)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Drop JAX's in-memory executables after each test module. Every loaded XLA CPU
    executable keeps memory mappings; a whole suite in one process reached the kernel's
    map-count limit (vm.max_map_count, 65530) and segfaulted inside an XLA compile. The
    persistent compilation cache makes a later recompile of a dropped program cheap."""
    yield
    import gc

    import jax

    jax.clear_caches()
    gc.collect()
