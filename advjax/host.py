"""The host side of a training run: `train(cfg, opts)` builds the env and the compiled programs, then loops
over training chunks (metrics.jsonl, TensorBoard, progress lines, NaN checks, the time to target,
checkpoints, policy exports, the time limit); `run(cfg, opts)` adds summary.json, the evaluation after
training and the final line. train.py parses the flags into a TrainConfig and RunOptions and calls `run`.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import importlib.util
import json
import os
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from tensorboardX import SummaryWriter

import envs
from advjax import checkpoint, compile_cache, interrupts, training
from advjax.errors import DataError, InputError
from advjax.config import RunOptions, TrainConfig, budget
from advjax.evaluation import device_name, evaluate_run_state, format_table, make_target_check, target_met
from advjax.files import replace_file
from advjax.host_format import final_lines, format_check_line, format_line, format_population_line, seconds_or_never
from advjax.population import make_population, member, member_keys, member_name
from advjax.sharding import make_mesh, shard_train_state


def first(x) -> int:
    """A counter of a run (iteration, env steps) as an int: the first member's, equal over a population."""
    return int(np.asarray(x).reshape(-1)[0])


# ---- NaN checks ---------------------------------------------------------------------------------------------
@functools.cache
def _finite_check(population: bool):
    """The jitted check behind parameters_finite (built once per kind of run, compiled once per shape)."""
    def agent_ok(state):
        leaves = jax.tree.leaves((state.actor_params, state.critic_params, state.log_temperature))
        per_leaf = [jnp.isfinite(x.reshape(x.shape[0] if population else 1, -1)).all(axis=1) for x in leaves]
        return jnp.stack(per_leaf).all(axis=0)

    return jax.jit(lambda pro, adv: jnp.stack([agent_ok(pro), agent_ok(adv)], axis=1))


def parameters_finite(ts, population: bool):
    """Whether each agent's learned parameters are all finite, in one device call: bools [members, 2]
    (protagonist, adversary), one row for a lone run (a population's leaves have a leading member axis)."""
    return jax.device_get(_finite_check(population)(ts.pro, ts.adv))


def first_non_finite(metrics, params_ok):
    """(agent, what, iteration index) for the earliest NaN/inf in one agent pair's losses (the protagonist's
    first at the same iteration), or in its parameters (params_ok: that pair's row of parameters_finite;
    index -1: checked only at the chunk's end), or None."""
    found = []
    for name, values in metrics.items():
        bad = ~np.isfinite(np.asarray(values))
        if bad.any():
            agent = "protagonist" if name.startswith("pro/") else "adversary"
            found.append((int(np.argmax(bad)), agent != "protagonist", agent, name.split("/", 1)[-1]))
    if found:
        index, _, agent, what = min(found)
        return agent, what, index
    for agent, ok in zip(("protagonist", "adversary"), params_ok):
        if not ok:
            return agent, "parameters", -1
    return None


def check_finite(ts, per_member: list, members, run_dir: str) -> None:
    """Raises FloatingPointError naming the agent (and member) and iteration of the first non-finite loss or
    parameter of a chunk (`per_member`: its metrics, one dict per member)."""
    params_ok = parameters_finite(ts, population=bool(members))
    for i, m in enumerate(per_member):
        bad = first_non_finite(m, params_ok[i])
        if bad:
            agent, what, j = bad
            when = (f"at iteration {int(m['iteration'][j])}" if j >= 0 else
                    f"in the chunk ending at iteration {int(m['iteration'][-1])}")
            who = f" (population member {member_name(*members[i])})" if members else ""
            step = checkpoint.latest_saved_step(run_dir)
            kept = (f"{run_dir} keeps its checkpoint of iteration {step}" if step is not None else
                    "no checkpoint had been written yet")
            raise FloatingPointError(
                f"non-finite {what} of the {agent}{who} {when}; stopped without saving ({kept}); train a new "
                f"run (--out) with lower learning rates, --n-step or LayerNorm critics"
            )


# ---- devices and the physics backend -------------------------------------------------------------------------
def make_device_mesh(devices=None):
    """A data mesh over the first `devices` devices (default all), or None for a single device."""
    available = jax.devices()
    n = len(available) if devices is None else devices
    if not 1 <= n <= len(available):
        raise InputError(f"--devices must be between 1 and {len(available)} (the devices JAX sees), got {n}")
    return make_mesh(available[:n]) if n > 1 else None


