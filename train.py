"""Train Adv-SAC (protagonist + adversary) or the normal-SAC baseline on an advjax task.

    python train.py --task DClawTurnFixed --algo adv-sac --alpha 0.6
    python train.py --task DClawTurnFixed --algo sac --preset gpu --out runs/sac
    python train.py --resume runs/sac --iterations 96
    python train.py --task DoubleArmPick --algo adv-sac --preset gpu   # the adversary is the second robot
    python train.py --alpha 0.2,0.4,0.6,0.8 --seeds 4 --preset gpu --out runs/pop   # a population, one program

Presets: `cpu` (the default without a GPU; D'Claw to a valve-turning protagonist in about 10 minutes on
one CPU core), `gpu` (the default where JAX sees a GPU; for D'Claw the cpu recipe in 64 envs, chosen by time
to target; otherwise the paper's env-step budget spread over 512 parallel envs with large batches), `paper` (the paper's settings: 100-episode
phases, batch 256, one update per env step, about 1M env steps per agent), `tiny` (the tests' preset; a few
CPU minutes). Every field of the preset can be overridden by a flag.

Time to target: after every chunk the protagonist is evaluated (--target-episodes per condition, one fixed
key) and the first time it reaches the bar (TrainConfig.target_*: by default at least 95 % success under
uniform noise and 60 % against its own adversary, both at alpha 0.8) is logged; the run ends there
(--no-stop-at-target trains every iteration).

DoubleArmPick (goal-conditioned, HER) trains in external mode, the adversary driving the second robot
(normal SAC locks that robot at zero action), with the simultaneous schedule of the paper's two-robot code
(`--schedule alternating` for Algorithm 1), and has its own values for some preset fields (TASK_PRESETS).

Population: several training alphas and/or `--seeds N` train every (alpha, seed) member in one vmapped,
compiled run (advjax.training.population); each member has its own protagonist, adversary, buffer and key, and is
the same as the run `--alpha a --seed s` alone up to float rounding (which grows over a long run). Members'
policies are exported to DIR/members/a<alpha>-s<seed>/ and `evaluate.py DIR` evaluates them all (with mean
and spread over seeds).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time

from advjax.run import interrupts  # nothing heavy: installed before the libraries below load
from advjax.run import stderr_filter  # nothing heavy: installed before the libraries below load

if __name__ == "__main__":
    interrupts.install()
    stderr_filter.install()  # XLA's slow-compile banner off the terminal (advjax.run.stderr_filter)
try:  # Ctrl-C while the libraries load (seconds): one line and status 130, as later on
    import jax

    import envs
    from advjax.io import checkpoint
    from advjax.run import cli
    from advjax.run import compile_cache
    from advjax.run import cpu_pool
    from advjax.run import host
    from advjax.run.cli import UsageError
    from advjax.run.compile_cache import NO_CACHE_HELP
    from advjax.config import (COMPUTE_DTYPES, IMPLS, PRESETS, TINY_AGENT, RunOptions, SACConfig, TrainConfig,
                               default_preset, make_config, preset_fields)
    from advjax.run.host import env_backend, first_non_finite, make_device_mesh, parameters_finite, run_summary  # noqa: F401
    from advjax.run.host_format import seconds_or_never  # noqa: F401
    from advjax.training.population import member_name
    from advjax.types import Algo, Mode
    interrupts.raise_pending()  # one lost in a callback while the libraries loaded
except BaseException as error:  # an import's ImportError around the Ctrl-C too (advjax.run.interrupts)
    if not interrupts.caused_by_interrupt(error):
        raise
    print("interrupted before the run started; nothing was written", file=sys.stderr)
    raise SystemExit(130) from None

AGENTS = ("protagonist", "adversary")  # TrainConfig's SACConfig fields: set by the agents' own flags
SAC_SKIP = ("objective",)  # set from TrainConfig.adversary_objective, not a flag
NOT_FLAGS = ("resume", "members", "clock_start")  # RunOptions set from --resume, --alpha/--seeds and the clock
ADVERSARY_HELP = "adversary only: {comment} (default: as --{field})"


def parse_alphas(text: str) -> tuple[float, ...]:
    """The --alpha flag: one or several comma-separated amplitudes in [0, MAX_ALPHA]."""
    try:
        values = tuple(float(x) for x in cli.comma_items(text))
    except ValueError:
        raise UsageError(f"--alpha must be a number or comma-separated numbers, got {text!r}") from None
    if not values:
        raise UsageError("--alpha is empty; give e.g. 0.6 or 0.2,0.4,0.6,0.8")
    cli.check_amplitudes(values, "--alpha")
    return values


parse_alphas.__name__ = "alpha list"


def parse_args(argv):
    """The command line; a bad --alpha raises UsageError (every other bad value exits through argparse). Its
    help shows the defaults of the preset and task the command line names (or the device's preset)."""
    return make_parser(*help_preset(argv)).parse_args(argv)


def device_preset() -> str:
    """The preset a run here takes without --preset (default_preset()), told without initialising JAX: the
    parser is built before the CPU pool and jax.distributed are set up, which must come first
    (advjax.run.cpu_pool.computes_on_gpu)."""
    return default_preset("gpu" if cpu_pool.computes_on_gpu() else "cpu")


def help_preset(argv) -> tuple[str, str]:
    """(preset, task) whose values --help shows as defaults: those `argv` names where they are known, else the
    preset this device runs without --preset and TrainConfig's task."""
    probe = argparse.ArgumentParser(add_help=False)
    probe.add_argument("--preset", default=None)
    probe.add_argument("--task", default=None)
    try:
        known, _ = probe.parse_known_args(list(argv if argv is not None else sys.argv[1:]))
    except SystemExit:  # a flag given without its value: the real parser reports it
        known = argparse.Namespace(preset=None, task=None)
    preset = known.preset if known.preset in PRESETS else device_preset()
    task = known.task if known.task in envs.task_names() else TrainConfig.task
    return preset, task


# train.py --help's groups: (title, description, TrainConfig fields, SACConfig fields, RunOptions fields and the
# parser's own flags). Every flag of the rare groups (RARE) is listed by --help-all only.
GROUPS = (
    ("run", "What to train, for how long, where.",
     ("seed", "iterations"), (), ("resume", "preset", "seeds", "time_limit", "stop_at_target", "max_chunks")),
    ("task", None, ("task", "physics", "alpha", "disturbance_mode", "target_alpha", "target_noise_success",
                    "target_adversary_success"), (), ("target_episodes",)),
    ("algorithm", "SAC flags set the field of both agents; the adversary's own: --help-all.",
     ("algo", "adversary_objective", "num_envs", "pro_rollouts", "adv_rollouts", "updates_per_rollout",
      "warmup_rollouts", "buffer_capacity", "n_step", "normalize_obs", "schedule", "her_k", "adversary_her_k",
      "update_every", "iterations_per_chunk"),
     ("batch_size", "actor_lr", "critic_lr", "temperature_lr", "gamma", "tau", "init_temperature", "target_entropy",
      "reward_scale", "actor_delay", "grad_clip"), ()),
    ("networks", "Both agents' networks.", (), ("hidden", "critic_hidden", "layer_norm", "n_critics", "critic_atoms",
                                                 "v_min", "v_max"), ()),
    ("output", None, (), (), ("run_dir", "save_buffer", "quiet", "eval_episodes")),
    ("update path and backend", None, (), ("fused_update", "compute_dtype"),
     ("impl", "warp_contacts_per_env", "devices", "no_compile_cache")),
)
RARE = ("update path and backend", "the adversary's own", "several hosts")


def make_parser(preset: str | None = None, task: str | None = None, full: bool = False) -> argparse.ArgumentParser:
    """train.py's flags: the TrainConfig, SACConfig and RunOptions fields' (advjax.run.cli) and a few more, in GROUPS,
    their help showing preset `preset`'s values for `task` (default: the device's preset, TrainConfig's task).
    Without `full` the help leaves the RARE groups to --help-all."""
    preset = preset or device_preset()
    task = task or TrainConfig.task
    shown = make_config(*preset_fields(preset, task))
    epilog = __doc__.split("\n\n", 1)[1]
    p = cli.Parser(description=__doc__.split("\n\n")[0], epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter,
                   usage="%(prog)s [--task TASK] [--algo ALGO] [--alpha X[,X...]] [--preset PRESET] [--out DIR] [flag ...]\n"
                         "       %(prog)s --resume DIR [--iterations N]")
    p.add_argument("--help-all", action=_HelpAll, shown=(preset, task), help="every flag, the rare ones too")
    own = {
        "preset": lambda g: g.add_argument("--preset", default=None, help=f"one of {', '.join(PRESETS)} (default: "
                                           f"{device_preset()} on this device: gpu where JAX sees a GPU, else cpu)"),
        "resume": lambda g: g.add_argument("--resume", default=None, metavar="DIR",
                                           help="continue the run in DIR exactly (its config: flags may only extend "
                                                "--iterations)"),
        "seeds": lambda g: g.add_argument("--seeds", type=int, default=None, metavar="N",
                                          help="train N seeds (--seed .. --seed+N-1) of every alpha as one vmapped "
                                               "population"),
        "no_compile_cache": lambda g: g.add_argument("--no-compile-cache", action="store_true", help=NO_CACHE_HELP),
    }
    run_names = {f.name for f in dataclasses.fields(RunOptions)}
    sac_skip = set(SAC_SKIP)
    for title, description, train_fields, sac_fields, others in GROUPS:
        text = (description + " " if description else "") + (
            f"Defaults shown: preset {preset} for {task}." if title != "output" and (train_fields or sac_fields) else "")
        group = p.add_argument_group(title, text.strip() or None)
        for name in others:
            if name in own:
                own[name](group)
        if train_fields:
            cli.add_flags(group, TrainConfig, defaults=shown, skip=_all_but(TrainConfig, train_fields),
                          types={"alpha": parse_alphas}, metavars={"update_every": "K", "alpha": "X[,X...]"},
                          notes={"task": f"(one of {', '.join(envs.task_names())})",
                                 "alpha": "(several, comma-separated: a population)"})
        if sac_fields:
            cli.add_flags(group, SACConfig, defaults=shown.protagonist, skip=_all_but(SACConfig, sac_fields) | sac_skip,
                          choices={"compute_dtype": COMPUTE_DTYPES})
        options = [n for n in others if n in run_names and n not in own and n not in NOT_FLAGS]
        if options:
            cli.add_flags(group, RunOptions, skip=_all_but(RunOptions, options), names={"run_dir": "out"},
                          choices={"impl": IMPLS},
                          notes={"run_dir": "(default runs/<task>-<algo>-<preset>-s<seed>, or -pop for a population)"},
                          metavars={"run_dir": "DIR", "max_chunks": "N", "time_limit": "SECONDS", "devices": "N",
                                    "warp_contacts_per_env": "N", "eval_episodes": "N", "target_episodes": "N"})
    group = p.add_argument_group("the adversary's own", "Each sets the adversary's field, over the flag of both "
                                 f"agents and the preset. Defaults shown: preset {preset} for {task}.")
    group.add_argument("--adversary-lr", type=float, default=None, metavar="LR",
                       help="shorthand: the adversary's actor and critic learning rate (default: the protagonist's; "
                            "1e-4 in DoubleArmPick's gpu preset)")
    dests = cli.add_flags(group, SACConfig, prefix="adversary-", defaults=shown.adversary, skip=SAC_SKIP,
                          choices={"compute_dtype": COMPUTE_DTYPES}, template=ADVERSARY_HELP)
    for action in group._group_actions:  # where the preset gives the adversary its own value, that value
        field = next((f for f, d in dests.items() if d == action.dest), None)
        if field and getattr(shown.adversary, field) != getattr(shown.protagonist, field):
            action.help = action.help.replace(f"(default: as --{field.replace('_', '-')})",
                                              f"(default: {cli.default_text(getattr(shown.adversary, field))})")
    group = p.add_argument_group("several hosts")
    group.add_argument("--distributed", action="store_true",
                       help="several hosts: call jax.distributed.initialize() first (see advjax/training/sharding.py)")
    group.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                       help="with --distributed: process 0's address (auto-detected on SLURM/Open MPI)")
    group.add_argument("--num-processes", type=int, default=None, help="with --distributed: number of processes")
    group.add_argument("--process-id", type=int, default=None, help="with --distributed: this process, 0..N-1")
    _check_grouped(p)
    if not full:  # the rare groups' flags still parse; only their help waits for --help-all
        rare = [g for g in p._action_groups if g.title in RARE]
        hidden = sum(len(g._group_actions) for g in rare)
        for g in rare:
            for action in g._group_actions:
                action.help = argparse.SUPPRESS
            p._action_groups.remove(g)
        p.epilog = f"{hidden} rarer flags (the update path and backend, the adversary's own, several hosts): " \
                   f"--help-all\n\n{epilog}"
    return p


