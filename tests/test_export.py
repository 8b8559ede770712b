"""Export (policy.npz + policy.json) and the numpy-only runtime (`deploy`) against JAX."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest
import train_helpers

from telegate_jax import deploy, export, robot
from telegate_jax.envs import observations
from telegate_jax.envs.observations import Observation
from telegate_jax.envs.tracking import PROFILES
from telegate_jax.motion import kinematics, library
from telegate_jax.nets.gate import Gate
from telegate_jax.ppo.normalizer import RunningStats
from telegate_jax.stages import gate as gate_lib
from telegate_jax.stages.runs import load_run

GROUPS = train_helpers.EXPERT_GROUPS
N_OBS = 32


@pytest.fixture(scope="module")
def expert_export(tiny_expert_runs, tmp_path_factory):
    out = tmp_path_factory.mktemp("policy") / "walk"
    assert export.main(["--run", str(tiny_expert_runs["walk_run"]), "--out", str(out)]) == 0
    return out


def random_obs(norm, n=N_OBS, seed=0):
    """Observations spread around the normaliser's statistics, some beyond its +-10 clip."""
    rng = np.random.default_rng(seed)

    def draw(stats, shape):
        mean, std = np.asarray(stats.mean), np.asarray(stats.std)
        return (mean + std * rng.normal(0.0, 3.0, shape + mean.shape)).astype(np.float32)

    o, m, h = draw(norm["proprio"], (n,)), draw(norm["ref"], (n,)), draw(norm["ref"], (n, 5))
    h[:, -1] = m  # M_t^- ends at m_t, as the env builds it
    return o, m, h


def as_obs(o, m, h):
    n = len(o)
    return Observation(proprio=jnp.asarray(o), ref=jnp.asarray(m), history=jnp.asarray(h),
                       future=jnp.zeros((n, 3, 70)), critic=jnp.zeros((n, 531)))


# ------------------------------------------------------------------ expert

def test_expert_export_matches_jax_to_1e5(expert_export, tiny_expert_runs):
    run = load_run(tiny_expert_runs["walk_run"])
    policy = deploy.load_policy(expert_export)
    o, m, h = random_obs(run.normalizer)
    obs = as_obs(o, m, h)
    want = np.asarray(jax.jit(run.agent.deterministic)(run.params, run.normalizer, obs))
    got = np.stack([policy.act(o[i], m[i], h[i])[0] for i in range(N_OBS)])
    assert got.dtype == np.float32 and got.shape == (N_OBS, robot.NUM_JOINTS)
    assert np.abs(want).max() > 0.05, "actions too small to compare meaningfully"
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    # the encoder's mean on its own (the actor could hide an encoder error)
    mu = np.asarray(jax.jit(run.agent.latent)(run.params, run.normalizer, obs))
    enc = policy.experts[0]
    got_mu = np.stack([enc.encoder(enc.ref(h[i])) for i in range(N_OBS)])
    np.testing.assert_allclose(got_mu, mu, atol=2e-5, rtol=0)


def test_a_bfloat16_vae_run_exports_its_vae_in_float32(expert_export, tiny_expert_runs):
    """The fast recipe trains the VAE with bfloat16 activations (float32 parameters); the
    export, like every numpy runtime, computes in float32. Same parameters under a
    bfloat16-VAE agent: the export is the float32 agent to 1e-5, and the bfloat16 agent's
    actions and latent stay within bfloat16's rounding of it."""
    from telegate_jax.stages import expert

    run = load_run(tiny_expert_runs["walk_run"])
    assert run.cfg.vae_dtype == "float32"
    cfg = run.cfg.copy_and_resolve_references()
    cfg.vae_dtype = "bfloat16"
    bf16 = expert.make_agent(cfg)
    policy = deploy.load_policy(expert_export)
    o, m, h = random_obs(run.normalizer, seed=3)
    obs = as_obs(o, m, h)
    got = np.stack([policy.act(o[i], m[i], h[i])[0] for i in range(N_OBS)])
    want32 = np.asarray(jax.jit(run.agent.deterministic)(run.params, run.normalizer, obs))
    want16 = np.asarray(jax.jit(bf16.deterministic)(run.params, run.normalizer, obs))
    np.testing.assert_allclose(got, want32, atol=1e-5, rtol=0)
    gap = np.abs(got - want16).max()
    assert 0 < gap < 0.05 * np.abs(want32).max(), gap
    mu16 = np.asarray(jax.jit(bf16.latent)(run.params, run.normalizer, obs))
    mu32 = np.asarray(jax.jit(run.agent.latent)(run.params, run.normalizer, obs))
    assert np.abs(mu16 - mu32).max() < 0.05 * np.abs(mu32).max() + 1e-3


