"""Evaluate trained runs under disturbances: the paper's Table I (success rate against amplitude).

    python evaluate.py runs/adv runs/sac --adversary-from runs/adv --episodes 100 --out results/table1.json

Each run's protagonist (its latest checkpoint) is evaluated with a fixed key, so every policy sees the same
episodes and the same noise, under: no disturbance (`zero`), uniform noise U(-1, 1) scaled by alpha
(`random`), and a trained adversary scaled by alpha (`adversary`: the run's own for Adv-SAC runs, or the one
of --adversary-from). Every cell (source, alpha) is one call of one compiled program, its source and alpha
traced; zero does not depend on alpha and any source at alpha 0 is zero, so that cell runs once. A line per
cell shows the progress and the time left. Success is the paper's ("the valve reached the target at least
once in the episode"); ROBEL's final-step success is saved too.

Without --out the tables are written beside the first run: RUN/table1.json for a run directory,
<policy>.table1.json beside an exported <policy>.npz (a .md beside each; figures in the same folder). A file
of that name that evaluate.py did not write is never replaced: pass --out.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import time
import types

from advjax.run import interrupts  # nothing heavy: installed before the libraries below load
from advjax.run import stderr_filter  # nothing heavy: installed before the libraries below load

if __name__ == "__main__":
    interrupts.install()
    stderr_filter.install()  # XLA's slow-compile banner off the terminal (advjax.run.stderr_filter)
try:  # Ctrl-C while the libraries load (seconds): one line and status 130, as later on
    from advjax.io import checkpoint
    from advjax.run import cli
    from advjax.run import compile_cache
    from advjax.run import cpu_pool
    from advjax.evaluation import report_format
    from advjax.evaluation import reports
    from advjax.evaluation.reports import TWO_ARM_ALPHA
    from advjax.io import runs
    from advjax.run.cli import UsageError
    from advjax.run.compile_cache import NO_CACHE_HELP
    from advjax.evaluation.evaluators import TABLE_ALPHAS, device_name, plan_cells
    from advjax.evaluation.stats import aggregate_seeds
    from advjax.evaluation.exploit import ExploitBudget
    from advjax.types import SOURCES, Source
    from envs import robel
    from envs.dclaw import PROFILES as DCLAW_PROFILES
    interrupts.raise_pending()  # one lost in a callback while the libraries loaded
except BaseException as error:  # an import's ImportError around the Ctrl-C too (advjax.run.interrupts)
    if not interrupts.caused_by_interrupt(error):
        raise
    print("interrupted before the run started; nothing was written", file=sys.stderr)
    raise SystemExit(130) from None

VIDEO_FORMATS = ("gif", "mp4")
SIM2SIM_MODELS = ("advjax", "robel")  # --sim2sim's choices; the bare flag means the first


@dataclasses.dataclass(frozen=True)
class EvalOptions:
    """One evaluation: the policies, the conditions of Table I and the reports added to it."""

    runs: tuple[str, ...] = ()  # run directories made by train.py, or exported policy_*.npz files
    # run (or policy_adversary.npz) whose adversary attacks every protagonist (none: each Adv-SAC run's own)
    adversary_from: str | None = None
    alphas: tuple[float, ...] = TABLE_ALPHAS  # comma-separated amplitudes (Table I's)
    sources: tuple[str, ...] = (Source.ZERO, Source.RANDOM, Source.ADVERSARY)  # disturbance sources to evaluate
    episodes: int = 100  # episodes per condition
    seed: int = 0  # evaluation key (the same for every policy)
    deterministic_adversary: bool = False  # the adversary acts with tanh(mean) instead of sampling its policy
    sweep: bool = False  # also sweep alpha from 0 to --sweep-max (one vmapped call per source) and plot Fig. 4
    sweep_max: float = 1.4  # largest alpha of the sweep
    sweep_step: float = 0.1  # alpha step of the sweep
    valve_alpha: float | None = None  # also record the valve angle against time at this alpha and plot Fig. 5
    # also scale each task parameter (damping, friction, gain, mass...) by 0.5..2 and the first two jointly, one
    # vmapped call per grid (model-mismatch table and heat map)
    mismatch: bool = False
    mismatch_source: str = Source.ZERO  # disturbance during the mismatch grid
    mismatch_alpha: float = 0.0  # its amplitude
    # DoubleArmPick: the second robot's amplitude in Fig. 6 (the paper's test scripts': 0.2; 1: full amplitude)
    two_arm_alpha: float = TWO_ARM_ALPHA
    # write the Table I results as JSON here (a .md table, sweep.json, valve_angle.json and PNG figures beside
    # it; two_arm.json and fig6_two_arm.png for DoubleArmPick policies); none: beside the first run
    # (RUN/table1.json, or <policy>.table1.json beside an export)
    out: str | None = None
    # also write rollout videos of each policy per evaluated source (zero at alpha 0, the others at --video-alpha)
    # to DIR: <algo>_<run>_<source>_a<alpha>_ep<i>.<format>
    video: str | None = None
    video_episodes: int = 2  # episodes per video condition
    video_alpha: float | None = None  # amplitude of the videos' disturbances (none: 0.8; DoubleArmPick's 0.2)
    video_format: str = "gif"  # gif (Pillow) or mp4 (needs ffmpeg on PATH)
    video_size: tuple[int, int] = (320, 240)  # video frame WIDTHxHEIGHT
    # DClawTurnFixed: also run each protagonist export in plain MuJoCo C next to MJX per source and alpha (a
    # 'sim2sim' entry per policy in the JSON, a table in the .md). 'advjax' (the default value): advjax's own model
    # under --sim2sim-physics, both engines stepping the same disturbance; 'robel': ROBEL 0.1.2's original model
    # and settings (fetch it once with `python -m envs.robel`), every Table I cell next to the MJX evaluation's
    sim2sim: str | None = None
    sim2sim_episodes: int | None = None  # episodes per sim-to-sim condition (none: 20; --sim2sim robel: --episodes)
    sim2sim_physics: str = "faithful"  # physics profile of the MuJoCo C side (MJX uses the policy's own)
    # also train fresh adversaries from scratch against each frozen protagonist (--exploit-seeds per alpha, all
    # vmapped) and report its success under them (exploitability)
    exploit: bool = False
    exploit_alphas: tuple[float, ...] | None = None  # amplitudes of the fresh adversaries (none: the non-zero --alphas)
    exploit_seeds: int = 3  # fresh adversaries per alpha
    exploit_budget: ExploitBudget = ExploitBudget()  # their training, from the --exploit-* flags of its fields


# Flags whose text is parsed (and checked, in the order of the fields) by `options`, not by argparse; and paths,
# kept as given (a path "none" is not None).
TEXT_FLAGS = ("alphas", "sources", "video_size", "exploit_alphas")
FLAG_TYPES = {name: str for name in TEXT_FLAGS + ("adversary_from", "out", "video")}
METAVARS = {"adversary_from": "RUN", "alphas": "A,A,...", "sources": "S,S,...", "valve_alpha": "ALPHA",
            "two_arm_alpha": "ALPHA",
            "mismatch_source": "SOURCE", "out": "PATH", "video": "DIR", "video_format": "FORMAT",
            "video_size": "WxH", "sim2sim_physics": "PROFILE", "exploit_alphas": "A,A,..."}
EXPLOIT_FLAGS = {"num_envs": "exploit-envs", "updates_per_rollout": "exploit-updates", "batch_size": "exploit-batch"}
EXPLOIT_SKIP = ("buffer_capacity",)  # every rollout of the budget fits


def shown_defaults() -> types.SimpleNamespace:
    """EvalOptions' defaults as they are written on the command line."""
    d = EvalOptions()
    shown = {f.name: getattr(d, f.name) for f in dataclasses.fields(d)}
    shown.update(alphas=",".join(f"{a:g}" for a in d.alphas), sources=",".join(d.sources),
                 video_size="x".join(str(n) for n in d.video_size))
    return types.SimpleNamespace(**shown)


