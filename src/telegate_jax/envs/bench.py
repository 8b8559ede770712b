"""`python -m telegate_jax.envs.bench`: raw MJX physics rate vs the tracking env's step rate.

    python -m telegate_jax.envs.bench --num-envs 4096 16384 --steps 100 [--profile fast]
        [--motions PATH] [--contacts whole|feet|both] [--env-steps N]
        [--breakdown PROFILE:ENVS] [--compile-threads K] [--json FILE]

For each batch size it reports, in env steps/s (one env step = one 0.02 s control step,
i.e. 10 physics substeps of 2 ms, or 4 of 5 ms with `fast`):
- physics: the bare MJX model stepped under the JAX PD law (no env logic), with the
  whole-body contact pairs and, with `--contacts both`, with the four sole pairs only;
- env: `TrackingEnv.step_batch` (reference lookup, randomised model, PD, rewards,
  terminations, observations, auto-reset) with zero residual actions;
plus ncon, compile times and the ratios env/physics and whole-body/feet-only.

`--breakdown PROFILE:ENVS` also times, at that one size, variants that split the env's
cost beyond the bare physics (each as env steps/s and as a share of the bare physics):
  physics          the bare model from the stand keyframe (as in the table);
  physics+rand     the same with a per-env randomised model (`randomization.apply` in the
                   vmapped step, as the env does): batched model fields;
  env nominal      the env without auto-reset and with `randomization.apply` replaced by
                   the shared nominal model (reference, PD, rewards, observations only);
  env no-reset     the env with `auto_reset=False` (no reset candidate per step);
  env              the full env (as in the table).

`--env-steps N` sets the steps of each timed run to round(N / envs) (the same work per
size); `--compile-threads K` compiles K programs at once (all compiles first, then the
timed runs one after another; compile times are then those of K concurrent compiles).
Each program is run once to warm up, then timed once. It measures; it asserts nothing.
On a GPU name the card next to the numbers.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import mujoco

from telegate_jax import jax_cache, robot
from telegate_jax.envs import randomization, tracking
from telegate_jax.envs.mjx_import import mjx
from telegate_jax.envs.tracking import PROFILES, TrackingEnv, default_config

BREAKDOWN = ("physics", "physics+rand", "env nominal", "env no-reset", "env")


def scene_model(profile: str, feet_only: bool = False) -> mujoco.MjModel:
    model = tracking.scene_model("feet" if feet_only else "whole")
    model.opt.timestep = PROFILES[profile][0]
    return model


def _pd_physics(mx, substeps):
    """One env step (`substeps` PD substeps towards the default pose) of one env."""
    kp, kd = jnp.asarray(robot.KP, jnp.float32), jnp.asarray(robot.KD, jnp.float32)
    tau_max = jnp.asarray(robot.TORQUE_LIMITS, jnp.float32)
    target = jnp.asarray(robot.DEFAULT_JOINT_POS, jnp.float32)

    def env_step(d, domain=None):
        m = mx if domain is None else randomization.apply(mx, domain)

        def substep(d, _):
            tau = jnp.clip(kp * (target - d.qpos[7:]) - kd * d.qvel[6:], -tau_max, tau_max)
            return mjx.step(m, d.replace(ctrl=tau)), None

        return jax.lax.scan(substep, d, None, length=substeps)[0]

    return env_step


def physics_rollout(model: mujoco.MjModel, substeps: int, steps: int, randomized: bool = False):
    """rollout(batch) or, with `randomized`, rollout(batch, domains): `steps` env steps."""
    env_step = _pd_physics(mjx.put_model(model), substeps)

    def rollout(batch, domains=None):
        step = jax.vmap(env_step) if domains is None else (lambda b: jax.vmap(env_step)(b, domains))
        return jax.lax.scan(lambda b, _: (step(b), None), batch, None, length=steps)[0]

    if randomized:
        return jax.jit(lambda batch, domains: rollout(batch, domains))
    return jax.jit(lambda batch: rollout(batch))


def _stand_data(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    return mjx.put_data(model, data)


def _broadcast(tree, n):
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), tree)


def env_rollout(env: TrackingEnv, steps: int):
    def rollout(params, lib, state):
        actions = jnp.zeros((state.done.shape[0], robot.NUM_JOINTS), jnp.float32)

        def body(s, _):
            s = env.step_batch(params, lib, s, actions)
            return s, s.done.mean()
        return jax.lax.scan(body, state, None, length=steps)

    return jax.jit(rollout)


@contextlib.contextmanager
def nominal_model():
    """While tracing: the env's `randomization.apply` returns the shared nominal model."""
    original = randomization.apply
    randomization.apply = lambda model, domain: model
    try:
        yield
    finally:
        randomization.apply = original


