"""Time to target of training recipes: each variant is one `train.py --stop-at-target` process, several at once.

    python benchmarks/time_to_target.py --variants base lr1e-3 ln --parallel 3 --time-limit 150 --out DIR
    python benchmarks/time_to_target.py --variants base gpu --seeds 5 --parallel 1 --out DIR  # populations

Every variant is a list of train.py flags over COMMON (D'Claw, Adv-SAC at alpha 0.6, no replay buffer in
checkpoints, the target check after every chunk); VARIANTS names them. A run's clock starts with its process
(train.py's time to target counts from its start, compilation included; the persistent compilation cache is
off unless --compile-cache, so every run compiles cold). With --parallel above 1 the processes share the device
and the host's cores: their wall-clock times are then not a single run's (on an H200 with 16 host cores, five
D'Claw runs at once each took 127 s to compile the training chunk, one alone 48 s), while env steps and updates
to target are unaffected. train.py's --time-limit bounds each process's wall-clock from its start.

As each run ends, DIR/<variant>/ gets its summary.json, metrics.jsonl, config.json, policy exports (a population's
under members/, so evaluate.py loads DIR/<variant> as the run) and DIR/<variant>.log, and DIR/summary.json
and DIR/summary.md are rewritten with every finished row: time to target (None: not reached before the run's
--time-limit or its iterations ran out), env steps and protagonist updates at that point, the best check rates,
the training env steps/s of the last chunk, and how the run ended.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from advjax.io import checkpoint
from advjax.config import TrainConfig  # noqa: E402
COMMON = ["--task", "DClawTurnFixed", "--algo", "adv-sac", "--alpha", "0.6", "--stop-at-target", "--no-save-buffer",
          "--quiet"]
LR = ["--actor-lr", "1e-3", "--critic-lr", "1e-3", "--temperature-lr", "1e-3"]
VARIANTS = {
    "tiny": ["--preset", "tiny"],  # the tests' size, to try this script on a CPU
    "gpu": ["--preset", "gpu", "--iterations-per-chunk", "1"],  # today's gpu preset, checked every iteration
    "base": ["--preset", "rapid"],
    "lr1e-3": ["--preset", "rapid", *LR],
    "ln": ["--preset", "rapid", "--layer-norm"],
    "c51": ["--preset", "rapid", "--critic-atoms", "101", "--v-min", "-2500", "--v-max", "2500"],
    "fused-bf16": ["--preset", "rapid", "--fused-update", "--compute-dtype", "bfloat16"],
    "interleaved": ["--preset", "rapid", "--update-every", "8"],
    "envs1024": ["--preset", "rapid", "--num-envs", "1024", "--updates-per-rollout", "2048"],
    "envs8192": ["--preset", "rapid", "--num-envs", "8192", "--updates-per-rollout", "16384"],
    "batch16k": ["--preset", "rapid", "--batch-size", "16384"],
    "wide": ["--preset", "rapid", "--critic-hidden", "1024,1024"],
    "simultaneous": ["--preset", "rapid", "--schedule", "simultaneous"],
    "upr2x": ["--preset", "rapid", "--updates-per-rollout", "8192"],
    "upr1k": ["--preset", "rapid", "--updates-per-rollout", "1024"],  # a quarter of the updates per rollout
    # FastSAC's proportions: 2048 envs, 256 updates of batch 16,384 per 40-step rollout (~50 replays per step)
    "upr256-b16k": ["--preset", "rapid", "--updates-per-rollout", "256", "--batch-size", "16384"],
    "envs4096-upr1k": ["--preset", "rapid", "--num-envs", "4096", "--updates-per-rollout", "1024"],
    # The cpu preset's recipe (16 envs, one update of batch 128 per env step, 64 x 64 nets with LayerNorm critics,
    # learning rates 1e-3) for 40 iterations: on 2 CPU cores it reached the bar at iteration 40, 76,800
    # protagonist updates (benchmarks/RESULTS.md, trial B). Checked every 2 iterations.
    "cpu-recipe": ["--preset", "cpu", "--iterations", "40", "--iterations-per-chunk", "2"],
    # The same nets and rates in fewer, wider rollouts: 64 envs (2,560 env steps and 2,560 updates per rollout)
    # of batch 128 (on 2 CPU cores it reached the bar at iteration 9, 94,720 env steps) or of batch 512 (not
    # reached by iteration 10: benchmarks/RESULTS.md), or 256 envs, one update of batch 128 per env step, or a
    # quarter update per env step of batch 1,024.
    "small64-b128": ["--preset", "cpu", "--num-envs", "64", "--updates-per-rollout", "2560",
                     "--iterations", "20", "--iterations-per-chunk", "1"],
    "small64": ["--preset", "cpu", "--num-envs", "64", "--updates-per-rollout", "2560", "--batch-size", "512",
                "--iterations", "20", "--iterations-per-chunk", "1"],
    "small256-b128": ["--preset", "cpu", "--num-envs", "256", "--updates-per-rollout", "10240",
                      "--buffer-capacity", "1000000", "--iterations", "20", "--iterations-per-chunk", "1"],
    "small256": ["--preset", "cpu", "--num-envs", "256", "--updates-per-rollout", "2560", "--batch-size", "1024",
                 "--buffer-capacity", "1000000", "--iterations", "20", "--iterations-per-chunk", "1"],
    # DoubleArmPick's gpu preset (its bar: 50 % against the co-trained second robot, TASK_DEFAULTS), checked
    # every 4 iterations (204,800 env steps); COMMON's --alpha does not act in its external mode.
    "pick": ["--task", "DoubleArmPick", "--preset", "gpu", "--iterations-per-chunk", "4"],
    "pick-tiny": ["--task", "DoubleArmPick", "--preset", "tiny", "--iterations-per-chunk", "1"],  # CPU try-out
}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variants", nargs="+", default=["base"], help=f"names among {', '.join(VARIANTS)}")
    p.add_argument("--best-of", metavar="DIR",
                   help="run, instead of --variants, the best recipe variant of an earlier summary (DIR/summary.json)")
    p.add_argument("--extra", default="", help="more train.py flags for every variant (one string)")
    p.add_argument("--seeds", type=int, default=1, help="train this many seeds of each variant as one population")
    p.add_argument("--parallel", type=int, default=1, help="runs at once on the device")
    p.add_argument("--time-limit", type=float, default=150.0, help="train.py --time-limit of every run (seconds)")
    p.add_argument("--kill-after", type=float, default=120.0,
                   help="seconds past --time-limit after which a run's process is killed (its summary and exports)")
    p.add_argument("--compile-cache", action="store_true", help="keep train.py's persistent compilation cache on")
    p.add_argument("--out", required=True, help="directory for the runs' files and the summary")
    p.add_argument("--runs-dir", default=os.path.join(tempfile.gettempdir(), "time_to_target_runs"),
                   help="where the runs themselves (checkpoints, exports) are written")
    return p.parse_args(argv)


def command(name: str, args, run_dir: str) -> list[str]:
    cmd = [sys.executable, os.path.join(ROOT, "train.py"), *COMMON, *VARIANTS[name], *args.extra.split(),
           "--time-limit", str(args.time_limit), "--out", run_dir]
    if args.seeds > 1:
        cmd += ["--seeds", str(args.seeds)]
    if not args.compile_cache:
        cmd.append("--no-compile-cache")
    return cmd


def summarize(name: str, run_dir: str, returncode: int, wall: float, cmd: list[str]) -> dict:
    """One row of the summary from a finished run's files."""
    row = {"variant": name, "returncode": returncode, "process_s": round(wall, 1),
           "command": " ".join(["python", "train.py", *cmd[2:]])}
    try:
        with open(os.path.join(run_dir, "summary.json")) as f:
            summary = json.load(f)
        cfg, _ = checkpoint.read_config(run_dir)
        rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
    except (OSError, ValueError) as e:
        return {**row, "error": f"no summary ({type(e).__name__}: {e}); see the log"}
    checks = [r for r in rows if "time_to_target_s" in r]
    reached = [r for r in checks if r["time_to_target_s"] is not None]
    per_iteration_updates = cfg.pro_rollouts * cfg.updates_per_rollout
    first = min(reached, key=lambda r: r["time_to_target_s"]) if reached else None
    best = {k.split("/", 1)[1]: max(r[k] for r in checks) for k in checks[0] if k.startswith("check/")} if checks else {}
    row.update(
        time_to_target_s=summary.get("time_to_target_s"),
        members=[m.get("time_to_target_s") for m in summary.get("members", [])],
        env_steps_at_target=first["env_steps"] if first else None,
        pro_updates_at_target=first["iteration"] * per_iteration_updates if first else None,
        iterations=summary.get("iteration"), env_steps=summary.get("env_steps"),
        train_s=round(summary.get("seconds", 0.0), 1), best_check=best,
        last_steps_per_s=rows[-1].get("steps_per_s") if rows else None,
        ended=("target" if summary.get("time_to_target_s") is not None else
               "iterations" if summary.get("iteration") == cfg.iterations else "time limit"),
    )
    return row