def has_warp() -> bool:
    """Whether MJX's Warp backend can load: warp-lang installed (MJX carries its own copy of mujoco_warp)."""
    return importlib.util.find_spec("warp") is not None


def choose_impl(task: str, impl: str) -> tuple[str, str]:
    """(the backend, why): "auto" is Warp on a CUDA GPU where warp-lang is installed and the task is simulated
    by MuJoCo, else JAX."""
    if impl != "auto":
        return impl, "asked for"
    if not envs.has_physics(task):
        return "jax", f"{task} is not simulated by MuJoCo"
    if jax.default_backend() != "gpu":
        return "jax", "no CUDA GPU (on a CPU the JAX backend is the faster)"
    if not has_warp():
        return "jax", 'warp-lang is not installed (pip install -e ".[cuda]" installs it)'
    return "warp", "a CUDA GPU with warp-lang"


def env_backend(task: str, impl: str, contacts_per_env: int, batch: int) -> dict:
    """The env options that select MJX's backend (`impl` "auto", "jax" or "warp"; see choose_impl): {} for the
    JAX backend, else impl="warp" with a contact capacity of `contacts_per_env` for each of the `batch` envs
    stepped together (Warp's default capacity is one env's worth for the whole batch, and what overflows it is
    dropped)."""
    impl = choose_impl(task, impl)[0]
    if impl == "jax":
        return {}
    if not envs.has_physics(task):
        raise InputError(f"--impl warp needs an MJX task; {task} is not simulated by MuJoCo, use --impl jax")
    if not has_warp():
        raise InputError('--impl warp needs warp-lang (pip install -e ".[warp]", or ".[cuda]" on a GPU machine), '
                         "and this machine has none; use --impl jax")
    if contacts_per_env < 1:
        raise InputError(f"--warp-contacts-per-env must be >= 1, got {contacts_per_env}")
    return {"impl": "warp", "warp_naconmax": contacts_per_env * batch}


def backend_line(task: str, impl: str, env_kwargs: dict, contacts_per_env: int, batch: int) -> str:
    """The one line that says which physics backend the run steps, and why."""
    chosen, why = choose_impl(task, impl)
    device = jax.devices()[0].device_kind
    if not envs.has_physics(task):
        return f"physics: pure JAX on {device} ({why})"
    if env_kwargs.get("impl") != "warp":
        return f"physics: MJX's JAX backend on {device} ({why})"
    import warp

    where = "" if jax.default_backend() == "gpu" else ", Warp's CPU device: slow, for checks"
    return (f"physics: MJX's Warp backend (warp-lang {warp.__version__}) on {device} ({why}{where}); contact "
            f"capacity {env_kwargs['warp_naconmax']:,} ({contacts_per_env} x {batch} envs)")


# ---- time to target ---------------------------------------------------------------------------------------------
class TargetWatch:
    """Time to target: after every chunk, one jitted evaluation of every protagonist (`episodes` per
    condition, advjax.evaluation.make_target_check), and for each member the first time it reached the
    config's bar, in seconds since `clock_start` (a time.perf_counter() value)."""

    def __init__(self, env, cfg, episodes: int, n_members: int, population: bool, clock_start: float, log=None):
        self.cfg, self.episodes, self.clock_start, self.log = cfg, episodes, clock_start, log
        self.check = make_target_check(env, cfg, episodes, population)
        self.compiled = None  # a Future of the compiled check where it compiles beside the first chunk (train())
        self.times = [None] * n_members

    def __call__(self, ts) -> list:
        """Each member's metrics-row fields: check/<condition> success rates and time_to_target_s (None
        until reached)."""
        if self.compiled is not None:  # the first check: wait for its compiled program, then always use it
            t0 = time.perf_counter()
            self.check, seconds = self.compiled.result()
            self.compiled = None
            if self.log is not None:
                self.log(f"compiled the target check in {seconds:.1f} s ({time.perf_counter() - t0:.1f} s waited "
                         f"for it)")
        rates = jax.device_get(self.check(*check_args(ts)))
        now = time.perf_counter() - self.clock_start
        met = np.atleast_1d(target_met(self.cfg, rates))
        self.times = [now if t is None and m else t for t, m in zip(self.times, met)]
        rows = [{f"check/{k}": float(np.atleast_1d(v)[i]) for k, v in rates.items()} for i in range(len(met))]
        return [{**row, "time_to_target_s": t} for row, t in zip(rows, self.times)]

    @property
    def all_reached(self) -> bool:
        return all(t is not None for t in self.times)