class Program:
    """A jitted function lowered for given (abstract) inputs; compiled later, maybe in a pool."""

    def __init__(self, name, fn, *args, context=None):
        self.name = name
        with context or contextlib.nullcontext():
            self.lowered = fn.lower(*args)
        self.compiled = None
        self.compile_s = float("nan")

    def compile(self):
        t0 = time.perf_counter()
        self.compiled = self.lowered.compile()
        self.compile_s = time.perf_counter() - t0
        self.lowered = None
        return self


def compile_all(programs, threads: int):
    if threads <= 1:
        for p in programs:
            p.compile()
    else:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(Program.compile, programs))


def _time(compiled, *args):
    jax.block_until_ready(compiled(*args))  # warm-up
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, time.perf_counter() - t0


def _abstract(fn, *args):
    return jax.eval_shape(fn, *args)


class Group:
    """Every program of one (profile, envs): the input makers and the timed rollouts."""

    def __init__(self, profile, n, steps, env, lib, contacts, breakdown, seed=0):
        self.profile, self.n, self.steps = profile, n, steps
        substeps = PROFILES[profile][1]
        self.makers, self.jobs = {}, []  # makers: key -> (Program, args); jobs: (name, Program, inputs)
        self.consts = ()
        kinds = ("whole", "feet") if contacts == "both" else (contacts,)
        if breakdown and "whole" not in kinds:
            kinds = ("whole",) + kinds
        key = jax.random.PRNGKey(seed)
        for kind in kinds:
            model = scene_model(profile, kind == "feet")
            d0 = _stand_data(model)
            make = jax.jit(lambda d: _broadcast(d, n))
            self._maker(f"batch/{kind}", make, d0)
            batch = _abstract(make, d0)
            self._job(f"physics/{kind}", physics_rollout(model, substeps, steps), (batch,),
                      (f"batch/{kind}",))
            if breakdown and kind == "whole":
                make_dom = jax.jit(lambda k: jax.vmap(
                    lambda kk: randomization.sample(kk, randomization.RandomizationRanges(), 1.0))(
                        jax.random.split(k, n)))
                self._maker("domains", make_dom, key)
                self._job("physics+rand", physics_rollout(model, substeps, steps, randomized=True),
                          (batch, _abstract(make_dom, key)), ("batch/whole", "domains"))
        if env is None:
            return
        params = env.default_params(lib)
        self.consts = (params, lib)
        reset = jax.jit(lambda p, L, k: env.reset_batch(p, L, k, n))
        self._maker("state", reset, params, lib, key)
        state = _abstract(reset, params, lib, key)
        variants = [("env", env, None)]
        if breakdown:
            no_reset = copy.copy(env)
            no_reset.config = copy.deepcopy(env.config)
            no_reset.config.auto_reset = False
            variants += [("env no-reset", no_reset, None), ("env nominal", no_reset, nominal_model())]
        for name, e, context in variants:
            self._job(name, env_rollout(e, steps), (params, lib, state), ("const", "state"),
                      context=context)

    def _maker(self, key, fn, *args):
        self.makers[key] = (Program(f"{self.profile}/{self.n}/make {key}", fn, *args), args)

    def _job(self, name, fn, abstract_args, inputs, context=None):
        prog = Program(f"{self.profile}/{self.n}/{name}", fn, *abstract_args, context=context)
        self.jobs.append((name, prog, inputs))

    def programs(self):
        return [p for p, _ in self.makers.values()] + [p for _, p, _ in self.jobs]

    def run(self, log=lambda msg: print(msg, flush=True)):
        """Time every job; returns {name: dict(rate, compile_s, ...)}."""
        made = {k: p.compiled(*args) for k, (p, args) in self.makers.items()}
        made = {k: v if isinstance(v, tuple) else (v,) for k, v in made.items()}
        results = {}
        for name, prog, inputs in self.jobs:
            args = []
            for k in inputs:
                args += list(self.consts) if k == "const" else list(made[k])
            out, run_s = _time(prog.compiled, *args)
            r = {"rate": self.n * self.steps / run_s, "compile_s": prog.compile_s, "run_s": run_s}
            if name.startswith("physics"):
                r["ncon"] = int(jnp.asarray(out._impl.ncon).reshape(-1)[0])
            else:
                r["done_per_step"] = float(out[1].mean())
            del out
            results[name] = r
            log(f"  {self.profile} {self.n} {name}: {r['rate']:.0f} env steps/s "
                f"(run {run_s:.2f} s, compile {prog.compile_s:.1f} s)")
        del made
        return results