def build_parser() -> argparse.ArgumentParser:
    p = cli.Parser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                   formatter_class=argparse.RawDescriptionHelpFormatter)
    comments = cli.field_comments(EvalOptions)
    p.add_argument("runs", nargs="+", help=comments["runs"])
    names = [f.name for f in dataclasses.fields(EvalOptions)]
    split = names.index("sim2sim")
    flags = dict(defaults=shown_defaults(), types=FLAG_TYPES, metavars=METAVARS)
    cli.add_flags(p, EvalOptions, skip=names[:1] + names[split:], **flags)
    p.add_argument("--sim2sim", nargs="?", const=SIM2SIM_MODELS[0], default=None, choices=SIM2SIM_MODELS,
                   help=comments["sim2sim"])
    cli.add_flags(p, EvalOptions, skip=names[:split + 1] + ["exploit_budget"], **flags)
    cli.add_flags(p, ExploitBudget, prefix="exploit-", skip=EXPLOIT_SKIP, names=EXPLOIT_FLAGS,
                  types={"hidden": str}, metavars={"hidden": "N,N,..."}, notes={"batch_size": "batch size"},
                  template="{comment} (fresh adversaries; default: {default})")
    p.add_argument("--no-compile-cache", action="store_true", help=NO_CACHE_HELP)
    return p