def _all_but(cls, names) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)} - set(names)


def _check_grouped(p) -> None:
    """Every TrainConfig, SACConfig and RunOptions field that is a flag has one (GROUPS names each once)."""
    flags = set(p._option_string_actions)
    for cls, skip in ((TrainConfig, AGENTS), (SACConfig, SAC_SKIP), (RunOptions, NOT_FLAGS)):
        for f in dataclasses.fields(cls):
            name = "--" + {"run_dir": "out"}.get(f.name, f.name.replace("_", "-"))
            if f.name not in skip and name not in flags:
                raise AssertionError(f"train.py's GROUPS leave out {cls.__name__}.{f.name}")


class _HelpAll(argparse.Action):
    """--help-all: the help with every group, then exit 0."""

    def __init__(self, option_strings, dest, shown=(None, None), **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)
        self.shown = shown

    def __call__(self, parser, namespace, values, option_string=None):
        make_parser(*self.shown, full=True).print_help()
        parser.exit()


def preset_name(args) -> str:
    """--preset, or the machine's default_preset()."""
    return args.preset or default_preset()


def config_flags(args) -> dict:
    """The TrainConfig fields given as flags (alpha: the first of --alpha)."""
    flags = cli.given(args, TrainConfig, skip=AGENTS)
    if "alpha" in flags:
        flags["alpha"] = flags["alpha"][0]
    return flags