def best_variant(rows: list[dict], baseline: str = "gpu") -> str:
    """The variant of `rows` (summarize's) that reached the bar in the fewest env steps; where none did, the one
    whose weaker check came closest to its part of the bar (TrainConfig's target_noise_success and
    target_adversary_success, which every variant keeps). The baseline is skipped; rows without a result are
    skipped."""
    candidates = [r for r in rows if "error" not in r and r["variant"] != baseline]
    if not candidates:
        raise ValueError("no finished recipe variant in the summary")
    bar = TrainConfig()

    def score(r):
        if r["env_steps_at_target"] is not None:
            return (0, r["env_steps_at_target"])
        best = r["best_check"]
        return (1, -min(best.get("noise", 0.0) / bar.target_noise_success,
                        best.get("adversary", 0.0) / bar.target_adversary_success))
    return min(candidates, key=score)["variant"]


def keep_run_files(run_dir: str, keep: str) -> None:
    """A finished run's summary, metrics, config and policy exports (a population's members too), without
    checkpoints: `keep` then loads in evaluate.py as the run itself."""
    for f in os.listdir(run_dir) if os.path.isdir(run_dir) else []:
        if f in ("summary.json", "metrics.jsonl", "config.json") or (f.startswith("policy_") and f.endswith(".npz")):
            shutil.copy(os.path.join(run_dir, f), keep)
    members = os.path.join(run_dir, "members")
    if os.path.isdir(members):
        shutil.copytree(members, os.path.join(keep, "members"), dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns("checkpoints"))