def parse_floats(text: str, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in cli.comma_items(text))
    except ValueError:
        raise UsageError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if not values:
        raise UsageError(f"{what} is empty; give at least one value, e.g. 0,0.5,0.8,1.0")
    return values


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--video-size must be WIDTHxHEIGHT, e.g. 320x240, got {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise UsageError(f"--video-size must be between 16x16 and 4096x4096, got {text!r}")
    return w, h


def options(args: argparse.Namespace) -> EvalOptions:
    """The evaluation the command line asks for, its text parsed and every value checked (UsageError)."""
    given = {**cli.given(args, EvalOptions, skip=("runs", "sim2sim", "exploit_budget")),
             "runs": tuple(args.runs), "sim2sim": args.sim2sim}
    opts = dataclasses.replace(EvalOptions(), **{k: v for k, v in given.items() if k not in TEXT_FLAGS})
    for check in (_table_options, _figure_options, _video_options, _sim2sim_options, _exploit_options):
        opts = dataclasses.replace(opts, **check(opts, given, args))
    return opts


def _table_options(opts: EvalOptions, given: dict, args) -> dict:
    out = {}
    if "alphas" in given:
        out["alphas"] = parse_floats(given["alphas"], "--alphas")
        cli.check_amplitudes(out["alphas"], "--alphas")
    if "sources" in given:
        try:
            out["sources"] = tuple(cli.comma_items(given["sources"]))
        except ValueError as e:
            raise UsageError(f"--sources must be comma-separated conditions: {e}") from None
        for s in out["sources"]:
            if s not in SOURCES:
                raise UsageError(f"unknown condition {s!r}; choose from {', '.join(SOURCES)}")
    if opts.episodes < 1:
        raise UsageError("--episodes must be >= 1")
    real = [os.path.realpath(run) for run in opts.runs]  # a run given twice would count as two seeds of one method
    for i, path in enumerate(real):
        if path in real[:i]:
            raise UsageError(f"{opts.runs[i]} is given twice (as {opts.runs[real.index(path)]}); give each run once")
    if opts.out:  # checked now: the tables are written after the first policy's evaluation
        if os.path.isdir(opts.out):
            example = os.path.join(opts.out, "eval.json")
            raise UsageError(f"--out {opts.out} is a directory; give a file, e.g. {example}")
        cli.check_writable_dir(os.path.dirname(os.path.abspath(opts.out)), "--out")
    return out


def _figure_options(opts: EvalOptions, given: dict, args) -> dict:
    if opts.sweep:
        if not opts.sweep_step > 0:
            raise UsageError(f"--sweep-step must be > 0, got {opts.sweep_step}")
        cli.check_amplitudes([opts.sweep_max], "--sweep-max")
    if opts.mismatch and opts.mismatch_source not in SOURCES:
        raise UsageError(f"unknown condition {opts.mismatch_source!r} for --mismatch-source")
    cli.check_amplitudes([opts.mismatch_alpha], "--mismatch-alpha")
    cli.check_amplitudes([opts.two_arm_alpha], "--two-arm-alpha")
    if opts.valve_alpha is not None:
        cli.check_amplitudes([opts.valve_alpha], "--valve-alpha")
    return {}


def _video_options(opts: EvalOptions, given: dict, args) -> dict:
    if opts.video_episodes < 1:
        raise UsageError(f"--video-episodes must be >= 1, got {opts.video_episodes}")
    if opts.video_alpha is not None:
        cli.check_amplitudes([opts.video_alpha], "--video-alpha")
    fmt = opts.video_format.lstrip(".").lower()
    if fmt not in VIDEO_FORMATS:
        raise UsageError(f"unknown --video-format {fmt!r}; choose from {', '.join(VIDEO_FORMATS)}")
    if opts.video:
        cli.check_writable_dir(opts.video, "--video")
    if opts.video and fmt == "mp4" and shutil.which("ffmpeg") is None:
        raise UsageError("--video-format mp4 needs an ffmpeg binary on PATH and none was found; use gif")
    return {"video_format": fmt, **({"video_size": parse_size(given["video_size"])} if "video_size" in given else {})}


def _sim2sim_options(opts: EvalOptions, given: dict, args) -> dict:
    episodes = opts.sim2sim_episodes
    if episodes is None:
        episodes = opts.episodes if opts.sim2sim == "robel" else 20
    if episodes < 1:
        raise UsageError(f"--sim2sim-episodes must be >= 1, got {episodes}")
    if opts.sim2sim == "robel":
        try:
            robel.reference()
        except robel.MissingReference as e:
            raise UsageError(f"--sim2sim robel: {e}") from None
    if opts.sim2sim_physics not in DCLAW_PROFILES:
        raise UsageError(f"--sim2sim-physics {opts.sim2sim_physics!r} is not a physics profile; choose from "
                         f"{', '.join(DCLAW_PROFILES)}")
    return {"sim2sim_episodes": episodes}


def _exploit_options(opts: EvalOptions, given: dict, args) -> dict:
    if not opts.exploit:
        return {}
    if opts.exploit_seeds < 1:
        raise UsageError(f"--exploit-seeds must be >= 1, got {opts.exploit_seeds}")
    text = given.get("exploit_alphas")
    alphas = parse_floats(text, "--exploit-alphas") if text else tuple(a for a in opts.alphas if a > 0)
    if not alphas or 0 in alphas:
        raise UsageError("--exploit needs non-zero amplitudes (--exploit-alphas, or non-zero --alphas)")
    cli.check_amplitudes(alphas, "--exploit-alphas")
    if len(set(alphas)) < len(alphas):
        raise UsageError(f"--exploit-alphas lists an amplitude twice: {text}")
    budget = cli.given(args, ExploitBudget, prefix="exploit-", skip=EXPLOIT_SKIP)
    try:
        if "hidden" in budget:
            budget["hidden"] = cli.parse_int_tuple(budget["hidden"])
        budget = dataclasses.replace(opts.exploit_budget, **budget)
    except ValueError as e:
        raise UsageError(f"bad --exploit-* setting: {e}") from None
    return {"exploit_alphas": alphas, "exploit_budget": budget}


@dataclasses.dataclass
class Collected:
    """The reports evaluated so far, per kind."""

    results: list = dataclasses.field(default_factory=list)  # Table I, one entry per policy
    sweeps: list = dataclasses.field(default_factory=list)  # Fig. 4
    valves: list = dataclasses.field(default_factory=list)  # Fig. 5
    mismatches: list = dataclasses.field(default_factory=list)
    two_arms: list = dataclasses.field(default_factory=list)  # Fig. 6
    video_labels: set = dataclasses.field(default_factory=set)


TABLE_NAME = "table1.json"  # the default results file of a run directory (<policy>.table1.json for an export)


def default_out(first_run: str) -> str:
    """Where the tables go without --out: RUN/table1.json for a run directory, <policy>.table1.json beside an
    exported <policy>.npz."""
    if first_run.endswith(".npz"):
        return os.path.splitext(first_run)[0] + "." + TABLE_NAME
    return os.path.join(first_run, TABLE_NAME)


def own_output(path: str) -> bool:
    """Whether the file at `path` (a table JSON, its .md or _seeds.json) looks like evaluate.py's own: a JSON
    list of entries with "alphas", or Markdown starting with a "## " heading (or empty)."""
    try:
        with open(path) as f:
            text = f.read()
    except (OSError, UnicodeDecodeError):
        return False
    if path.endswith(".md"):
        return text == "" or text.startswith("## ")
    try:
        data = json.loads(text)
    except ValueError:
        return False
    return isinstance(data, list) and all(isinstance(e, dict) and "alphas" in e for e in data)


def check_default_out(out: str) -> None:
    """A UsageError unless the default results file `out` and the files beside it can be written without
    replacing a file evaluate.py did not make."""
    stem = os.path.splitext(out)[0]
    for path in (out, stem + ".md", stem + "_seeds.json"):
        if os.path.exists(path) and not (os.path.isfile(path) and own_output(path)):
            raise UsageError(f"{path} exists and was not written by evaluate.py; pass --out PATH to write the "
                             f"tables elsewhere")
    cli.check_writable_dir(os.path.dirname(os.path.abspath(out)), "--out (the default results folder)")


def fmt_seconds(s: float) -> str:
    return f"{s:.1f} s" if s < 600 else f"{s / 60:.1f} min"


# Cells of at most this many episodes run on every CPU at once, with XLA's default CPU thread pool: a quarter of
# the ~1,024 factorisations per call from which the pool's batched Cholesky splits its batch and can hang two
# calls that run at once (advjax.run.cpu_pool). --exploit and --mismatch batch many more envs per call: with them
# (or ADVJAX_CPU_POOL=one) the pool is the one-thread one and the cells run one at a time.
CELL_THREADS_MAX_EPISODES = 256
# DoubleArmPick's 22-dof Hessians split the batched Cholesky from far smaller batches: two 64-episode cells at
# once hung on 2 cores (jaxlib 0.10.2, results/double_arm_cpu_eval/README.md), 32 ran.
TASK_CELL_THREADS_MAX_EPISODES = {"DoubleArmPick": 32}


def cell_threads(args: argparse.Namespace) -> bool:
    """Whether this evaluation keeps XLA's default CPU pool and runs its cells on a host thread per CPU (only
    Table I-like cells of at most CELL_THREADS_MAX_EPISODES episodes, fewer for the tasks of
    TASK_CELL_THREADS_MAX_EPISODES among the policies', and not with ADVJAX_CPU_POOL=one)."""
    if os.environ.get(cpu_pool.ENV_VAR, "").strip().lower() == "one":
        return False

    def given(name):  # the flag's value, or its default where it was not given
        value = getattr(args, name, None)
        return getattr(EvalOptions(), name) if value is None else value

    paths = list(given("runs") or ()) + ([given("adversary_from")] if given("adversary_from") else [])
    most = min([CELL_THREADS_MAX_EPISODES] + [TASK_CELL_THREADS_MAX_EPISODES.get(runs.task_of(p), CELL_THREADS_MAX_EPISODES)
                                              for p in paths])
    video = given("video") is not None and given("video_episodes") > most
    return not (given("exploit") or given("mismatch") or video) and given("episodes") <= most


def cell_workers(threads: bool) -> int:
    """Cells evaluated at once: the CPUs this process may use where JAX computes on the CPU and `threads`, else 1."""
    import jax

    if not threads or jax.default_backend() != "cpu":
        return 1
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class Progress:
    """The progress lines of one kind of report on stdout, flushed: a line per compile and one per cell as it
    finishes, "[3/9] run  random alpha=0.5: 97% success (100 ep)  12.3 s, about 74 s left", counted over every
    policy of the evaluation (`total` cells)."""

    def __init__(self, total: int, title: str = ""):
        self.total, self.title = total, title
        self.done, self.seconds, self.label, self._since = 0, 0.0, "", None

    def compiled(self, seconds: float) -> None:
        print(f"{self.title}compiled the evaluation program of {self.label} in {seconds:.1f} s", flush=True)

    def begin(self) -> None:
        """The cells of one table start: the time left counts the wall time spent in cells so far."""
        self._since = time.perf_counter()

    def cell(self, source: str, alpha: float, res: dict, seconds: float) -> None:
        self.done += 1
        now = time.perf_counter()
        self.seconds += (now - self._since) if self._since is not None else seconds
        self._since = now
        if "success_once" in res:
            value = f"{100 * float(res['success_once'].mean()):.0f}% success"
        else:
            value = f"return {float(res['return'].mean()):.1f}"
        n = int(res["return"].shape[0])
        left = self.seconds / self.done * (self.total - self.done)
        cond = "zero (no disturbance)" if source == Source.ZERO else f"{source} alpha={alpha:g}"
        print(f"[{self.title}{self.done}/{self.total}] {self.label}  {cond}: {value} ({n} ep)  {seconds:.1f} s"
              + (f", about {fmt_seconds(left)} left" if self.done < self.total else ", done"), flush=True)


def run(opts: EvalOptions, workers: int = 1) -> None:
    """Every report `opts` asks for, per policy, printed and written after each policy (to --out, or beside the
    first run), with a progress line per cell; `workers` cells at a time."""
    shared_adv = None
    if opts.adversary_from:
        shared_adv = runs.load_adversary(opts.adversary_from)
    print(f"evaluating on {device_name()}", flush=True)
    compiled, done, seed_groups = reports.Compiled(opts.episodes, workers), Collected(), []
    policies = [pol for path in opts.runs for pol in runs.load_all(path)]
    out = opts.out
    if out is None:  # checked before the first (long) evaluation, as --out is
        out = default_out(opts.runs[0])
        check_default_out(out)
    pairings = [reports.pair(pro, shared_adv or pro.adversary, opts.sources, opts.deterministic_adversary, compiled)
                for pro in policies]
    cells = [len(plan_cells(p.sources, opts.alphas)) for p in pairings]
    progress = Progress(sum(cells))
    kinds = len({(p.pro.task, p.pro.physics, p.lineup, p.adversary_deterministic) for p in pairings})
    print(f"Table I of {len(pairings)} polic{'y' if len(pairings) == 1 else 'ies'}: {sum(cells)} cells of "
          f"{opts.episodes} episodes (sources {','.join(opts.sources)} x alphas "
          f"{','.join(f'{a:g}' for a in opts.alphas)}; zero, and any source at alpha 0, run once), "
          f"{kinds} compiled program{'s' if kinds > 1 else ''}, {workers} cell{'s' if workers > 1 else ''} at a time",
          flush=True)
    for p in pairings:
        progress.label = runs.short_name(p.pro.source)
        res = evaluate_pairing(opts, p, compiled, done, progress)
        seed_groups = aggregate_seeds(done.results)
        # after every policy, before its table is shown: an evaluation cut short keeps what it showed
        report_format.write_tables(out, done.results, seed_groups, done.two_arms)
        print(report_format.format_policy(res, p.lineup.mode))
    summary = report_format.format_summary(seed_groups, done.two_arms)
    if summary:
        print(summary)
    # the tables were written after the last policy
    report_format.write_figures(os.path.dirname(os.path.abspath(out)), done.sweeps, done.valves,
                                done.mismatches, done.two_arms)
    print(f"wrote {out} (and its .md){'' if opts.out else '; pass --out PATH to write elsewhere'}", flush=True)


def evaluate_pairing(opts: EvalOptions, p: reports.Pairing, compiled: reports.Compiled, done: Collected,
                     progress: Progress | None = None) -> dict:
    """Table I of one pairing and the reports `opts` adds (collected in `done`); returns its Table I entry,
    which holds its sim-to-sim and exploitability entries. `progress` gets a line per Table I cell."""
    ev, alphas, seed = compiled.evaluator(p), list(opts.alphas), opts.seed
    res = reports.table(ev, p, alphas, seed, progress=progress)
    done.results.append(res)
    if opts.sweep:
        sweep = reports.sweep_alphas(opts.sweep_max, opts.sweep_step)
        sweep_progress = Progress(len(plan_cells([s for s in p.sources if s != Source.ZERO], sweep)), "sweep ")
        sweep_progress.label = progress.label if progress is not None else runs.short_name(p.pro.source)
        done.sweeps.append(reports.alpha_sweep(ev, p, sweep, seed, progress=sweep_progress))
    if opts.mismatch:
        done.mismatches.append(reports.mismatch(p, opts.episodes, opts.mismatch_alpha, opts.mismatch_source, seed))
    if opts.valve_alpha is not None:
        done.valves.append(reports.valve_curves(ev, p, opts.valve_alpha, seed))
    if p.pro.task == reports.TWO_ARM_TASK:
        done.two_arms.append(reports.two_arm(res, ev, p, seed, opts.two_arm_alpha))
    if opts.sim2sim and p.pro.task != reports.SIM2SIM_TASK:
        print(f"note: sim-to-sim covers {reports.SIM2SIM_TASK} only; {p.pro.source} is {p.pro.task}",
              file=sys.stderr)
    elif opts.sim2sim:
        kw = dict(episodes=opts.sim2sim_episodes, seed=seed, deterministic_adversary=opts.deterministic_adversary)
        entry = (reports.sim2sim_robel(p.pro, p.adv, res, p.sources, alphas, mjx_episodes=opts.episodes, **kw)
                 if opts.sim2sim == "robel" else
                 reports.sim2sim(p.pro, p.adv, p.sources, alphas, physics=opts.sim2sim_physics, **kw))
        if entry is not None:
            res["sim2sim"] = entry
    if opts.exploit:
        res["exploit"] = reports.exploitability(compiled.exploiter(p, opts.exploit_budget), p,
                                                list(opts.exploit_alphas), opts.exploit_seeds, seed)
    if opts.video:
        for path in reports.videos(p, opts.video, done.video_labels, alpha=opts.video_alpha,
                                   episodes=opts.video_episodes, fmt=opts.video_format, size=opts.video_size,
                                   seed=seed):
            print(f"wrote {path}")
    return res


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    compile_cache.configure(enabled=not args.no_compile_cache)

    def body():
        threads = cell_threads(args)
        if not threads:  # on a CPU, a one-thread XLA pool: large batches otherwise hang (advjax.run.cpu_pool)
            cpu_pool.configure()
        opts = options(args)
        interrupts.raise_pending()  # one lost in a callback since the libraries loaded
        run(opts, cell_workers(threads))

    return cli.exit_status(body, "interrupted; the tables of the policies finished so far are written")


if __name__ == "__main__":
    sys.exit(cli.exit_now(main(), checkpoint.reads_abandoned))  # in a process of its own only