def agent_flags(args) -> tuple[dict, dict]:
    """(the SACConfig fields given for both agents, the adversary's own: --adversary-lr, then
    --adversary-<field>)."""
    both = cli.given(args, SACConfig, skip=SAC_SKIP)
    own = {"actor_lr": args.adversary_lr, "critic_lr": args.adversary_lr} if args.adversary_lr is not None else {}
    own.update(cli.given(args, SACConfig, prefix="adversary-", skip=SAC_SKIP))
    return both, own


def check_preset(name: str) -> None:
    if name not in PRESETS:
        raise UsageError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")


def build_config(args) -> TrainConfig:
    """The preset (for the task) with every flag given over it."""
    name = preset_name(args)
    check_preset(name)
    flags = config_flags(args)
    task = flags.pop("task", None) or TrainConfig.task
    if task not in envs.task_names():
        raise UsageError(f"unknown task {task!r}; choose one of {', '.join(envs.task_names())}")
    fields, sac, adversary_sac = preset_fields(name, task)
    fields.update(flags)
    per_chunk = fields.get("iterations_per_chunk", TrainConfig.iterations_per_chunk)
    if "iterations" in flags and "iterations_per_chunk" not in flags and fields["iterations"] % per_chunk:
        fields["iterations_per_chunk"] = math.gcd(fields["iterations"], per_chunk)
    both, own = agent_flags(args)
    try:
        cfg = make_config(fields, {**sac, **both}, {**adversary_sac, **both, **own})
        if envs.has_physics(cfg.task):  # the profile is the env's: checked before the run directory is
            envs.check_config(cfg.task, physics=cfg.physics)
    except (ValueError, TypeError) as e:
        raise UsageError(str(e)) from None
    return cfg