def write_summary(out: str, rows: list[dict]) -> None:
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(rows, f, indent=1)
    lines = ["| variant | time to target (s) | env steps at target | pro updates at target | best noise / adversary "
             "check | iterations | env steps/s (last chunk) | ended |", "|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['variant']} | {r['error']} | | | | | | exit {r['returncode']} |")
            continue
        t = r["time_to_target_s"]
        best = r["best_check"]
        lines.append(
            f"| {r['variant']} | {'not reached' if t is None else f'{t:.1f}'} | {r['env_steps_at_target'] or ''} "
            f"| {r['pro_updates_at_target'] or ''} | {100 * best.get('noise', 0):.0f} % / "
            f"{100 * best.get('adversary', 0):.0f} % | {r['iterations']} | {r['last_steps_per_s'] or 0:,.0f} "
            f"| {r['ended']} |")
    with open(os.path.join(out, "summary.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.best_of:
        try:
            with open(os.path.join(args.best_of, "summary.json")) as f:
                args.variants = [best_variant(json.load(f))]
        except (OSError, ValueError) as e:
            print(f"error: cannot pick from {args.best_of}: {e}", file=sys.stderr)
            return 2
        print(f"best of {args.best_of}: {args.variants[0]}", flush=True)
    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown:
        print(f"error: unknown variant(s) {', '.join(unknown)}; choose among {', '.join(VARIANTS)}", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    pending, running, rows = list(args.variants), {}, []
    while pending or running:
        while pending and len(running) < args.parallel:
            name = pending.pop(0)
            run_dir = os.path.join(args.runs_dir, name)
            shutil.rmtree(run_dir, ignore_errors=True)
            cmd = command(name, args, run_dir)
            log = open(os.path.join(args.out, f"{name}.log"), "w")
            print(f"start {name}: {' '.join(cmd[2:])}", flush=True)
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
            running[name] = (proc, time.perf_counter(), log, run_dir, cmd)
        time.sleep(1.0)
        for name, (proc, started, log, run_dir, cmd) in list(running.items()):
            wall = time.perf_counter() - started
            if proc.poll() is None and wall > args.time_limit + args.kill_after:
                proc.kill()
                proc.wait()
            if proc.poll() is None:
                continue
            log.close()
            del running[name]
            try:
                row = summarize(name, run_dir, proc.returncode, wall, cmd)
            except Exception as e:  # a malformed file must not cost the other runs' rows
                row = {"variant": name, "returncode": proc.returncode, "error": f"{type(e).__name__}: {e}"}
            rows.append(row)
            keep = os.path.join(args.out, name)
            os.makedirs(keep, exist_ok=True)
            keep_run_files(run_dir, keep)
            write_summary(args.out, rows)
            print(f"done {name}: {json.dumps({k: v for k, v in row.items() if k != 'command'})}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
