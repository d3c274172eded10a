"""Population training: a member of a vmapped population equals the same config trained alone."""

import jax
import numpy as np
import pytest

import envs
from advjax.training.population import make_population, member, member_keys
from advjax.config import SACConfig
from advjax.config import TrainConfig
from advjax.training.trainer import make_trainer

SAC = SACConfig(hidden=(16, 16), critic_hidden=(16, 16), batch_size=64)


@pytest.mark.slow
def test_population_member_equals_single_run_with_same_key_and_alpha():
    env = envs.make("PointReach")
    cfg = TrainConfig(task="PointReach", alpha=0.5, num_envs=8, iterations=2, iterations_per_chunk=2,
                      updates_per_rollout=8, buffer_capacity=2048, protagonist=SAC, adversary=SAC)
    trainer = make_trainer(env, cfg)
    pop = make_population(trainer)
    alphas, seeds = [0.2, 0.8, 0.2], [0, 0, 1]
    ts = jax.jit(pop.init)(member_keys(seeds), np.asarray(alphas, np.float32))
    ts = jax.jit(pop.warmup)(ts)
    ts, metrics = jax.jit(pop.train_chunk)(ts)
    assert metrics["pro/return"].shape == (3, cfg.iterations_per_chunk)
    for i, (alpha, seed) in enumerate(zip(alphas, seeds)):
        single = jax.jit(trainer.init)(jax.random.key(seed)).replace(alpha=np.float32(alpha))
        single, m = jax.jit(trainer.train_chunk)(jax.jit(trainer.warmup)(single))
        got = member(ts, i)
        for a, b in zip(jax.tree.leaves((got.pro, got.adv)), jax.tree.leaves((single.pro, single.adv))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(np.asarray(metrics["adv/return"][i]), np.asarray(m["adv/return"]), rtol=1e-5)
    # Members really differ: other alpha, other seed.
    assert not np.allclose(np.asarray(metrics["adv/return"][0]), np.asarray(metrics["adv/return"][1]))
    assert not np.allclose(np.asarray(metrics["adv/return"][0]), np.asarray(metrics["adv/return"][2]))


def _npz(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files if k != "header"}


@pytest.mark.slow
def test_population_cli_exports_members_equal_to_lone_runs_and_resumes_exactly(tmp_path):
    import json

    import train

    common = ["--task", "PointReach", "--preset", "tiny", "--iterations", "4", "--quiet", "--seed", "1"]
    pop_dir, part_dir, lone_dir = tmp_path / "pop", tmp_path / "part", tmp_path / "lone"
    assert train.main(common + ["--alpha", "0.2,0.6", "--seeds", "2", "--out", str(pop_dir)]) == 0
    cfg = json.loads((pop_dir / "config.json").read_text())
    assert cfg["options"]["population"] == {"alphas": [0.2, 0.2, 0.6, 0.6], "seeds": [1, 2, 1, 2]}
    summary = json.loads((pop_dir / "summary.json").read_text())  # time to target per member, and for all
    assert [(m["alpha"], m["seed"]) for m in summary["members"]] == [(0.2, 1), (0.2, 2), (0.6, 1), (0.6, 2)]
    times = [m["time_to_target_s"] for m in summary["members"]]
    assert summary["time_to_target_s"] == (None if None in times else max(times))
    members = sorted(p.name for p in (pop_dir / "members").iterdir())
    assert members == ["a0.2-s1", "a0.2-s2", "a0.6-s1", "a0.6-s2"]
    rows = [json.loads(line) for line in (pop_dir / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 4 * 4 and {(r["alpha"], r["seed"]) for r in rows} == {(0.2, 1), (0.2, 2), (0.6, 1), (0.6, 2)}

    # A member's exported policies are the lone run's with the same alpha and seed, up to float rounding, which
    # grows over the 256 updates and depends on the CPU (an AMD EPYC differed by up to 3.5e-5; earlier runs on an Intel
    # Xeon passed rtol 1e-4, atol 1e-5); a member of another seed is far outside the same tolerance.
    tol = dict(rtol=1e-3, atol=2e-4)
    assert train.main(common + ["--alpha", "0.6", "--out", str(lone_dir)]) == 0
    for role in ("protagonist", "adversary"):
        got, want = _npz(pop_dir / "members" / "a0.6-s1" / f"policy_{role}.npz"), _npz(lone_dir / f"policy_{role}.npz")
        assert got.keys() == want.keys()
        for k in got:
            np.testing.assert_allclose(got[k], want[k], **tol)
    other = _npz(pop_dir / "members" / "a0.6-s2" / "policy_protagonist.npz")
    assert not np.allclose(other["head_kernel"], _npz(lone_dir / "policy_protagonist.npz")["head_kernel"], **tol)

    # Interrupted after one chunk and resumed: the same metrics as the uninterrupted population.
    assert train.main(common + ["--alpha", "0.2,0.6", "--seeds", "2", "--out", str(part_dir), "--max-chunks", "1"]) == 0
    assert train.main(["--resume", str(part_dir), "--quiet"]) == 0
    resumed = [json.loads(line) for line in (part_dir / "metrics.jsonl").read_text().splitlines()]
    assert len(resumed) == len(rows)
    for a, b in zip(rows, resumed):
        assert (a["member"], a["iteration"]) == (b["member"], b["iteration"])
        np.testing.assert_allclose(a["pro/return"], b["pro/return"], rtol=1e-5)
        np.testing.assert_allclose(a["adv/critic_loss"], b["adv/critic_loss"], rtol=1e-4)
    # The population is fixed at resume.
    assert train.main(["--resume", str(part_dir), "--alpha", "0.3"]) == 2


@pytest.mark.slow
def test_evaluate_population_run_members_seed_spread_and_exploitability(tmp_path, capsys):
    import json

    import evaluate
    import train

    run = tmp_path / "pop"
    assert train.main(["--task", "PointReach", "--preset", "tiny", "--alpha", "0.5", "--seeds", "2", "--iterations",
                       "2", "--quiet", "--out", str(run)]) == 0
    out = tmp_path / "eval" / "t.json"
    assert evaluate.main([str(run), "--episodes", "16", "--alphas", "0,0.5", "--out", str(out), "--sweep",
                          "--sweep-max", "1", "--sweep-step", "0.5", "--exploit",
                          "--exploit-iterations", "2", "--exploit-envs", "8", "--exploit-updates", "8",
                          "--exploit-batch", "64", "--exploit-seeds", "2", "--exploit-hidden", "16,16"]) == 0
    results = json.loads(out.read_text())
    assert [r["seed"] for r in results] == [0, 1]
    assert [r["run"].split("/")[-2] for r in results] == ["a0.5-s0", "a0.5-s1"]
    # Each member is attacked by its own co-trained adversary: the two members' results differ.
    assert results[0]["adversary"]["return"] != results[1]["adversary"]["return"]
    (group,) = json.loads((tmp_path / "eval" / "t_seeds.json").read_text())
    assert group["seeds"] == [0, 1] and group["train_alpha"] == 0.5
    assert group["episodes"] == 16 and group["device"] == results[0]["device"] == "cpu"  # what every cell is over
    for source in ("zero", "random", "adversary"):
        per_member = np.asarray([r[source]["return"] for r in results])
        np.testing.assert_allclose(group[source]["return"]["mean"], per_member.mean(0), rtol=1e-6)
        np.testing.assert_allclose(group[source]["return"]["std"], per_member.std(0, ddof=1), rtol=1e-6, atol=1e-9)
        final = np.asarray([r[source]["success_final"] for r in results])
        np.testing.assert_allclose(group[source]["success_final"]["mean"], final.mean(0), rtol=1e-6)
    for r in results:
        (row,) = r["exploit"]["per_alpha"]
        assert row["alpha"] == 0.5 and row["seeds"] == [0, 1] and len(r["exploit"]["members"]) == 2
        assert 0.0 <= row["success_once"]["min"] <= row["success_once"]["max"] <= 1.0
    # Exploitability over the two protagonists: the spread of each one's mean under its fresh adversaries.
    (ex_row,) = group["exploit"]["per_alpha"]
    per_pro = [r["exploit"]["per_alpha"][0]["greedy_success_once"]["mean"] for r in results]
    assert ex_row["alpha"] == 0.5 and ex_row["adversaries"] == [2] and ex_row["success_once"]["n"] == 2
    np.testing.assert_allclose(ex_row["greedy_success_once"]["mean"], np.mean(per_pro))
    np.testing.assert_allclose(ex_row["greedy_success_once"]["std"], np.std(per_pro, ddof=1), atol=1e-12)
    md = (tmp_path / "eval" / "t.md").read_text()
    assert "over seeds [0, 1]" in md and "success_final, 2 seeds" in md
    assert "success vs fresh adversaries, 2 protagonists, 16 episodes per cell, 160 env steps per adversary" in md
    # The fresh adversaries' training reports progress: one line per chunk of phases (2 phases: 2 lines each).
    progress = [line for line in capsys.readouterr().out.splitlines() if line.startswith("exploitability: phase")]
    assert [line.split(",")[0] for line in progress] == ["exploitability: phase 1/2", "exploitability: phase 2/2"] * 2
    # Fig. 4 over seeds: the sweep's mean and spread over the two members, and its figure.
    sweeps = json.loads((tmp_path / "eval" / "sweep.json").read_text())
    (sweep_group,) = json.loads((tmp_path / "eval" / "sweep_seeds.json").read_text())
    assert sweep_group["alphas"] == [0.0, 0.5, 1.0] and sweep_group["seeds"] == [0, 1]
    for source in ("random", "adversary"):
        per_member = np.asarray([s[source]["return"] for s in sweeps])
        np.testing.assert_allclose(sweep_group[source]["return"]["mean"], per_member.mean(0), rtol=1e-6)
        np.testing.assert_allclose(sweep_group[source]["return"]["max"], per_member.max(0), rtol=1e-6)
    assert (tmp_path / "eval" / "fig4_alpha_sweep_seeds.png").stat().st_size > 10_000
    capsys.readouterr()
    assert evaluate.main([str(run), "--exploit", "--exploit-seeds", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --exploit-seeds") and "\n" not in err


def test_seed_groups_need_the_same_method_alpha_and_budget():
    from advjax.evaluation.stats import aggregate_seeds

    def res(seed, env_steps, algo="adv-sac", value=1.0):
        return {"task": "T", "algo": algo, "train_alpha": 0.6, "env_steps": env_steps, "seed": seed, "run": str(seed),
                "alphas": [0.0, 0.5], "random": {"return": [value, value + seed]}}

    groups = aggregate_seeds([res(0, 100), res(1, 100), res(2, 100, value=4.0), res(0, 50), res(1, 100, "sac")])
    (g,) = groups  # the 50-step run and the lone SAC run are no seeds of the 100-step Adv-SAC experiment
    assert g["seeds"] == [0, 1, 2] and g["env_steps"] == 100
    np.testing.assert_allclose(g["random"]["return"]["mean"], [2.0, 3.0])
    np.testing.assert_allclose(g["random"]["return"]["min"], [1.0, 1.0])
    assert "zero" not in g


def test_exploitability_over_seeds_needs_every_protagonist_under_the_same_attack():
    from advjax.evaluation.stats import aggregate_exploit

    def ex(means, budget=8, alphas=(0.5, 0.8)):
        rows = [{"alpha": a, "seeds": [0, 1, 2], "success_once": {"mean": m}, "greedy_success_once": {"mean": m / 2},
                 "random_success_once": 0.9} for a, m in zip(alphas, means)]
        return {"budget": {"iterations": budget}, "episodes": 100, "per_alpha": rows}

    agg = aggregate_exploit([ex([0.8, 0.4]), ex([0.6, 0.2]), ex([1.0, 0.0])])
    half, most = agg["per_alpha"]
    assert half["alpha"] == 0.5 and half["adversaries"] == [3] and half["success_once"]["n"] == 3
    np.testing.assert_allclose([half["success_once"]["mean"], half["success_once"]["std"]], [0.8, 0.2])
    np.testing.assert_allclose([most["greedy_success_once"]["mean"], most["greedy_success_once"]["max"]], [0.1, 0.2])
    assert half["success_once"]["ci95_low"] <= 0.8 <= half["success_once"]["ci95_high"]
    # One protagonist unattacked, attacked with another budget or at other alphas: no spread over the group.
    assert aggregate_exploit([ex([0.8, 0.4]), None]) is None
    assert aggregate_exploit([ex([0.8, 0.4]), ex([0.8, 0.4], budget=16)]) is None
    assert aggregate_exploit([ex([0.8, 0.4]), ex([0.8], alphas=(0.5,))]) is None


def test_nan_check_names_the_poisoned_member_and_agent():
    import train

    env = envs.make("PointReach")
    cfg = TrainConfig(task="PointReach", num_envs=4, iterations=1, iterations_per_chunk=1, updates_per_rollout=1,
                      buffer_capacity=256, protagonist=SAC, adversary=SAC)
    trainer = make_trainer(env, cfg)
    ts = jax.jit(make_population(trainer).init)(member_keys([0, 1, 2]), np.asarray([0.2, 0.4, 0.6], np.float32))
    assert train.parameters_finite(ts, population=True).tolist() == [[True, True]] * 3
    # One weight of member 1's adversary critic becomes NaN; the other members and agents stay finite.
    leaf = jax.tree.leaves(ts.adv.critic_params)[-1]
    poisoned = jax.tree.map(lambda x: x.at[(1,) + (0,) * (x.ndim - 1)].set(np.nan) if x is leaf else x,
                            ts.adv.critic_params)
    ts = ts.replace(adv=ts.adv.replace(critic_params=poisoned))
    ok = train.parameters_finite(ts, population=True)
    assert ok.tolist() == [[True, True], [True, False], [True, True]]
    finite_metrics = {"pro/critic_loss": np.zeros(1), "adv/critic_loss": np.zeros(1)}
    assert train.first_non_finite(finite_metrics, ok[0]) is None
    assert train.first_non_finite(finite_metrics, ok[1]) == ("adversary", "parameters", -1)
    # A non-finite loss is named before parameters, with its iteration index.
    assert train.first_non_finite({"pro/actor_loss": np.array([0.0, np.inf])}, ok[0]) == ("protagonist", "actor_loss", 1)
    # The earliest iteration, whichever agent and metric name (not the first key).
    late_pro = {"pro/critic_loss": np.array([np.nan, np.nan]), "adv/critic_loss": np.array([1.0, np.nan])}
    assert train.first_non_finite(late_pro, ok[0]) == ("protagonist", "critic_loss", 0)
    early_adv = {"adv/q_mean": np.array([np.nan, 1.0]), "pro/actor_loss": np.array([1.0, np.nan])}
    assert train.first_non_finite(early_adv, ok[0]) == ("adversary", "q_mean", 0)
    # A lone run's state (no member axis) gives one row.
    lone = jax.jit(trainer.init)(jax.random.key(0))
    assert train.parameters_finite(lone, population=False).tolist() == [[True, True]]