def population_members(args, cfg):
    """[(alpha, seed)] of a population run, or None for a single run."""
    alphas = list(args.alpha or [cfg.alpha])
    if args.seeds is not None and args.seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {args.seeds}")
    seeds = [cfg.seed + i for i in range(args.seeds or 1)]
    if len(alphas) == 1 and len(seeds) == 1:
        return None
    if len(set(alphas)) != len(alphas):
        raise UsageError(f"--alpha lists an amplitude twice: {','.join(map(str, alphas))}")
    names = [member_name(a, cfg.seed) for a in alphas]
    if len(set(names)) != len(names):  # exports go to members/<name>: one would overwrite another
        clash = next(n for n in names if names.count(n) > 1)
        same = " and ".join(str(a) for a, n in zip(alphas, names) if n == clash)
        raise UsageError(f"--alpha {same} share the export name {clash}; give amplitudes that differ within 6 "
                         "significant digits")
    if cfg.algo == Algo.SAC and len(alphas) > 1:
        raise UsageError("--algo sac ignores alpha; give one alpha (or none) and --seeds N")
    if cfg.disturbance_mode == Mode.EXTERNAL and len(alphas) > 1:
        raise UsageError(f"{cfg.task} trains with the second robot at alpha 1; give --seeds N, not several alphas")
    return [(a, s) for a in alphas for s in seeds]