def test_export_json_holds_what_the_runtime_needs(expert_export, tiny_expert_runs):
    meta = json.loads((expert_export / "policy.json").read_text())
    assert meta["format"] == deploy.FORMAT and meta["format_version"] == deploy.FORMAT_VERSION
    assert meta["kind"] == "expert" and meta["expert_groups"] == ["walk_run"]
    assert meta["robot"]["joint_names"] == list(robot.JOINT_NAMES)
    np.testing.assert_allclose(meta["robot"]["kp"], robot.KP)
    np.testing.assert_allclose(meta["robot"]["default_joint_pos"], robot.DEFAULT_JOINT_POS)
    assert meta["observation"]["history_offsets"] == [-20, -10, -5, -1, 0]
    assert meta["observation"]["future_offsets"] == [5, 10, 20]
    assert meta["observation"]["ref_layout"]["joint_pos"] == [9, 38]
    assert meta["observation"]["proprio_layout"]["prev_target"] == [67, 96]
    run_cfg = load_run(tiny_expert_runs["walk_run"]).cfg
    physics_dt, substeps = PROFILES[run_cfg.env.profile]       # the run's physics profile
    assert meta["control"]["dt"] == 0.02
    assert (meta["control"]["physics_dt"], meta["control"]["substeps"]) == (physics_dt, substeps)
    assert "solver_iterations" not in meta["control"]                   # the scene's Newton cap
    assert meta["control"].get("solver_ls_iterations", 0) == run_cfg.env.solver_ls_iterations
    assert meta["termination"]["body_threshold"] == run_cfg.env.body_threshold
    assert meta["source"]["run"] == "walk_run" and "/" not in json.dumps(meta["source"]["run"])
    run = load_run(tiny_expert_runs["walk_run"])
    np.testing.assert_allclose(meta["experts"][0]["norm"]["ref"]["std"],
                               np.asarray(run.normalizer["ref"].std), rtol=1e-6)
    with np.load(expert_export / "policy.npz") as z:
        assert all(z[k].dtype == np.float32 for k in z.files)
        assert not any("critic" in k or "decoder" in k for k in z.files)
        assert sorted(z.files) == sorted(meta["arrays"])


def test_a_run_trained_under_solver_caps_exports_them_to_the_simulator(tiny_expert_runs, tmp_path):
    """The caps in the run's config reach policy.json and the teleop loop's CPU MuJoCo."""
    import shutil

    from telegate_jax.teleop import loop

    run = tmp_path / "capped"
    shutil.copytree(tiny_expert_runs["walk_run"], run)
    cfg = json.loads((run / "config.json").read_text())
    cfg["env"]["solver_iterations"], cfg["env"]["solver_ls_iterations"] = 3, 2
    (run / "config.json").write_text(json.dumps(cfg))
    assert export.main(["--run", str(run), "--out", str(tmp_path / "out")]) == 0
    policy = deploy.load_policy(tmp_path / "out")
    control = policy.meta["control"]
    assert (control["solver_iterations"], control["solver_ls_iterations"]) == (3, 2)
    opt = loop.Simulator(policy.meta).model.opt
    assert (opt.iterations, opt.ls_iterations) == (3, 2)