# ---- setting a run up ---------------------------------------------------------------------------------------------
def make_env(cfg: TrainConfig, opts: RunOptions):
    """(the task's env under opts.impl, the line that says which backend steps it); usage errors for options that
    do not fit."""
    batch = max(cfg.num_envs, opts.eval_episodes, opts.target_episodes) * (len(opts.members) if opts.members else 1)
    env_kwargs = env_backend(cfg.task, opts.impl, opts.warp_contacts_per_env, batch)
    try:
        env = envs.make_run_env(cfg.task, cfg.physics, **env_kwargs)
    except ValueError as e:  # e.g. an unknown --physics profile: a usage error like every other bad flag
        raise InputError(str(e)) from None
    return env, backend_line(cfg.task, opts.impl, env_kwargs, opts.warp_contacts_per_env, batch)


def make_programs(env, cfg: TrainConfig, opts: RunOptions, log):
    """(trainer, mesh, (init, warmup, train_chunk)): a population's vmapped programs where opts.members."""
    members = opts.members
    if members and (opts.devices or 1) > 1:
        raise InputError("population training runs on one device; pass --devices 1")
    mesh = make_device_mesh(1 if members else opts.devices)  # None on one device: the single-device program
    try:
        trainer = training.make_trainer(env, cfg) if mesh is None else training.make_trainer(env, cfg, mesh=mesh)
    except ValueError as e:  # a config that does not fit the task (or the devices)
        raise InputError(f"{e}; change it or pick another --devices" if mesh is not None else str(e)) from None
    if mesh is not None:
        log(f"data-parallel over {mesh.devices.size} devices ({jax.process_count()} process(es))")
    if not members:
        return trainer, mesh, (trainer.init, trainer.warmup, trainer.train_chunk)
    pop = make_population(trainer)
    alphas = np.asarray([cfg.training_alpha(a) for a, _ in members], np.float32)
    keys = member_keys([s for _, s in members])
    return trainer, mesh, ((lambda _: pop.init(keys, alphas)), pop.warmup, pop.train_chunk)


def initial_state(cfg: TrainConfig, opts: RunOptions, ckpts, mesh, init, log):
    """The run's first TrainState: restored from the latest checkpoint on resume, else freshly initialised (not
    yet warmed up)."""
    ts = jax.jit(init)(jax.random.key(cfg.seed))  # with a mesh, already laid out over it
    if opts.resume:
        ts = shard_train_state(ckpts.restore(ts), mesh)
        log(f"resumed {opts.run_dir} at iteration {first(ts.iteration)} ({first(ts.env_steps)} env steps)")
    return ts


def warm_up(env, cfg: TrainConfig, opts: RunOptions, ts, primary: bool, warmup, log, notes=()):
    """A fresh run's config.json, its first line (then the lines of `notes`) and the warm-up (random actions into
    the buffer)."""
    members, run_dir = opts.members, opts.run_dir
    if primary:
        options = {"save_buffer": opts.save_buffer, "impl": choose_impl(cfg.task, opts.impl)[0]}
        if members:
            options["population"] = {"alphas": [a for a, _ in members], "seeds": [s for _, s in members]}
        checkpoint.write_config(run_dir, cfg, options)
    b = budget(cfg, env.episode_length)
    how = f"alpha={cfg.alpha}" if cfg.disturbance_mode == "internal" else "external, alpha 1 in training"
    if members:
        how = f"population of {len(members)} (alpha, seed): {', '.join(member_name(*m) for m in members)}"
    log(f"{cfg.task} {cfg.algo} {how}, {cfg.schedule}: {cfg.iterations} iterations, {b['pro_env_steps']:,} "
        f"protagonist and {b['adv_env_steps']:,} adversary env steps, {b['pro_updates']:,}+"
        f"{b['adv_updates']:,} updates{' per member' if members else ''}, into {run_dir}, on {device_name()}")
    for note in notes:
        log(note)
    t0 = time.perf_counter()
    ts = jax.block_until_ready(jax.jit(warmup, donate_argnums=0)(ts))
    log(f"warmup: {first(ts.env_steps):,} random env steps{' per member' if members else ''} in "
        f"{time.perf_counter() - t0:.1f} s (with compile)")
    return ts