def check_resume_options(args, saved: TrainConfig, options: dict) -> None:
    """--out, --preset and --save-buffer on --resume may only repeat the run's own: it continues in its own
    directory, with its own config and buffer option."""
    out = getattr(args, "run_dir", None)
    if cli.was_given(args, "run_dir") and os.path.abspath(out) != os.path.abspath(args.resume):
        raise UsageError(f"--resume {args.resume} continues in its own directory; drop --out {out} (or start a "
                         "new run there without --resume)")
    if cli.was_given(args, "save_buffer") and args.save_buffer != options.get("save_buffer", True):
        flag = "--save-buffer" if args.save_buffer else "--no-save-buffer"
        raise UsageError(f"--resume {args.resume}: the run was started with save_buffer="
                         f"{options.get('save_buffer', True)}; drop {flag}")
    if args.preset is not None:
        check_preset(args.preset)
        both, own = agent_flags(args)
        flagged = set(config_flags(args)) | ({"protagonist", "adversary"} if both else set()) | (
            {"adversary"} if own else set())
        preset = make_config(*preset_fields(args.preset, saved.task))
        differ = [f for f in checkpoint.incompatible_fields(saved, preset) if f not in flagged]
        if differ:
            raise UsageError(f"--resume {args.resume} was not made with preset {args.preset} (its {differ[0]} "
                             "differs); drop --preset: a resumed run keeps its own config")


def resumed_config(args):
    """The checkpoint's config; flags may only extend the run (--iterations) or repeat its values."""
    saved, options = checkpoint.read_config(args.resume)
    check_resume_options(args, saved, options)
    given = config_flags(args)
    if "population" in options and ("alpha" in given or "seed" in given or args.seeds is not None):
        raise UsageError(f"--resume {args.resume}: a population's alphas and seeds are fixed; "
                         "drop --alpha/--seed/--seeds")
    iterations = given.pop("iterations", None)
    both, own = agent_flags(args)
    try:  # the saved config with the flags over it: only what a flag changes can differ
        requested = dataclasses.replace(saved, **given, protagonist=dataclasses.replace(saved.protagonist, **both),
                                        adversary=dataclasses.replace(saved.adversary, **both, **own))
    except (ValueError, TypeError) as e:
        raise UsageError(str(e)) from None
    differ = checkpoint.config_differences(saved, requested)
    if differ:  # the first; an agent's field reads "protagonist critic_lr"
        field, was, asked = differ[0]
        raise UsageError(f"--resume {args.resume}: the checkpoint was made with {field.replace('.', ' ')}={was!r} "
                         f"but {asked!r} was asked; drop that flag or start a new run with --out")
    if iterations is not None:
        if math.gcd(iterations, saved.iterations_per_chunk) != saved.iterations_per_chunk:
            raise UsageError(f"--iterations must be a multiple of {saved.iterations_per_chunk} to resume this run")
        done = checkpoint.latest_saved_step(args.resume)
        if done is not None and iterations < done:
            raise UsageError(f"--resume {args.resume}: its checkpoint is at iteration {done}, past --iterations "
                             f"{iterations}; give at least {done} (a run is only extended)")
        saved = dataclasses.replace(saved, iterations=iterations)
    return saved, options