def bench_physics(model, num_envs, substeps, steps):
    """(env steps/s, compile s, ncon) of the bare physics; compiled and timed at once."""
    d0 = _stand_data(model)
    batch = _broadcast(d0, num_envs)
    prog = Program("physics", physics_rollout(model, substeps, steps), batch).compile()
    out, run_s = _time(prog.compiled, batch)
    ncon = int(jnp.asarray(out._impl.ncon).reshape(-1)[0])
    return num_envs * steps / run_s, prog.compile_s, ncon


def bench_env(env: TrackingEnv, library, num_envs, steps, seed=0, nominal=False):
    """(env steps/s, compile s, done share per step) of `TrackingEnv.step_batch`;
    `nominal`: every env steps the shared nominal model (`nominal_model`), so the rate
    against the default's is what the per-env randomised models cost."""
    params = env.default_params(library)
    lib = library.to_device()
    state = jax.jit(lambda p, L, k: env.reset_batch(p, L, k, num_envs))(
        params, lib, jax.random.PRNGKey(seed))
    prog = Program("env", env_rollout(env, steps), params, lib, state,
                   context=nominal_model() if nominal else None).compile()
    (_, done_rate), run_s = _time(prog.compiled, params, lib, state)
    return num_envs * steps / run_s, prog.compile_s, float(done_rate.mean())