# ---- compiling beside running -----------------------------------------------------------------------------------
def shapes_of(tree):
    """`tree`'s arrays (or ShapeDtypeStructs) as jax.ShapeDtypeStruct (shape, dtype, sharding, weak type): what a
    program compiles for."""
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding,
                                                       weak_type=getattr(x, "weak_type", False)), tree)


_COMPILERS: list = []  # (thread, stop event) of every compile_in_background call of this process


def compile_workers(n_jobs: int, platform: str | None = None, cores: int | None = None) -> int:
    """Threads compile_in_background compiles on: one (the jobs one after another) where the programs run on the
    CPU or the host has fewer than 8 cores, since there a compile takes the core XLA's one-thread pool leaves
    free (advjax.cpu_pool); every job at once on an accelerator's host with 8 cores or more, where XLA's
    compiles use several threads each and the host otherwise idles (on an H200 with 16 host cores the D'Claw
    training chunk and the target check took 48 s each, one after the other)."""
    platform = jax.default_backend() if platform is None else platform
    cores = (os.cpu_count() or 1) if cores is None else cores
    return 1 if platform == "cpu" or cores < 8 else max(1, n_jobs)


def compile_in_background(jobs, workers: int | None = None) -> list:
    """Compiles each (jitted function, example arguments) of `jobs` on daemon threads while the caller goes on
    running others: `workers` threads (default compile_workers), each taking every workers-th job in order, so
    with one thread they compile one after another. Returns one Future per job, resolving to (compiled
    program, seconds its compilation took) or raising what failed. The arguments' shapes are taken now, so the
    caller may donate them afterwards."""
    jobs = [(fn, shapes_of(args)) for fn, args in jobs]
    futures = [concurrent.futures.Future() for _ in jobs]
    workers = compile_workers(len(jobs)) if workers is None else workers
    stop = threading.Event()

    def work(mine):
        for (fn, args), future in mine:
            if stop.is_set():  # stop_background_compiles: the run ended before this job was needed
                future.cancel()
                continue
            t0 = time.perf_counter()
            try:
                future.set_result((fn.lower(*args).compile(), time.perf_counter() - t0))
            except BaseException as e:  # handed to whoever waits for it
                future.set_exception(e)

    pairs = list(zip(jobs, futures))
    for w in range(min(workers, len(pairs)) or 1):
        thread = threading.Thread(target=work, args=(pairs[w::workers],), name=f"advjax-compile-{w}",
                                  daemon=True)  # daemon: Ctrl-C does not wait
        thread.start()
        _COMPILERS.append((thread, stop))
    return futures


def stop_background_compiles() -> bool:
    """Starts no further background compile; True while one is still running. XLA aborts the process (exit
    134, "terminate called") if the interpreter shuts down during a compile, so a command line that sees True
    ends with os._exit once its files are closed (cli.exit_now)."""
    for _, stop in _COMPILERS:
        stop.set()
    _COMPILERS[:] = [(t, s) for t, s in _COMPILERS if t.is_alive()]
    return bool(_COMPILERS)


def check_args(ts) -> tuple:
    """The target check's arguments (TargetWatch) from a TrainState."""
    return ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats


# ---- the chunk loop ---------------------------------------------------------------------------------------------
@dataclasses.dataclass
class _Loop:
    """What the chunk loop writes to: the run's metrics rows, metrics.jsonl, TensorBoard and the log."""

    cfg: TrainConfig
    opts: RunOptions
    env: object
    log: object
    primary: bool
    jsonl: object
    writer: object
    history: list = dataclasses.field(default_factory=list)

    def record(self, metrics, per_member: list, checked: list, secs: float, rate: float) -> None:
        """One chunk's rows (the check's fields on its last), written and, unless quiet, printed."""
        members, quiet = self.opts.members, self.opts.quiet
        last = self.cfg.iterations_per_chunk - 1
        for j in range(self.cfg.iterations_per_chunk):
            for i, m in enumerate(per_member):
                row = {k: float(np.asarray(v)[j]) for k, v in m.items()}
                row.update(chunk_seconds=secs, steps_per_s=rate, **(checked[i] if j == last else {}))
                prefix = ""
                if members:
                    row.update(member=i, alpha=members[i][0], seed=members[i][1])
                    prefix = f"{member_name(*members[i])}/"
                self.history.append(row)
                self.jsonl.write(json.dumps(row) + "\n")
                for k, v in row.items() if self.primary else ():
                    if v is not None:
                        self.writer.add_scalar(prefix + k, v, int(row["env_steps"]))
                if not quiet and not members:
                    self.log(format_line(row, rate, self.env.episode_length))
            if not quiet and members:
                self.log(format_population_line({k: np.asarray(v)[:, j] for k, v in metrics.items()}, rate))
        self.jsonl.flush()


class TimeBudget:
    """RunOptions.time_limit as a bound on the process's wall-clock: seconds since `clock_start` (a
    time.perf_counter() value; train.py passes its process's start, so imports, compilation and the warm-up
    count). A chunk starts only if the longest chunk so far (training, target check, checkpoint and exports)
    would end within the limit; the first one only if the limit has not passed yet. limit None: no bound."""

    def __init__(self, limit: float | None, clock_start: float, clock=time.perf_counter):
        self.limit, self.clock_start, self.clock = limit, clock_start, clock
        self.longest = 0.0

    def elapsed(self) -> float:
        return self.clock() - self.clock_start

    def allows_next(self) -> bool:
        return self.limit is None or self.elapsed() + self.longest <= self.limit

    def record(self, seconds: float):
        """One chunk's whole duration, from its start to its exports."""
        self.longest = max(self.longest, seconds)

    def stop_message(self, iteration: int, run_dir: str) -> str:
        why = ("the next chunk would end past it" if self.elapsed() <= self.limit
               else f"{self.elapsed():.0f} s have passed")
        return (f"time limit of {self.limit:g} s from the start reached after iteration {iteration} ({why}); "
                f"continue with --resume {run_dir}")