def run_setup(args, started: float) -> tuple[TrainConfig, RunOptions]:
    """The config and options of this invocation: a resumed run's, or a new run's (its directory not yet a
    run's)."""
    options = cli.given(args, RunOptions, skip=NOT_FLAGS)
    if options.get("stop_at_target") and options.get("target_episodes") == 0:
        raise UsageError("--stop-at-target needs the target check; give --target-episodes >= 1")
    if args.resume:
        cfg, stored = resumed_config(args)  # stored: the options the run was started with
        pop = stored.get("population")
        if not pop and (len(args.alpha or [0]) > 1 or (args.seeds or 1) > 1):
            raise UsageError(f"--resume {args.resume}: a single run cannot become a population; use --out")
        options.update(run_dir=args.resume, resume=True, save_buffer=stored.get("save_buffer", True),
                       members=list(zip(pop["alphas"], pop["seeds"])) if pop else None)
        return cfg, run_options(**options, clock_start=started)
    cfg = build_config(args)
    members = population_members(args, cfg)
    kind = "pop" if members else f"s{cfg.seed}"
    run_dir = options.pop("run_dir", None) or os.path.join("runs", f"{cfg.task}-{cfg.algo}-{preset_name(args)}-{kind}")
    opts = run_options(run_dir, **options, members=members, clock_start=started)  # every flag checked first
    if os.path.exists(os.path.join(run_dir, "config.json")):
        raise UsageError(f"{run_dir} already holds a run; use --resume {run_dir} or another --out")
    cli.check_writable_dir(run_dir, "--out")
    return cfg, opts


def already_trained(cfg: TrainConfig, opts: RunOptions) -> str | None:
    """Where a resumed run's checkpoint is already at its last iteration (its exports there, no evaluation
    asked), the line to print instead of training; else None (host.run then rebuilds missing exports from the
    checkpoint)."""
    done = checkpoint.latest_saved_step(opts.run_dir) if opts.resume else None
    if done is None or done < cfg.iterations or opts.eval_episodes or host.exports_missing(opts.run_dir, opts.members):
        return None
    checkpoint.check_saved_step(opts.run_dir, done)  # its exports came from it: a damaged one is not "trained"
    return (f"{opts.run_dir} is already trained to iteration {done} of {cfg.iterations}; nothing was changed "
            f"(extend it: --resume {opts.run_dir} --iterations N, N > {done}; evaluate it: python evaluate.py "
            f"{opts.run_dir})")


def run_options(run_dir: str, **options) -> RunOptions:
    """RunOptions(run_dir, **options), a value it refuses a UsageError."""
    try:
        return RunOptions(run_dir, **options)
    except ValueError as e:
        raise UsageError(str(e)) from None


def train(cfg, run_dir: str, log=print, **options):
    """advjax.run.host.train(cfg, RunOptions(run_dir, **options)), for tests and benchmarks: unlike the command
    line it checks the target only where target_episodes is given."""
    return host.train(cfg, RunOptions(run_dir, **{"target_episodes": 0, **options}), log=log)


def main(argv=None):
    started = time.perf_counter() - cli.process_age()  # time to target counts from the process's start
    where = None  # the run's directory, once known

    def interrupted() -> str:
        if where is None:
            return "interrupted before the run started; nothing was written"
        step = checkpoint.latest_saved_step(where)
        if step is None and not os.path.exists(os.path.join(where, "config.json")):
            return f"interrupted before the run started; nothing was written to {where} (run the same command again)"
        if step is None:
            return (f"interrupted before the first checkpoint; --resume {where} trains it again from the "
                    "beginning")
        return f"interrupted; {where} keeps its checkpoint of iteration {step} (continue with --resume {where})"

    def body():
        nonlocal where
        args = parse_args(argv)
        compile_cache.configure(enabled=not args.no_compile_cache)
        if args.distributed or args.coordinator or args.num_processes is not None or args.process_id is not None:
            jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU collectives; GPUs use NCCL
            jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
        cpu_pool.configure()  # on a CPU, a one-thread XLA pool: large batches otherwise hang (advjax.run.cpu_pool)
        cfg, opts = run_setup(args, started)
        interrupts.raise_pending()  # one lost in a callback since the libraries loaded
        where = opts.run_dir
        if (done := already_trained(cfg, opts)) is not None:
            print(done)
            return
        host.run(cfg, opts)

    return cli.exit_now(cli.exit_status(body, interrupted), host.stop_background_compiles)


if __name__ == "__main__":
    sys.exit(cli.exit_now(main(), checkpoint.reads_abandoned))  # in a process of its own only