def test_export_cli_errors_name_the_run(tmp_path, capsys):
    assert export.main(["--run", str(tmp_path / "nope"), "--out", str(tmp_path / "out")]) == 2
    assert "nope/config.json: missing" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_export_refuses_a_non_empty_folder_without_force(expert_export, tiny_expert_runs, capsys):
    before = (expert_export / "policy.npz").stat().st_mtime_ns
    assert export.main(["--run", str(tiny_expert_runs["walk_run"]), "--out", str(expert_export)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (expert_export / "policy.npz").stat().st_mtime_ns == before
    out = expert_export.parent / "forced"
    out.mkdir()
    (out / "note.txt").write_text("x")
    assert export.main(["--run", str(tiny_expert_runs["dance_fight"]), "--out", str(out), "--force"]) == 0
    assert deploy.load_policy(out).groups == ("dance_fight",)


# ------------------------------------------------------------------ gated

def _stack(*trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


@pytest.fixture(scope="module")
def gated(tiny_expert_runs):
    """A 2-expert gated params tree built from the tiny runs, as stages/gate.py lays it out."""
    runs = [load_run(tiny_expert_runs[g]) for g in GROUPS]
    experts = _stack(*[{"actor": r.params["actor"], "vae": r.params["vae"],
                        "norm": {"proprio": r.normalizer["proprio"], "ref": r.normalizer["ref"]}}
                       for r in runs])
    o, m, _ = random_obs(runs[0].normalizer, n=1)
    gate_params = Gate(2).init(jax.random.PRNGKey(7), jnp.asarray(o), jnp.asarray(m))
    rng = np.random.default_rng(3)
    gate_norm = {k: RunningStats(jnp.float32(1000.0), jnp.asarray(runs[0].normalizer[k].mean) + 0.1,
                                 jnp.asarray(rng.uniform(0.5, 2.0, runs[0].normalizer[k].mean.shape) * 1000.0,
                                             jnp.float32))
                 for k in ("proprio", "ref")}
    # larger logits than the near-uniform init (fewer float32 near-ties), and a last bias
    # that puts the test observations on both sides of the decision boundary
    last = gate_params["params"]["MLP_0"]["Dense_5"]
    last["kernel"] = last["kernel"] * 300.0
    o, m, _ = random_obs(runs[0].normalizer, seed=1)
    logits = gate_logits(gate_params, gate_norm, o, m)
    shift = float(np.median(np.asarray(logits[:, 1] - logits[:, 0])))
    last["bias"] = jnp.asarray([shift / 2, -shift / 2], jnp.float32)
    params = {"gate": gate_params, "critic": {}, "experts": experts}
    cfg = gate_lib.gate_config()
    cfg.experts = ",".join(str(tiny_expert_runs[g]) for g in GROUPS)
    cfg.expert_groups = ",".join(GROUPS)
    return cfg, params, gate_norm, runs


@jax.jit
def gate_logits(gate_params, gate_norm, o, m):
    norm = lambda s, x: jnp.clip((x - s.mean) / s.std, -10, 10)  # noqa: E731
    return Gate(2).apply(gate_params, norm(gate_norm["proprio"], o), norm(gate_norm["ref"], m))


def _export_gated(cfg, params, norm, out, mode="top1"):
    cfg = cfg.copy_and_resolve_references()
    cfg.gate_mode = mode
    experts, gate = export.run_parts(cfg, params, norm)
    arrays, meta = export.build_export(experts, gate=gate, alpha=cfg.env.alpha, source={"run": "gate"})
    export.write_export(out, arrays, meta)
    return deploy.load_policy(out)


def test_gated_export_matches_jax_to_1e5(gated, tmp_path):
    cfg, params, gate_norm, runs = gated
    policy = _export_gated(cfg, params, gate_norm, tmp_path / "gate")
    assert policy.groups == GROUPS and policy.meta["kind"] == "gate"
    o, m, h = random_obs(runs[0].normalizer, seed=1)
    obs = as_obs(o, m, h)
    # reference from the pieces: each expert's own agent, the gate's argmax
    logits = np.asarray(gate_logits(params["gate"], gate_norm, o, m))
    per_expert = np.stack([np.asarray(jax.jit(r.agent.deterministic)(r.params, r.normalizer, obs))
                           for r in runs], 1)
    choice = logits.argmax(-1)
    want = per_expert[np.arange(N_OBS), choice]
    # and the real gate agent of stages/gate.py
    agent = gate_lib.make_agent(cfg, load=False)
    np.testing.assert_allclose(np.asarray(jax.jit(agent.deterministic)(params, gate_norm, obs)), want,
                               atol=1e-6)
    np.testing.assert_array_equal(np.asarray(jax.jit(agent.choice)(params, gate_norm, obs)), choice)
    top2 = np.sort(logits, -1)
    clear = top2[:, -1] - top2[:, -2] > 1e-4  # float32 near-ties may pick either expert
    assert clear.sum() >= N_OBS - 2
    assert len(set(choice[clear])) == 2, "the test should see both experts chosen"
    assert np.abs(per_expert[:, 0] - per_expert[:, 1]).max() > 1e-2, "experts must differ"
    got, ks = zip(*(policy.act(o[i], m[i], h[i]) for i in range(N_OBS)))
    got, ks = np.stack(got), np.array(ks)
    np.testing.assert_array_equal(ks[clear], choice[clear])
    np.testing.assert_allclose(got[clear], want[clear], atol=1e-5, rtol=0)
    np.testing.assert_allclose(policy.gate.logits(o[0], m[0]), logits[0], atol=1e-4, rtol=1e-5)


def test_top2_gate_export_matches_the_gate_agent(gated, tmp_path):
    cfg, params, gate_norm, runs = gated
    policy = _export_gated(cfg, params, gate_norm, tmp_path / "top2", mode="top2")
    o, m, h = random_obs(runs[0].normalizer, n=8, seed=2)
    c = cfg.copy_and_resolve_references()
    c.gate_mode = "top2"
    agent = gate_lib.make_agent(c, load=False)
    want = np.asarray(jax.jit(agent.deterministic)(params, gate_norm, as_obs(o, m, h)))
    got = np.stack([policy.act(o[i], m[i], h[i])[0] for i in range(8)])
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)


def test_oracle_and_moe_runs_are_refused(gated):
    cfg, params, gate_norm, _ = gated
    c = cfg.copy_and_resolve_references()
    c.gate_mode = "oracle"
    with pytest.raises(export.ExportError, match="oracle"):
        export.run_parts(c, params, gate_norm)
    with pytest.raises(export.ExportError, match="moe"):
        export.run_parts(ml_collections.ConfigDict({"stage": "moe"}), {"actor": {}}, {})


# ------------------------------------------------------------------ numpy only

def test_importing_deploy_and_teleop_leaves_jax_unimported(expert_export, tmp_path):
    clip = tmp_path / "sway.npz"
    from telegate_jax.motion import formats

    formats.write_npz(train_helpers.sway_clip(seconds=0.5), clip)
    code = (
        "import sys\n"
        "from telegate_jax import deploy\n"
        "from telegate_jax.teleop import loop, source, send, packet, reference, __main__\n"
        f"p = deploy.load_policy({str(expert_export)!r})\n"
        "import numpy as np\n"
        "a, k = p.act(np.zeros(96), np.zeros(70), np.zeros((5, 70)))\n"
        f"src = source.FileSource.from_file({str(clip)!r})\n"
        "r = loop.TeleopLoop(p, src, loop.LoopConfig(live_every=0)).run()\n"
        "assert r['ticks'] > 0\n"
        "bad = [m for m in ('jax', 'jaxlib', 'flax', 'optax', 'orbax') if m in sys.modules]\n"
        "assert not bad, bad\n"
        "print('ok')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr[-2000:]


# ------------------------------------------------------------------ bad exports

def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for name in ("policy.npz", "policy.json"):
        (dst / name).write_bytes((src / name).read_bytes())
    return dst


def test_bad_exports_give_errors_naming_the_file(expert_export, tmp_path):
    with pytest.raises(deploy.PolicyFormatError, match="not a folder"):
        deploy.load_policy(tmp_path / "nowhere")
    d = _copy(expert_export, tmp_path / "nojson")
    (d / "policy.json").unlink()
    with pytest.raises(deploy.PolicyFormatError, match=r"policy\.json: missing"):
        deploy.load_policy(d)
    d = _copy(expert_export, tmp_path / "badjson")
    (d / "policy.json").write_text("{not json")
    with pytest.raises(deploy.PolicyFormatError, match=r"policy\.json: not valid JSON"):
        deploy.load_policy(d)
    d = _copy(expert_export, tmp_path / "version")
    meta = json.loads((d / "policy.json").read_text())
    meta["format_version"] = 99
    (d / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(deploy.PolicyFormatError, match=r"policy\.json: format_version 99"):
        deploy.load_policy(d)
    d = _copy(expert_export, tmp_path / "nonpz")
    (d / "policy.npz").unlink()
    with pytest.raises(deploy.PolicyFormatError, match=r"policy\.npz: missing"):
        deploy.load_policy(d)
    d = _copy(expert_export, tmp_path / "corrupt")
    (d / "policy.npz").write_bytes(b"PK\x03\x04 this is not a zip archive" * 10)
    with pytest.raises(deploy.PolicyFormatError, match=r"policy\.npz: unreadable"):
        deploy.load_policy(d)
    d = _copy(expert_export, tmp_path / "truncated")
    raw = (d / "policy.npz").read_bytes()
    (d / "policy.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(deploy.PolicyFormatError, match=r"policy\.npz"):
        deploy.load_policy(d)
    d = _copy(expert_export, tmp_path / "missing_array")
    with np.load(d / "policy.npz") as z:
        arrays = {k: z[k] for k in z.files if k != "expert0/encoder/mu/kernel"}
    np.savez(d / "policy.npz", **arrays)
    with pytest.raises(deploy.PolicyFormatError, match=r"policy\.npz: missing array 'expert0/encoder/mu/"):
        deploy.load_policy(d)


# ------------------------------------------------------------------ observation builders

def _turning_clip():
    """Walking forward while turning and pitching: every rotation in m_t matters."""
    fps, T = 50.0, 101
    t = np.arange(T) / fps
    joints = np.tile(robot.DEFAULT_JOINT_POS, (T, 1)) + 0.1 * np.sin(2.0 * t + np.arange(29)[:, None]).T
    yaw, pitch = 0.8 * t, 0.1 * np.sin(3 * t)
    quat = np.stack([np.cos(yaw / 2) * np.cos(pitch / 2), -np.sin(yaw / 2) * np.sin(pitch / 2),
                     np.cos(yaw / 2) * np.sin(pitch / 2), np.sin(yaw / 2) * np.cos(pitch / 2)], -1)
    pos = np.stack([0.5 * t, 0.2 * t, robot.DEFAULT_ROOT_HEIGHT + 0.02 * np.sin(5 * t)], -1)
    return kinematics.make_clip("walk_turn", pos, quat, joints, fps, category="walk")


@pytest.fixture(scope="module")
def turn_lib():
    return library.build_library([_turning_clip()])


def test_reference_frame_and_history_match_the_env(turn_lib):
    L = turn_lib
    n = L.num_frames
    want = np.asarray(observations.reference_frames(L, jnp.arange(n)))
    feet = np.asarray(L.body_pos_w)[:, robot.FEET, 2]
    got = np.stack([deploy.reference_frame(L.root_quat[i], L.body_lin_vel_w[i, 0], L.body_ang_vel_w[i, 0],
                                           L.joint_pos[i], L.joint_vel[i], L.root_pos[i, 2], feet[i])
                    for i in range(n)])
    np.testing.assert_allclose(got, want, atol=1e-5)
    ring = deploy.HistoryRing()
    hist_idx = np.asarray(library.history_indices(L, np.arange(n)))
    for t in range(n):
        ring.push(got[t])
        np.testing.assert_array_equal(ring.window(), got[hist_idx[t]])


def test_proprioception_matches_the_env():
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.normal(size=4)
        qpos = np.concatenate([rng.normal(size=3), q / np.linalg.norm(q), rng.normal(size=29)])
        qvel, prev = rng.normal(size=35), rng.normal(size=29)
        want = np.asarray(observations.proprioception(jnp.asarray(qpos, jnp.float32),
                                                      jnp.asarray(qvel, jnp.float32),
                                                      jnp.asarray(prev, jnp.float32)))
        np.testing.assert_allclose(deploy.proprioception(qpos, qvel, prev), want, atol=1e-5)