def _parse_breakdown(text):
    if text is None:
        return None
    profile, _, n = text.partition(":")
    if profile not in PROFILES or not n.isdigit():
        raise SystemExit(f"--breakdown {text!r}: expected PROFILE:ENVS, e.g. default:32768")
    return profile, int(n)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m telegate_jax.envs.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[8])
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--env-steps", type=int, help="steps per timed run = round(N / envs)")
    p.add_argument("--profile", choices=sorted(PROFILES), nargs="+", default=["default"])
    p.add_argument("--motions", help="motion files/folder/library (default: the synthetic library)")
    p.add_argument("--fps", type=float, help="frame rate of CSV motions without a sidecar")
    p.add_argument("--contacts", choices=["whole", "feet", "both"], default="both")
    p.add_argument("--no-env", action="store_true", help="physics only")
    p.add_argument("--breakdown", metavar="PROFILE:ENVS",
                   help="also time the variants that split the env's cost, at this one size")
    p.add_argument("--compile-threads", type=int, default=1, help="programs compiled at once")
    p.add_argument("--json", help="also write every figure to this file")
    args = p.parse_args(argv)
    breakdown = _parse_breakdown(args.breakdown)
    if breakdown and args.no_env:
        raise SystemExit("--breakdown needs the env (drop --no-env)")
    t_start = time.perf_counter()
    jax_cache.enable()
    from telegate_jax.motion import library as motion_library

    lib = None
    if not args.no_env:
        lib = (motion_library.load_motions(args.motions, fps=args.fps) if args.motions
               else motion_library.default_library())
        lib = lib.to_device()
    device = f"{jax.devices()[0].device_kind} x{jax.device_count()}"
    print(f"device: {device}; " + (f"{args.env_steps} env steps per timed run"
                                   if args.env_steps else f"{args.steps} steps per timed run")
          + (f"; library {lib.num_clips} clips, {lib.num_frames} frames" if lib else ""), flush=True)

    sizes = [(profile, n) for profile in args.profile for n in args.num_envs]
    if breakdown and breakdown not in sizes:
        sizes.append(breakdown)
    envs = {} if args.no_env else {pr: TrackingEnv(_config(pr)) for pr, _ in sizes}
    groups = []
    t0 = time.perf_counter()
    for profile, n in sizes:
        steps = max(1, round(args.env_steps / n)) if args.env_steps else args.steps
        groups.append(Group(profile, n, steps, envs.get(profile), lib, args.contacts,
                            breakdown == (profile, n)))
    programs = [prog for g in groups for prog in g.programs()]
    t_lower = time.perf_counter() - t0
    print(f"lowered {len(programs)} programs in {t_lower:.1f} s; compiling with "
          f"{args.compile_threads} thread(s)", flush=True)
    t0 = time.perf_counter()
    compile_all(programs, args.compile_threads)
    t_compile = time.perf_counter() - t0
    print(f"compiled in {t_compile:.1f} s (wall)", flush=True)

    results = []
    for g in groups:
        results.append({"profile": g.profile, "envs": g.n, "steps": g.steps, "jobs": g.run()})
    nan = float("nan")
    conc = f" ({args.compile_threads} concurrent)" if args.compile_threads > 1 else ""
    print(f"\ndevice: {device}")
    print(f"{'profile':<8} {'envs':>6} {'steps':>5} {'physics/s':>10} {'feet-only/s':>11} {'env/s':>9} "
          f"{'env/phys':>8} {'cost whole/feet':>15} {'ncon':>4} {'ncon feet':>9} "
          f"{'compile phys s':>14} {'compile env s':>13} {'done/step':>9}" + conc)
    for r in results:
        j = r["jobs"]
        whole, feet, env = (j.get(k, {}) for k in ("physics/whole", "physics/feet", "env"))
        phys, feet_rate, env_rate = (x.get("rate", nan) for x in (whole, feet, env))
        print(f"{r['profile']:<8} {r['envs']:>6} {r['steps']:>5} {phys:>10.0f} {feet_rate:>11.0f} "
              f"{env_rate:>9.0f} {env_rate / phys:>8.2f} {feet_rate / phys:>15.2f} "
              f"{whole.get('ncon', -1):>4} {feet.get('ncon', -1):>9} "
              f"{whole.get('compile_s', nan):>14.1f} {env.get('compile_s', nan):>13.1f} "
              f"{env.get('done_per_step', nan):>9.3f}")
    if breakdown:
        r = next(r for r in results if (r["profile"], r["envs"]) == breakdown)
        j = {k.replace("physics/whole", "physics"): v for k, v in r["jobs"].items()}
        base = j["physics"]["rate"]
        print(f"\nbreakdown, {breakdown[0]} profile, {breakdown[1]} envs, {r['steps']} steps:")
        print(f"{'variant':<14} {'env steps/s':>11} {'share of physics':>16} {'compile s':>9}" + conc)
        for name in BREAKDOWN:
            print(f"{name:<14} {j[name]['rate']:>11.0f} {j[name]['rate'] / base:>16.2f} "
                  f"{j[name]['compile_s']:>9.1f}")
    total = time.perf_counter() - t_start
    print(f"\nphases: lower {t_lower:.1f} s, compile {t_compile:.1f} s (wall), total {total:.1f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": device, "compile_threads": args.compile_threads,
                       "lower_s": t_lower, "compile_wall_s": t_compile, "total_s": total,
                       "results": results}, f, indent=2)


def _config(profile):
    c = default_config()
    c.profile = profile
    return c


if __name__ == "__main__":
    main()
