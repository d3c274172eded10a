"""python -m advjax.deploy: run an exported DClawTurnFixed policy on the real D'Claw or the simulated bus."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

from advjax.run import cli
from advjax.run.cli import UsageError

EXIT_ERROR, EXIT_USAGE, EXIT_SAFETY, EXIT_INTERRUPT = 1, 2, 3, 130
DISTURBANCES = ("zero", "random", "adversary")  # advjax.types.SOURCES, in the order --help lists them


def build_parser() -> argparse.ArgumentParser:
    p = cli.Parser(prog="python -m advjax.deploy", description=(
        "Run an exported DClawTurnFixed policy at 10 Hz on ROBEL's D'Claw (Dynamixel Protocol 2.0) or on a "
        "simulated bus backed by MuJoCo, with the paper's disturbances, safety stops, the scripted reset "
        "and per-step logs."))
    p.add_argument("--policy", required=True, metavar="PATH", help="exported protagonist (policy_protagonist.npz)")
    p.add_argument("--adversary", default=None, metavar="PATH", help="exported adversary, for --disturb adversary")
    p.add_argument("--disturb", default="zero", metavar="{zero,random,adversary}",
                   help="adversary action source: zero (no disturbance), random U(-1,1)^9 or the learned adversary "
                        "(default zero)")
    p.add_argument("--alpha", type=float, default=None, metavar="A",
                   help="disturbance amplitude: executed = clip(a_pro + A * a_adv, -1, 1) (default: the "
                        "policy's training alpha when a disturbance is on, else 0)")
    p.add_argument("--adversary-deterministic", action="store_true",
                   help="use the adversary's mean action instead of sampling its policy")
    p.add_argument("--episodes", type=int, default=1, metavar="N", help="episodes to run (default 1)")
    p.add_argument("--log-dir", default=None, metavar="DIR",
                   help="where steps.jsonl, episodes.jsonl, summary.json and the plot go "
                        "(default deploy_logs/<time>)")
    p.add_argument("--seed", type=int, default=0, help="seed of the disturbance and of the simulated bus")
    hw = p.add_argument_group("hardware")
    hw.add_argument("--port", default="/dev/ttyUSB0", help="serial port of the U2D2 (default /dev/ttyUSB0)")
    hw.add_argument("--baud", type=int, default=1_000_000, help="baud rate (default 1000000)")
    safety = p.add_argument_group("safety and reset")
    safety.add_argument("--max-speed", type=float, default=5.0, metavar="RAD_S",
                        help="stop when a joint is faster (default 5)")
    safety.add_argument("--max-current", type=float, default=1.5, metavar="A",
                        help="stop when a servo draws more (default 1.5)")
    safety.add_argument("--reset-attempts", type=int, default=3, metavar="N",
                        help="reset attempts before the operator is asked (default 3)")
    sim = p.add_argument_group("simulated bus")
    sim.add_argument("--sim", action="store_true", help="use the simulated bus instead of a serial port")
    sim.add_argument("--sim-latency", type=float, default=0.0, metavar="S",
                     help="seconds before a written goal position takes effect")
    sim.add_argument("--sim-stale", type=float, default=0.0, metavar="S", help="present values are S seconds old")
    sim.add_argument("--sim-noise", type=float, default=0.0, metavar="RAD",
                     help="std of Gaussian noise on every position reading")
    sim.add_argument("--sim-valve-start", type=float, default=None, metavar="RAD",
                     help="valve angle when the simulated bus starts (default: random from --seed)")
    sim.add_argument("--mjx", default="auto", metavar="{auto,on,off}",
                     help="also run the policy in the MJX env and report both successes (auto: with --sim)")
    sim.add_argument("--mjx-physics", default=None, metavar="PROFILE",
                     help="physics profile of the MJX comparison (default: the policy's training profile)")
    return p


def _load(path: str, what: str):
    from advjax.io.policy import load_policy

    if not os.path.isfile(path):
        raise UsageError(f"{what} file {path} not found")
    try:
        pol = load_policy(path)
    except ValueError as e:
        raise UsageError(str(e)) from None
    task_name = pol.meta.get("task")
    if task_name != "DClawTurnFixed":
        raise UsageError(f"{what} {path} is for task {task_name!r}; the D'Claw runs DClawTurnFixed policies")
    if pol.meta.get("disturbance_mode", "internal") != "internal":
        raise UsageError(f"{what} {path} was trained with the {pol.meta['disturbance_mode']!r} disturbance mode; "
                         "the D'Claw deploy supports the internal (joint-space) mode only")
    if pol.head[0].shape[-1] != 9 or pol.obs_mean.shape[-1] != 21:
        raise UsageError(f"{what} {path} maps {pol.obs_mean.shape[-1]} observations to {pol.head[0].shape[-1]} "
                         "actions; DClawTurnFixed needs 21 -> 9")
    return pol


def _validate(args) -> None:
    if args.disturb not in DISTURBANCES:
        raise UsageError(f"unknown --disturb {args.disturb!r}; choose one of {', '.join(DISTURBANCES)}")
    if args.alpha is not None:
        cli.check_amplitudes([args.alpha], "--alpha")
    if args.disturb == "adversary" and not args.adversary:
        raise UsageError("--disturb adversary needs --adversary PATH")
    if args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    if args.reset_attempts < 1:
        raise UsageError(f"--reset-attempts must be >= 1, got {args.reset_attempts}")
    if args.mjx not in ("auto", "on", "off"):
        raise UsageError(f"unknown --mjx {args.mjx!r}; choose one of auto, on, off")
    for name in ("sim_latency", "sim_stale", "sim_noise", "max_speed", "max_current"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v >= 0):
            raise UsageError(f"--{name.replace('_', '-')} must be a finite number >= 0, got {v}")
    if args.log_dir:
        cli.check_writable_dir(args.log_dir, "--log-dir")
    if not args.sim and (args.sim_latency or args.sim_stale or args.sim_noise or args.sim_valve_start is not None):
        raise UsageError("--sim-latency, --sim-stale, --sim-noise and --sim-valve-start need --sim")


def _terminal_operator(message: str) -> bool:
    try:
        answer = input(f"{message}.\nFix it, then press Enter to retry (or type q and Enter to abort): ")
    except EOFError:
        return False
    return answer.strip().lower() not in ("q", "quit", "abort")


def main(argv=None, operator=None) -> int:
    args = build_parser().parse_args(argv)
    prog = "python -m advjax.deploy"
    try:
        _validate(args)
        policy = _load(args.policy, "policy")
        if policy.meta.get("role", "protagonist") != "protagonist":
            raise UsageError(f"--policy {args.policy} is a {policy.meta.get('role')!r} export; pass the protagonist")
        adversary = _load(args.adversary, "adversary") if args.disturb == "adversary" else None
        if adversary is not None and adversary.meta.get("role", "adversary") != "adversary":
            raise UsageError(f"--adversary {args.adversary} is a {adversary.meta.get('role')!r} export; "
                             "pass the adversary")
        if args.adversary and args.disturb != "adversary":
            print(f"{prog}: note: --adversary is ignored with --disturb {args.disturb}", file=sys.stderr)
        if args.mjx_physics is not None:
            from envs.dclaw import PROFILES

            if args.mjx_physics not in PROFILES:
                raise UsageError(f"unknown --mjx-physics {args.mjx_physics!r}; choose one of {', '.join(PROFILES)}")
    except UsageError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    return _run(args, policy, adversary, operator or _terminal_operator)


def _run(args, policy, adversary, operator) -> int:
    import numpy as np

    from advjax.deploy import task
    from advjax.deploy.bus import BusError, DClawBus
    from advjax.deploy.reset import ResetConfig, ResetFailed
    from advjax.deploy.runner import Deployment, JsonlLog, summarize
    from advjax.deploy.safety import SafetyLimits

    prog = "python -m advjax.deploy"
    say = lambda msg: print(msg, flush=True)  # noqa: E731
    alpha = args.alpha
    if alpha is None:
        alpha = float(policy.meta.get("alpha", 0.0)) if args.disturb != "zero" else 0.0
    log_dir = args.log_dir or os.path.join("deploy_logs", time.strftime("%Y%m%d-%H%M%S"))
    rng = np.random.default_rng(args.seed)
    disturbance = task.Disturbance(args.disturb, alpha, adversary, rng, args.adversary_deterministic)
    clock, port = _port(args)
    bus = DClawBus(port, baud=args.baud, clock=clock)
    log = JsonlLog(log_dir)
    deployment = Deployment(bus, clock, policy, disturbance,
                            SafetyLimits(max_speed=args.max_speed, max_current=args.max_current),
                            ResetConfig(attempts=args.reset_attempts), operator, log, say=say)
    say(f"{'simulated bus' if args.sim else args.port}: disturbance {args.disturb}, alpha {alpha:g}, "
        f"{args.episodes} episode(s), logs in {log_dir}")
    code, results = 0, []
    try:
        bus.open()
        bus.configure()
        results = deployment.run(args.episodes)
        if any(r.stopped for r in results):
            code = EXIT_SAFETY
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; torque off", file=sys.stderr)
        code = EXIT_INTERRUPT
    except (BusError, ResetFailed) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        code = EXIT_ERROR
    finally:
        if code:
            bus.disable_torque()
        bus.close()
        log.close()
    summary = {"source": "simulated bus" if args.sim else f"hardware {args.port}", "disturb": args.disturb,
               "alpha": alpha, "bus": summarize(results),
               "sim": {"latency": args.sim_latency, "stale": args.sim_stale, "noise": args.sim_noise}
               if args.sim else None}
    _report(args, policy, adversary, alpha, results, summary, log_dir, say)
    return code


def _port(args):
    """(clock, port handler): the simulated bus on a virtual clock with --sim, else the serial port."""
    if args.sim:
        from advjax.deploy.clock import VirtualClock
        from advjax.deploy.sim_bus import SimDClaw, SimOptions, SimPortHandler

        clock = VirtualClock()
        sim = SimDClaw(clock, SimOptions(write_latency=args.sim_latency, read_latency=args.sim_stale,
                                         position_noise=args.sim_noise, valve_start=args.sim_valve_start,
                                         seed=args.seed))
        return clock, SimPortHandler(sim, "sim")
    from dynamixel_sdk import PortHandler

    from advjax.deploy.clock import RealClock

    return RealClock(), PortHandler(args.port)


def _report(args, policy, adversary, alpha: float, results: list, summary: dict, log_dir: str, say) -> None:
    """Adds the MJX comparison to `summary` (when asked for), prints the successes, writes the valve traces
    (CSV and plot) and summary.json."""
    import numpy as np

    from advjax.deploy import plot, task

    traces = {f"bus {r.episode}": r.valve for r in results}
    if results and (args.mjx == "on" or (args.mjx == "auto" and args.sim)):
        from advjax.evaluation.sim2sim import mjx_success

        physics = args.mjx_physics or policy.meta.get("physics", "fast")
        rng_mjx = np.random.default_rng(args.seed)
        dist_mjx = task.Disturbance(args.disturb, alpha, adversary, rng_mjx, args.adversary_deterministic)
        mjx = mjx_success(policy, dist_mjx, len(results), physics)
        for i, v in enumerate(mjx.pop("valve")):
            traces[f"mjx {i}"] = v
        summary["mjx"] = mjx
    if results:
        bus_s = summary["bus"]
        line = f"success_once: bus {bus_s['success_once']:.0%} over {bus_s['episodes']} episode(s)"
        if "mjx" in summary:
            line += f", MJX ({summary['mjx']['physics']}) {summary['mjx']['success_once']:.0%}"
        say(line)
        plot.write_valve_csv(traces, os.path.join(log_dir, "valve_angle.csv"))
        png = plot.plot_valve(traces, os.path.join(log_dir, "valve_angle.png"),
                              f"{args.disturb}, alpha={alpha:g}")
        say(f"plot: {png}" if png else "plot skipped: matplotlib is not installed (data in valve_angle.csv)")
    with open(os.path.join(log_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)


if __name__ == "__main__":
    sys.exit(main())