def run_chunks(loop: _Loop, ts, chunk, ckpts, watch, clock_start: float):
    """Trains chunk after chunk until the run's last iteration, opts.max_chunks, opts.time_limit (TimeBudget,
    seconds since `clock_start`) or (with opts.stop_at_target) the target; checkpoints and exports after each.
    Returns the last TrainState."""
    cfg, opts, log = loop.cfg, loop.opts, loop.log
    members, run_dir = opts.members, opts.run_dir
    n_members = len(members) if members else 1
    budget_left = TimeBudget(opts.time_limit, clock_start)
    ran = 0
    for _ in range(first(ts.iteration) // cfg.iterations_per_chunk, cfg.iterations // cfg.iterations_per_chunk):
        if opts.max_chunks is not None and ran >= opts.max_chunks:
            break
        if not budget_left.allows_next():
            log(budget_left.stop_message(first(ts.iteration), run_dir))
            break
        steps_before, t0 = first(ts.env_steps), time.perf_counter()
        ts, metrics = chunk(ts)
        metrics = jax.device_get(metrics)
        secs = time.perf_counter() - t0
        rate = (first(ts.env_steps) - steps_before) * n_members / secs
        per_member = [metrics] if not members else [jax.tree.map(lambda x: x[i], metrics) for i in range(n_members)]
        check_finite(ts, per_member, members, run_dir)
        checked = watch(ts) if watch else [{}] * n_members
        loop.record(metrics, per_member, checked, secs, rate)
        if watch and not opts.quiet:
            log(format_check_line(checked, opts.target_episodes, cfg.target_alpha))
        ckpts.save(first(ts.iteration), ts)
        if loop.primary:
            export_all(run_dir, ts, cfg, loop.env, members)
        interrupts.raise_pending()  # a Ctrl-C lost in a callback during the chunk: the checkpoint above is kept
        budget_left.record(time.perf_counter() - t0)
        ran += 1
        if opts.stop_at_target and watch is not None and watch.all_reached:
            log(f"target reached after iteration {first(ts.iteration)}; stopped (--stop-at-target)")
            break
    return ts


def train(cfg: TrainConfig, opts: RunOptions, log=print):
    """Runs (or, with opts.resume, resumes) training into opts.run_dir; returns (final TrainState, list of
    per-iteration metrics rows, env, trainer). See RunOptions for devices, impl, members and the target check
    (whose time counts from opts.clock_start, default this call). The training chunk compiles beside the
    warm-up and the target check beside the first chunk (compile_in_background)."""
    clock_start = time.perf_counter() if opts.clock_start is None else opts.clock_start
    env, physics_line = make_env(cfg, opts)
    trainer, mesh, (init, warmup, train_chunk) = make_programs(env, cfg, opts, log)
    ckpts = checkpoint.Checkpoints(opts.run_dir, include_buffer=opts.save_buffer, config=cfg)  # saved by every process
    primary = jax.process_index() == 0  # several hosts: only process 0 writes config, metrics and policies
    if jax.process_count() > 1:  # every process has checked the run directory before process 0 writes
        multihost_utils.sync_global_devices("advjax train: run directory checked")
    members = opts.members
    if opts.resume and ckpts.latest_step() is None:  # stopped before its first checkpoint: nothing to lose
        log(f"{opts.run_dir} has no checkpoint yet; training it from the beginning with its saved config")
        opts = dataclasses.replace(opts, resume=False)
    ts = initial_state(cfg, opts, ckpts, mesh, init, log)
    if opts.resume and primary:  # the run's end as this invocation extends it; no row past the checkpoint
        checkpoint.record_iterations(opts.run_dir, cfg.iterations)
        checkpoint.trim_metrics(os.path.join(opts.run_dir, "metrics.jsonl"), first(ts.iteration))
    compiled_for = shapes_of(ts)
    watch = None
    jobs = [(jax.jit(train_chunk, donate_argnums=0), (compiled_for,))]
    if opts.target_episodes:
        watch = TargetWatch(env, cfg, opts.target_episodes, len(members) if members else 1, bool(members),
                            clock_start, None if opts.quiet else log)
        jobs.append((watch.check, check_args(compiled_for)))
    compiling_note = (f"compiling the training chunk{' and the target check' if watch else ''} in the background "
                      f"({compile_cache.describe()})")
    compiling = compile_in_background(jobs)
    if not opts.resume:
        ts = warm_up(env, cfg, opts, ts, primary, warmup, log, (physics_line, compiling_note))
    else:
        log(physics_line)
        log(compiling_note)
    t0 = time.perf_counter()
    chunk, seconds = compiling[0].result()
    log(f"compiled the training chunk in {seconds:.1f} s ({time.perf_counter() - t0:.1f} s waited for it)")
    if shapes_of(ts) != compiled_for:  # the warm-up changed a weak type or a layout: compile for what it made
        t0 = time.perf_counter()
        chunk = jax.jit(train_chunk, donate_argnums=0).lower(ts).compile()
        log(f"the warm-up changed the state's types; compiled the training chunk again in "
            f"{time.perf_counter() - t0:.1f} s")
        if watch:
            watch.compiled = None
    elif watch:
        watch.compiled = compiling[1]
    writer = SummaryWriter(opts.run_dir) if primary else None
    metrics = os.path.join(opts.run_dir, "metrics.jsonl") if primary else os.devnull
    with open(metrics, "a" if opts.resume else "w") as jsonl:  # a fresh start drops rows of no checkpoint
        loop = _Loop(cfg, opts, env, log, primary, jsonl, writer)
        ts = run_chunks(loop, ts, chunk, ckpts, watch, clock_start)
    if primary:
        writer.close()
        if exports_missing(opts.run_dir, members):  # no chunk ran (a finished run, a time limit): from the checkpoint
            export_all(opts.run_dir, ts, cfg, env, members)
    return ts, loop.history, env, trainer


# ---- after training -------------------------------------------------------------------------------------------
def member_config(cfg, alpha, seed):
    return dataclasses.replace(cfg, alpha=alpha, seed=seed)


def exports_missing(run_dir: str, members=None) -> bool:
    """Whether a protagonist export of the run (every member's, for a population) is missing."""
    dirs = [os.path.join(run_dir, "members", member_name(a, s)) for a, s in members] if members else [run_dir]
    return not all(os.path.isfile(os.path.join(d, "policy_protagonist.npz")) for d in dirs)


def export_all(run_dir, ts, cfg, env, members=None):
    """The run's policy exports; a population's under run_dir/members/<a..-s..>/ with their own config."""
    if not members:
        return checkpoint.export_policies(run_dir, ts, cfg, env)
    paths = []
    for i, (alpha, seed) in enumerate(members):
        d = os.path.join(run_dir, "members", member_name(alpha, seed))
        os.makedirs(d, exist_ok=True)
        paths += checkpoint.export_policies(d, member(ts, i, buffer=False), member_config(cfg, alpha, seed), env)
    return paths


def evaluate_after_training(env, trainer, ts, cfg, members, episodes, run_dir):
    """--eval-episodes: the Table I conditions for every member, printed and written to run_dir/eval.json."""
    results = []
    for i, (alpha, seed) in enumerate(members or [(cfg.alpha, cfg.seed)]):
        member_ts = member(ts, i, buffer=False) if members else ts
        res = evaluate_run_state(env, member_ts, member_config(cfg, alpha, seed), episodes=episodes)
        results.append({**res, "seed": seed})
        if members:
            print(f"## {member_name(alpha, seed)}")
        print(format_table(res))
    replace_file(os.path.join(run_dir, "eval.json"), json.dumps(results if members else results[0], indent=1))


def read_summary(run_dir: str) -> dict | None:
    """The run's summary.json, or None where it has none (or an unreadable one, which the new one replaces)."""
    try:
        with open(os.path.join(run_dir, "summary.json")) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def run_summary(history, members, iteration, env_steps, seconds, check_episodes, previous=None) -> dict:
    """What the run reached (written to summary.json): per member the last target check's rates and the
    time to target (None if never reached in this invocation); for the run, the time at which every member
    had reached it. A member this invocation did not check keeps its row of `previous` (the summary a resumed
    run had), so a resume that trains no chunk loses nothing."""
    before = {m["name"]: m for m in (previous or {}).get("members", [])}
    rows = []
    for i, (alpha, seed) in enumerate(members):
        checks = [r for r in history if "time_to_target_s" in r and int(r.get("member", 0)) == i]
        name = member_name(alpha, seed)
        if not checks and name in before:
            rows.append(before[name])
            continue
        last = checks[-1] if checks else {}
        rows.append({"name": name, "alpha": alpha, "seed": seed, "time_to_target_s": last.get("time_to_target_s"),
                     **{k.split("/", 1)[1] + "_success": v for k, v in last.items() if k.startswith("check/")}})
    times = [r["time_to_target_s"] for r in rows]
    return {"iteration": iteration, "env_steps": env_steps, "seconds": seconds, "check_episodes": check_episodes,
            "time_to_target_s": max(times) if None not in times else None, "members": rows, "device": device_name()}


def run(cfg: TrainConfig, opts: RunOptions, log=print) -> dict:
    """train(), then summary.json, the evaluation of opts.eval_episodes, and the final lines; returns the
    summary."""
    members = opts.members
    t0 = time.perf_counter()
    previous = read_summary(opts.run_dir) if opts.resume else None
    ts, history, env, trainer = train(cfg, opts, log)
    summary = run_summary(history, members or [(cfg.alpha, cfg.seed)], first(ts.iteration),
                          first(ts.env_steps), time.perf_counter() - t0, opts.target_episodes, previous)
    if jax.process_index() == 0:  # several hosts: process 0 writes, as for metrics
        replace_file(os.path.join(opts.run_dir, "summary.json"), json.dumps(summary, indent=1))  # whole, as exports
    if opts.eval_episodes:
        evaluate_after_training(env, trainer, ts, cfg, members, opts.eval_episodes, opts.run_dir)
    if members:
        for m in summary["members"]:
            print(f"{m['name']}: time to target {seconds_or_never(m['time_to_target_s'])}")
    print("\n".join(final_lines(summary, cfg, opts.run_dir, population=bool(members))))
    return summary
