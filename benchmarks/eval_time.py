"""How long evaluate.py takes for Table I of one policy, with a cold and then a warm compilation cache.

    python benchmarks/eval_time.py results/cpu_preset_contacts/policy_protagonist.npz \
        --adversary-from results/cpu_preset_contacts/policy_adversary.npz --episodes 100 \
        --out results/eval_time_cpu/new.json

Runs `evaluate.py POLICY --adversary-from ADV --episodes N` (Table I: sources zero, random, adversary at
reports.TABLE_ALPHAS) in a process of its own per run, each with JAX_COMPILATION_CACHE_DIR set to one fresh
folder: the first run compiles into the empty cache (cold), the next ones load from it (warm). `--evaluate`
times another copy of evaluate.py, e.g. today's code unpacked by `git archive HEAD | tar -x -C /tmp/old`
(it then imports the advjax and envs beside it). Prints the device first, then a line per run; writes a JSON
with the device, per run: cache (cold/warm), wall seconds, the compile seconds evaluate.py printed (a
"compiled the evaluation program ... in X s" line; none for a copy that prints none), the seconds to its first
progress line, the episodes, the table it wrote (success per source and alpha) and the load average of the
machine before and after (the CPU may be shared).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COMPILED = re.compile(r"compiled the evaluation program .* in ([0-9.]+) s")
PROGRESS = re.compile(r"^\[\d+/\d+\] ")


def device() -> dict:
    """The machine evaluate.py will compute on (JAX's first device, the CPUs this process may use, the CPU model)."""
    import jax

    jax.config.update("jax_platforms", os.environ.get("JAX_PLATFORMS") or "cpu,cuda")
    model = ""
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    except OSError:
        pass
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"jax_device": jax.devices()[0].device_kind, "cpus": cpus, "cpu_model": model}


def time_one(evaluate: str, argv: list, cache: str, time_limit: float) -> dict:
    """One evaluate.py process: wall seconds, the compile seconds and first progress line it printed, its table."""
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": cache}
    load_before = os.getloadavg()
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-u", evaluate, *argv], cwd=os.path.dirname(evaluate), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    compile_s, first_progress, lines = [], None, []
    timed_out = False
    try:
        for line in proc.stdout:  # read as it comes: the time of the first progress line
            lines.append(line.rstrip("\n"))
            if (m := COMPILED.search(line)) is not None:
                compile_s.append(float(m.group(1)))
            if first_progress is None and PROGRESS.match(line):
                first_progress = time.perf_counter() - start
            if time.perf_counter() - start > time_limit:
                raise subprocess.TimeoutExpired(evaluate, time_limit)
        proc.wait(timeout=max(1.0, time_limit - (time.perf_counter() - start)))
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        timed_out = True
    wall = time.perf_counter() - start
    return {"wall_s": round(wall, 2), "compile_s": round(sum(compile_s), 2) if compile_s else None,
            "first_progress_s": round(first_progress, 2) if first_progress is not None else None,
            "returncode": proc.returncode, "timed_out": timed_out, "load_before": [round(x, 2) for x in load_before],
            "load_after": [round(x, 2) for x in os.getloadavg()], "output_tail": lines[-8:]}


def table_summary(path: str) -> dict | None:
    try:
        with open(path) as f:
            res = json.load(f)[0]
    except (OSError, ValueError, IndexError):
        return None
    return {"alphas": res["alphas"], **{s: {m: res[s][m] for m in ("success_once", "success_final", "return")}
                                        for s in ("zero", "random", "adversary") if s in res}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policy", help="a run directory or an exported policy_protagonist.npz")
    p.add_argument("--adversary-from", default=None, help="the adversary's run or policy_adversary.npz")
    p.add_argument("--episodes", type=int, default=100, help="episodes per cell (default 100)")
    p.add_argument("--time-limit", type=float, default=900.0, help="seconds per evaluate.py run before it is killed")
    p.add_argument("--runs", default="cold,warm", help="comma-separated: cold and warm runs in this order "
                   "(default cold,warm; the first run of the fresh cache folder is the cold one)")
    p.add_argument("--evaluate", default=os.path.join(HERE, "evaluate.py"), help="the evaluate.py to time")
    p.add_argument("--label", default="new", help="name of this code in the JSON (e.g. new, main)")
    p.add_argument("--out", default=None, help="write the JSON here (and each run's table beside it)")
    args = p.parse_args(argv)

    dev = device()
    print(f"device: {dev['jax_device']} ({dev['cpus']} CPUs, {dev['cpu_model']})", flush=True)
    evaluate = os.path.abspath(args.evaluate)
    kinds = [k.strip() for k in args.runs.split(",") if k.strip()]
    cache = tempfile.mkdtemp(prefix="eval-time-cache-")
    out_dir = os.path.dirname(os.path.abspath(args.out)) if args.out else tempfile.mkdtemp(prefix="eval-time-")
    results = []
    try:
        for i, kind in enumerate(kinds):
            if kind == "cold" and i > 0:  # a cold run after others: empty the cache first
                shutil.rmtree(cache)
                os.makedirs(cache)
            table = os.path.join(out_dir, f"{args.label}_{kind}{i}_table1.json")
            argv = [os.path.abspath(args.policy), "--episodes", str(args.episodes), "--out", table]
            if args.adversary_from:
                argv += ["--adversary-from", os.path.abspath(args.adversary_from)]
            r = time_one(evaluate, argv, cache, args.time_limit)
            r.update(cache=kind, episodes=args.episodes, table=table_summary(table),
                     table_file=os.path.relpath(table, HERE))
            results.append(r)
            print(f"{args.label} {kind}: {r['wall_s']:.1f} s wall, compile {r['compile_s']} s, first progress line "
                  f"at {r['first_progress_s']} s, exit {r['returncode']}{' (timed out)' if r['timed_out'] else ''}",
                  flush=True)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    entry = {"device": dev, "label": args.label, "evaluate": args.evaluate, "policy": args.policy,
             "adversary_from": args.adversary_from, "episodes": args.episodes, "runs": results}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(entry, f, indent=1)
        print(f"wrote {args.out}")
    return 0 if all(r["returncode"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
