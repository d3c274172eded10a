"""Evaluators of trained policies under disturbances.

Every condition uses the same fixed key, so two policies see the same episodes and the same noise. The
protagonist acts deterministically (tanh of its mean). A learned adversary samples from its stochastic
policy, which is what it is: with a deterministic reset and a deterministic adversary every episode would
be the same episode.

Two evaluators: `make_evaluator` (training's and exploitability's: one compile per source, the amplitudes
vmapped) and `CellEvaluator` (evaluate.py's: ONE compiled program of one cell, `episodes` episodes of one
source at one alpha, the source and alpha its traced arguments, called once per cell from the host; zero does
not depend on alpha and every source at alpha 0 is zero, so that cell runs once). The second compiles once per
config instead of once per source, and shows progress between its cells (benchmarks/eval_time.py). The model-
mismatch grid's evaluator is here too; statistics over seeds are advjax.evaluation.stats, Markdown tables
advjax.evaluation.tables.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from advjax.training import players
from advjax.training.acting import episode_summary, make_acting
from advjax.training.players import Lineup
from advjax.types import Source

# The paper's Table I amplitudes and 0.05, the undisturbed read: with a deterministic reset and policy, alpha 0's
# episodes are copies of one trajectory that differ only by rounding that depends on their row in the batch
# (benchmarks/batch_rounding.py), while noise this small gives independent episodes that are all but undisturbed.
TABLE_ALPHAS = (0.0, 0.05, 0.5, 0.8, 1.0)


def device_name() -> str:
    """The accelerator this process computes on, as logs and results name it (e.g. "NVIDIA H100 80GB HBM3",
    "cpu"), with the count where there are several."""
    devices = jax.devices()
    return devices[0].device_kind + (f" x{len(devices)}" if len(devices) > 1 else "")


# Per-step records of D'Claw episodes: the valve angle (rad, from 0 at reset) and its distance to the target.
TRACES = ("valve_angle", "valve_error")


def _summarise(r) -> dict:
    """The per-episode results of one rollout (and the valve's traces where the task has a valve)."""
    out = episode_summary(r)
    if "valve_angle" in r.metrics:
        out["valve_angle"] = r.metrics["valve_angle"].T  # [episodes, T]
        # |wrapped distance to the target| (rad), whichever way the valve turns: D'Claw's points = 1 - d / pi
        out["valve_error"] = (jnp.pi * (1.0 - r.metrics["points"])).T  # [episodes, T]
    return out


def make_evaluator(env, lineup: Lineup, episodes: int, adversary_deterministic: bool = False):
    """(pro_params, adv_params, obs_stats, alphas [A], key, source) -> dict of [A, episodes] arrays: the
    deterministic protagonist against `source` (static) at each amplitude."""
    rollout = make_acting(env, lineup.mode, episodes).rollout
    agents = players.make_agents(env, lineup)

    def one(pro_params, adv_params, obs_stats, alpha, key, source):
        pro = agents.protagonist(pro_params, obs_stats, deterministic=True)
        return _summarise(rollout(pro, agents.disturbance(source, adv_params, obs_stats, adversary_deterministic),
                                  alpha, key))

    def evaluate(pro_params, adv_params, obs_stats, alphas, key, source):
        return jax.vmap(lambda a: one(pro_params, adv_params, obs_stats, a, key, source))(alphas)

    return jax.jit(evaluate, static_argnames="source")


# The traced source of CellEvaluator's program: which action the adversary's slot takes.
SOURCE_IDS = {Source.ZERO: 0, Source.RANDOM: 1, Source.ADVERSARY: 2}


def cell_of(source: str, alpha: float) -> tuple[str, float]:
    """The cell that evaluates `source` at `alpha`: zero at any alpha, and any source at alpha 0 (its action
    scaled by 0), is the zero cell (zero, 0.0); every other pair is its own."""
    return (Source.ZERO.value, 0.0) if source == Source.ZERO or float(alpha) == 0.0 else (str(source), float(alpha))


def distinct_cells(pairs) -> list[tuple[str, float]]:
    """The distinct cells (cell_of) of the (source, alpha) `pairs`, in their first order."""
    return list(dict.fromkeys(cell_of(source, a) for source, a in pairs))


def plan_cells(sources, alphas) -> list[tuple[str, float]]:
    """The distinct cells (cell_of) of `sources` x `alphas`, in the order they are evaluated."""
    return distinct_cells((source, a) for source in sources for a in alphas)


def _stack(cells: list[dict]) -> dict:
    """Per-cell results [episodes, ...] of several cells as one dict of [cells, episodes, ...]."""
    return {k: np.stack([c[k] for c in cells]) for k in cells[0]}


class CellEvaluator:
    """One cell (source, alpha) of `episodes` episodes per call of ONE compiled program, the source and alpha
    traced: every cell of a table, a sweep or a valve curve reuses the program compiled for the first.

    The adversary's slot computes the learned adversary's action and the uniform noise from the step's key, as
    make_evaluator's programs do for their one source, and keeps the one the traced source picks (zero: zeros),
    so a cell's episodes are those of make_evaluator's at that source and alpha. They are the same numbers up to
    the rounding of their row in the batch (benchmarks/batch_rounding.py): make_evaluator batches all the
    amplitudes of a source, this program one cell of `episodes` (benchmarks/eval_time.py compares the two).

    `adv_params` None: no adversary (zero and random cells only). `run_cells` evaluates a list of cells with
    progress callbacks; calling the evaluator like make_evaluator's,
    (pro_params, adv_params, obs_stats, alphas [A], key, source) -> dict of [A, episodes], runs the cells of one
    source (the zero cell once)."""

    def __init__(self, env, lineup: Lineup, episodes: int, adversary_deterministic: bool = False, workers: int = 1):
        agents = players.make_agents(env, lineup)
        rollout = make_acting(env, lineup.mode, episodes).rollout
        n = agents.size.adv_action

        def cell(pro_params, adv_params, obs_stats, alpha, key, source_id):
            # adv_params None: no adversary, its slot is never picked
            learned = (players.zero(n) if adv_params is None else
                       agents.adversary(adv_params, obs_stats, adversary_deterministic))
            by_id = sorted({Source.ZERO: players.zero(n), Source.RANDOM: players.uniform(n),
                            Source.ADVERSARY: learned}.items(), key=lambda kv: SOURCE_IDS[kv[0]])
            pro = agents.protagonist(pro_params, obs_stats, deterministic=True)
            return _summarise(rollout(pro, players.pick(source_id, [p for _, p in by_id]), alpha, key))

        self.episodes, self.workers = episodes, max(1, int(workers))
        self._jit = jax.jit(cell)
        self._programs = {}  # argument structure and shapes -> compiled program
        self.compile_seconds = []  # per program compiled: seconds tracing and compiling it

    def _program(self, args, on_compile=None):
        leaves, tree = jax.tree.flatten(args)
        sig = (tree, tuple((np.shape(x), str(getattr(x, "dtype", type(x)))) for x in leaves))
        if sig not in self._programs:
            t = time.perf_counter()
            self._programs[sig] = self._jit.lower(*args).compile()
            seconds = time.perf_counter() - t
            self.compile_seconds.append(seconds)
            if on_compile is not None:
                on_compile(seconds)
        return self._programs[sig]

    def cell(self, pro_params, adv_params, obs_stats, source: str, alpha: float, key, on_compile=None) -> dict:
        """The per-episode results of one cell, as NumPy arrays [episodes, ...]."""
        args = (pro_params, adv_params, obs_stats, jnp.float32(alpha), key, jnp.int32(SOURCE_IDS[Source(source)]))
        return {k: np.asarray(v) for k, v in jax.device_get(self._program(args, on_compile)(*args)).items()}

    def run_cells(self, pro_params, adv_params, obs_stats, cells, key, progress=None) -> dict:
        """{cell: per-episode results} of every distinct cell_of of `cells` ((source, alpha) pairs), each
        evaluated once, `workers` cells at a time (host threads calling the one program; each cell's numbers do
        not depend on it). `progress` (optional): progress.compiled(seconds) after a compile,
        progress.begin() before the first cell and progress.cell(source, alpha, results, seconds) as each
        finishes."""
        todo = distinct_cells(cells)
        if not todo:
            return {}
        self._program((pro_params, adv_params, obs_stats, jnp.float32(0), key, jnp.int32(0)),
                      getattr(progress, "compiled", None))

        def one(c):
            t = time.perf_counter()
            return c, self.cell(pro_params, adv_params, obs_stats, *c, key), time.perf_counter() - t

        if progress is not None and hasattr(progress, "begin"):
            progress.begin()
        out, pool = {}, None
        if self.workers == 1 or len(todo) == 1:
            finished = map(one, todo)
        else:
            pool = concurrent.futures.ThreadPoolExecutor(min(self.workers, len(todo)))
            finished = (f.result() for f in concurrent.futures.as_completed([pool.submit(one, c) for c in todo]))
        try:
            for c, res, seconds in finished:
                out[c] = res
                if progress is not None:
                    progress.cell(c[0], c[1], res, seconds)
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
        return {c: out[c] for c in todo}

    def __call__(self, pro_params, adv_params, obs_stats, alphas, key, source, progress=None) -> dict:
        alphas = [float(a) for a in np.asarray(alphas).reshape(-1)]
        res = self.run_cells(pro_params, adv_params, obs_stats, [(source, a) for a in alphas], key, progress)
        return _stack([res[cell_of(source, a)] for a in alphas])


def make_cell_evaluator(env, lineup: Lineup, episodes: int, adversary_deterministic: bool = False,
                        workers: int = 1) -> CellEvaluator:
    return CellEvaluator(env, lineup, episodes, adversary_deterministic, workers)


def evaluate_policies(evaluator, pro_params, adv_params, obs_stats, alphas, sources, seed=0,
                      traces: bool = False, progress=None) -> dict:
    """Per source and alpha: the mean of each per-episode result and the return's standard deviation, as
    plain Python lists. With `traces`, also per step the mean, std, min and max over episodes of the valve
    angle and of its distance to the target. A CellEvaluator evaluates each distinct cell of the whole table
    once (plan_cells), reporting to `progress` (see CellEvaluator.run_cells)."""
    key = jax.random.key(seed)
    # The alphas as given, not as float32 rounds them; the device that ran the episodes (e.g. "cpu", "NVIDIA H100").
    out = {"alphas": [float(a) for a in alphas], "device": jax.devices()[0].device_kind}
    cells = None
    if isinstance(evaluator, CellEvaluator):
        cells = evaluator.run_cells(pro_params, adv_params, obs_stats, plan_cells(sources, out["alphas"]), key,
                                    progress)
    alphas = jnp.asarray(alphas, jnp.float32)
    for source in sources:
        if cells is not None:
            res = _stack([cells[cell_of(source, a)] for a in out["alphas"]])
        else:
            res = jax.device_get(evaluator(pro_params, adv_params, obs_stats, alphas, key, source))
        out[source] = {k: np.asarray(v).mean(axis=1).tolist() for k, v in res.items() if k not in TRACES}
        out[source]["return_std"] = np.asarray(res["return"]).std(axis=1).tolist()
        out[source]["episodes"] = int(np.asarray(res["return"]).shape[1])
        for name in TRACES if traces else ():
            if name in res:
                trace = np.asarray(res[name])  # [A, episodes, T]
                out[source][name] = {stat: getattr(np, stat)(trace, axis=1).tolist()
                                     for stat in ("mean", "std", "min", "max")}
    return out


def evaluate_run_state(env, ts, cfg, episodes: int, alphas=TABLE_ALPHAS, seed=0) -> dict:
    """The protagonist of a run under no disturbance, uniform noise and the run's own adversary."""
    evaluator = make_evaluator(env, Lineup.of(cfg), episodes)
    sources = ["zero", "random"] + (["adversary"] if cfg.algo == "adv-sac" else [])
    res = evaluate_policies(evaluator, ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats, alphas,
                            sources, seed)
    return {"task": cfg.task, "algo": cfg.algo, "train_alpha": cfg.alpha, **res}


MISMATCH_SCALES = (0.5, 0.75, 1.0, 1.5, 2.0)  # the RARL / Tessler et al. range for mass, applied to every field


def make_mismatch_evaluator(env, lineup: Lineup, episodes: int, adversary_deterministic: bool = False):
    """(pro_params, adv_params, obs_stats, env_params [G], alpha, key, source) -> dict of [G, episodes].

    `env_params` is a batch of the task's traced parameters (e.g. DClawParams with leading axis G): the whole
    grid is one vmapped, compiled call, since the parameters are traced model fields.
    """
    rollout = make_acting(env, lineup.mode, episodes).rollout
    agents = players.make_agents(env, lineup)

    def one(pro_params, adv_params, obs_stats, env_params, alpha, key, source):
        pro = agents.protagonist(pro_params, obs_stats, deterministic=True)
        adv = agents.disturbance(source, adv_params, obs_stats, adversary_deterministic)
        return episode_summary(rollout(pro, adv, alpha, key, env_params))

    def evaluate(pro_params, adv_params, obs_stats, env_params, alpha, key, source):
        return jax.vmap(lambda p: one(pro_params, adv_params, obs_stats, p, alpha, key, source))(env_params)

    return jax.jit(evaluate, static_argnames="source")


def scaled_params(env, field_scales: dict):
    """A batch of env params: the defaults with each named field multiplied by its [G] scale array."""
    base = env.default_params()
    return base.replace(**{f: getattr(base, f) * jnp.asarray(s, jnp.float32) for f, s in field_scales.items()})


def mismatch_grid(evaluator, env, pro_params, adv_params, obs_stats, alpha, source, scales=MISMATCH_SCALES,
                  seed=0) -> dict:
    """Success and return with each parameter of the task scaled alone, and the first two jointly."""
    key = jax.random.key(seed)
    fields = [f.name for f in dataclasses.fields(env.default_params())]
    out = {"scales": list(scales), "alpha": alpha, "source": source, "fields": fields, "single": {}}
    n = len(scales)
    for field in fields:
        grid = {f: jnp.asarray(scales if f == field else [1.0] * n) for f in fields}
        res = jax.device_get(evaluator(pro_params, adv_params, obs_stats, scaled_params(env, grid),
                                       jnp.float32(alpha), key, source))
        out["single"][field] = {k: np.asarray(v).mean(axis=1).tolist() for k, v in res.items()}
    if len(fields) >= 2:
        a, b = fields[:2]
        sa, sb = np.meshgrid(scales, scales, indexing="ij")
        grid = {f: jnp.ones(n * n) for f in fields}
        grid[a], grid[b] = jnp.asarray(sa.ravel()), jnp.asarray(sb.ravel())
        res = jax.device_get(evaluator(pro_params, adv_params, obs_stats, scaled_params(env, grid),
                                       jnp.float32(alpha), key, source))
        out["joint"] = {"fields": [a, b], **{k: np.asarray(v).mean(axis=1).reshape(n, n).tolist()
                                               for k, v in res.items()}}
    return out
