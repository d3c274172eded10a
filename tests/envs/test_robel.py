"""ROBEL's original D'Claw model as the reference of DClawTurnFixed's contacts (envs.robel, advjax.evaluation.sim2sim).

Needs the cached model (`python -m envs.robel`, which .ci/run runs); without it the tests that load it are
skipped locally and fail under CI.
"""

import os
import shutil
import zipfile

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs
from advjax.evaluation import sim2sim
from advjax.training.disturbance import Disturbance
from envs import dclaw, robel

# A pose in which the middle finger's tip sits in the thumb's fingertip plate and bracket (found by sampling
# poses around the reset pose): two fingers' links overlap, their tips do not touch.
OVERLAP = np.array([-0.445, -1.19, 1.491, -0.307, 0.049, 1.221, -0.062, -0.178, 1.423])


@pytest.fixture(scope="module")
def ref():
    try:
        return robel.reference()
    except robel.MissingReference as e:
        if os.environ.get("CI"):
            raise
        pytest.skip(str(e))


@pytest.fixture(scope="module")
def env():
    return envs.make("DClawTurnFixed", physics="faithful")


def finger_contacts(m, d, claw_qpos, q):
    """(body1, body2, dist) of the contacts between two different fingers' bodies at claw pose q."""
    d.qpos[:] = 0.0
    d.qpos[claw_qpos] = q
    mujoco.mj_forward(m, d)
    out = []
    for i in range(d.ncon):
        b = [m.body(m.geom_bodyid[g]).name for g in (d.contact[i].geom1, d.contact[i].geom2)]
        if all(x[:2] in ("FF", "MF", "TH") for x in b) and b[0][:2] != b[1][:2]:
            out.append((b[0], b[1], float(d.contact[i].dist)))
    return out


def tips_only(mj_model) -> mujoco.MjModel:
    """The same MJCF with only the old contact set: fingertips against the valve arms and each other."""
    spec = mujoco.MjSpec.from_file(dclaw.XML_PATH)
    for pair in list(spec.pairs):
        if not (pair.geomname1.endswith("_tip") and (pair.geomname2.endswith("_tip")
                                                     or pair.geomname2.startswith("arm"))):
            spec.delete(pair)
    return spec.compile()


def test_reference_loads_with_robels_settings(ref):
    m = ref.model
    assert (m.opt.timestep, m.opt.iterations, ref.n_substeps) == (0.0025, 50, 40)
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert m.nu == 9 and len(ref.claw_qpos) == 9


@pytest.mark.slow
def test_reset_observation_and_first_zero_action_reward_match_the_env(ref, env):
    """ROBEL's model and the MJX env: the same reset observation and zero-action first-step reward."""
    zero = lambda obs: np.zeros(9)  # noqa: E731
    c = sim2sim.mujoco_c_episodes(zero, Disturbance("zero", 0.0), 1, episode_length=1, model="robel",
                                  trajectories=True)
    s0 = env.reset(jax.random.key(0))
    d = ref.reset_data(dclaw.RESET_POSE)
    obs = dclaw.observe(d.qpos[ref.claw_qpos], d.qpos[ref.valve_qpos], np.zeros(9), np.pi, xp=np)
    np.testing.assert_allclose(obs, np.asarray(s0.obs), atol=1e-6)
    s1 = env.step(s0, jnp.zeros(9))
    assert c["rewards"][0][0] == pytest.approx(float(s1.reward), abs=0.02)
    assert c["rewards"][0][0] == pytest.approx(-17.90, abs=0.01)


def test_overlapping_fingers_collide_in_both_models_and_not_with_tips_only(ref, env):
    """The negative control: the old tips-only pair set misses the contact that ROBEL and the env have."""
    robel_c = finger_contacts(ref.model, mujoco.MjData(ref.model), ref.claw_qpos, OVERLAP)
    m = env.c_model()
    ours = finger_contacts(m, mujoco.MjData(m), env.claw_qpos, OVERLAP)
    old = tips_only(m)
    assert {(a, b) for a, b, _ in robel_c} == {("MFL22", "THL32")}
    assert {(a, b) for a, b, _ in ours} == {("MF_L22", "TH_L32")}
    # Both models see the same depth of penetration (to a millimetre).
    assert min(x for *_, x in ours) == pytest.approx(min(x for *_, x in robel_c), abs=1e-3)
    assert finger_contacts(old, mujoco.MjData(old), env.claw_qpos, OVERLAP) == []


@pytest.mark.slow
def test_mjx_finds_the_finger_contact_as_mujoco_c_does(env):
    """Same touching geom pairs in both engines; depths within 2 mm (MJX's capsule-box is its own algorithm)."""
    m = env.c_model()
    d = mujoco.MjData(m)
    d.qpos[env.claw_qpos] = OVERLAP
    mujoco.mj_forward(m, d)
    c_pairs = {tuple(sorted((int(d.contact[i].geom1), int(d.contact[i].geom2)))) for i in range(d.ncon)
               if d.contact[i].dist < 0}
    c_deepest = min(float(d.contact[i].dist) for i in range(d.ncon))
    dx = jax.jit(mjx.forward)(mjx.put_model(m), mjx.put_data(m, d))
    dist, geom = np.asarray(dx._impl.contact.dist), np.asarray(dx._impl.contact.geom)
    mjx_pairs = {tuple(sorted(map(int, g))) for g, x in zip(geom, dist) if x < 0}
    assert mjx_pairs == c_pairs and len(c_pairs) == 2
    assert dist.min() == pytest.approx(c_deepest, abs=2e-3)


@pytest.mark.slow
def test_fast_keeps_the_touching_contacts_of_its_capped_solver_set():
    """fast passes only the 16 deepest contact slots to MJX's solver; at the overlap pose (and the reset)
    every touching contact of the uncapped model is among them."""
    fast = envs.make("DClawTurnFixed", physics="fast")
    assert fast.mj_model.nnumeric == 1 and fast.mj_model.numeric_data[0] == 16
    d = mujoco.MjData(fast.mj_model)
    d.qpos[fast.claw_qpos] = OVERLAP
    mujoco.mj_forward(fast.mj_model, d)
    touching = {tuple(sorted((int(d.contact[i].geom1), int(d.contact[i].geom2)))) for i in range(d.ncon)
                if d.contact[i].dist < 0}
    dx = jax.jit(mjx.forward)(fast.mjx_model, mjx.put_data(fast.mj_model, d))
    dist, geom = np.asarray(dx._impl.contact.dist), np.asarray(dx._impl.contact.geom)
    assert len(dist) == 16
    assert {tuple(sorted(map(int, g))) for g, x in zip(geom, dist) if x < 0} == touching and touching


def test_friction_parameter_moves_plastic_pairs_only(env):
    m = env.model_with(env.default_params().replace(friction=jnp.float32(0.5)))
    f = np.asarray(m.pair_friction[:, 0])
    plastic = np.zeros(len(f), bool)
    plastic[env.plastic_pairs] = True
    assert plastic.sum() == 21 and np.all(f[plastic] == 0.5) and np.all(f[~plastic] == 1.0)


def test_extract_drops_the_xml_declarations(tmp_path):
    wheel = tmp_path / "robel-0.1.2-py3-none-any.whl"
    body = "<!--\n licence\n -->\n\n<?xml version=\"1.0\"?>\n<mujoco model=\"x\"/>\n"
    with zipfile.ZipFile(wheel, "w") as z:
        z.writestr(robel.SCENE, body)
        z.writestr("robel/robel-scenes/dclaw/meshes/a.stl", b"solid")
        z.writestr("robel/dkitty/other.xml", "<?xml version=\"1.0\"?>")
    root = tmp_path / "cache"
    path = robel.extract(str(wheel), str(root))
    text = open(path).read()
    assert "<?xml" not in text and "<mujoco model=\"x\"/>" in text and "licence" in text
    assert (root / "robel/robel-scenes/dclaw/meshes/a.stl").read_bytes() == b"solid"
    assert not (root / "robel/dkitty").exists()


def test_the_model_is_fetched_on_first_use_with_one_line_and_only_once(tmp_path, monkeypatch, capsys, ref):
    """reference() fetches a missing model itself (no set-up command), saying so in one line on stderr; where
    the cache has it, nothing is fetched and nothing printed; ADVJAX_ROBEL_FETCH=0 never fetches."""
    fetched = []

    def fake_fetch(root=None):  # the real cache's files, as fetch() would have written them
        fetched.append(root)
        shutil.copytree(robel.cache_dir(), root)
        return robel.scene_path(root)

    monkeypatch.setattr(robel, "fetch", fake_fetch)
    root = str(tmp_path / "cache")
    capsys.readouterr()
    got = robel.reference(root)
    err = capsys.readouterr().err.strip().splitlines()
    assert fetched == [root] and len(err) == 1 and err[0].startswith(f"fetching ROBEL {robel.VERSION}'s D'Claw model")
    assert root in err[0] and got.model.nbody == ref.model.nbody
    robel.reference(root)
    assert fetched == [root] and capsys.readouterr().err == ""
    monkeypatch.setenv(robel.FETCH_ENV, "0")
    with pytest.raises(robel.MissingReference, match="python -m envs.robel"):
        robel.reference(str(tmp_path / "other"))
    assert fetched == [root]


def test_missing_or_broken_cache_is_a_one_line_error(tmp_path):
    with pytest.raises(robel.MissingReference, match="python -m envs.robel") as e:
        robel.load_model(str(tmp_path))
    assert "\n" not in str(e.value)
    broken = tmp_path / robel.SCENE
    broken.parent.mkdir(parents=True)
    broken.write_text("<mujoco><worldbody><geom type='mesh' mesh='nothing'/></worldbody></mujoco>")
    with pytest.raises(robel.MissingReference, match="does not load") as e:
        robel.load_model(str(tmp_path))
    assert "\n" not in str(e.value)
    assert robel.main(["--check", "--dir", str(tmp_path / "none")]) == 1


def test_evaluate_refuses_robel_without_the_cache(tmp_path, monkeypatch, capsys):
    import evaluate

    monkeypatch.setenv("ADVJAX_ROBEL_DIR", str(tmp_path))
    monkeypatch.setenv(robel.FETCH_ENV, "0")  # no download on first use: the cache stays empty
    assert evaluate.main([str(tmp_path), "--sim2sim", "robel"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "python -m envs.robel" in err[0]


def test_robel_gap_averages_disturbed_cells_only():
    from advjax.evaluation import reports

    cell = lambda r, m: {"success_once": {"robel": r, "mjx": m}}  # noqa: E731
    entry = {"alphas": [0.0, 0.5, 0.8], "zero": cell([0.0] * 3, [1.0] * 3),
             "random": cell([1.0, 0.9, 0.5], [1.0, 1.0, 0.7]), "adversary": cell([0.2, 0.4, 0.1], [0.2, 0.4, 0.2])}
    assert reports.robel_gap(entry) == pytest.approx(100 * (0.1 + 0.2 + 0.0 + 0.1) / 4)


def test_robel_table_summarises_each_cell_over_the_policies_with_the_sample_std():
    from benchmarks import robel_table

    def row(run, source, alpha, mjx, robel):
        return {"run": run, "source": source, "alpha": alpha, "mjx": mjx, "robel": robel}
    rows = [row("a", "random", 0.8, 0.9, 0.7), row("a", "adversary", 0.5, 0.4, 0.5),
            row("b", "random", 0.8, 0.5, 0.6), row("b", "adversary", 0.5, 0.2, 0.2)]
    cells = robel_table.over_runs(rows)
    assert [(c["source"], c["alpha"], c["runs"]) for c in cells] == [("random", 0.8, 2), ("adversary", 0.5, 2)]
    noise = cells[0]
    assert np.isclose(noise["mjx"]["mean"], 0.7) and np.isclose(noise["mjx"]["std"], np.std([0.9, 0.5], ddof=1))
    assert np.isclose(noise["robel"]["mean"], 0.65) and np.isclose(noise["abs_diff"]["mean"], 0.15)
    assert noise["mjx"]["min"] == 0.5 and noise["mjx"]["max"] == 0.9 and noise["mjx"]["n"] == 2
    table = robel_table.format_over_runs(cells)
    assert "| random | 0.8 | 2 | 70% +- 28" in table and table.splitlines()[-1].endswith("| 5.0 |")


def test_sampling_floor_is_the_exact_expected_gap_of_two_models_with_one_rate(capsys):
    from benchmarks import robel_table

    floor = robel_table.sampling_floor
    for p in (0.1, 0.5, 0.9):  # one episode each: the gap is 1 exactly when the two outcomes differ
        assert np.isclose(floor(p, 1, 1), 2 * p * (1 - p))
    assert np.isclose(floor(0.5, 1, 2), 0.5)  # by enumeration: |A - B/2| over A ~ B(1, .5), B ~ B(2, .5)
    assert floor(0.0, 100, 100) == 0 and floor(1.0, 100, 400) == 0
    sampled = np.random.default_rng(0).binomial(100, 0.7, (200_000, 2)) / 100  # two models, one rate
    assert np.isclose(floor(0.7, 100, 100), np.mean(np.abs(sampled[:, 0] - sampled[:, 1])), atol=2e-3)
    assert 0.45 < floor(0.5, 400, 400) / floor(0.5, 100, 100) < 0.55  # four times the episodes: half the floor

    def row(source, alpha, mjx, robel, n=100):
        return {"run": "a", "source": source, "alpha": alpha, "mjx": mjx, "robel": robel, "episodes_mjx": n,
                "episodes_robel": n}
    rows = [row("random", 0.05, 1.0, 0.5), row("random", 0.8, 0.9, 0.8), row("adversary", 0.8, 0.5, 0.5),
            row("adversary", 1.0, 0.0, 0.9)]
    out = robel_table.summarise(rows)
    assert out["all"]["cells"] == 4 and np.isclose(out["all"]["mean_abs_diff"], 100 * (0.5 + 0.1 + 0 + 0.9) / 4)
    table1 = out["table1"]  # only Table I's bar cells: alpha 0.05 and the adversary at 1.0 left out
    assert table1["cells"] == 2 and np.isclose(table1["mean_abs_diff"], 5.0)
    expected = 100 * (floor(0.85, 100, 100) + floor(0.5, 100, 100)) / 2
    assert np.isclose(table1["sampling_floor"], expected)
    assert f"sampling alone, at each cell's pooled rate: {expected:.1f} points" in capsys.readouterr().out


def test_robel_table_runs_each_cell_against_the_adversary_the_mjx_cell_used():
    from benchmarks import robel_table

    pro = "runs/pop/members/a0.6-s1/policy_protagonist.npz"
    own = robel_table.local_path(pro, "/data/runs")
    assert own == "/data/runs/pop/members/a0.6-s1/policy_protagonist.npz"
    common = {"run": pro, "adversary_from": "runs/pop/members/a0.6-s0/policy_adversary.npz"}  # seed 0's
    assert robel_table.adversary_of(common, own, "/data/runs") == "/data/runs/pop/members/a0.6-s0/policy_adversary.npz"
    run_dir = {"run": "runs/x", "adversary_from": "/tmp/other_run"}  # a run directory: its adversary export
    assert robel_table.adversary_of(run_dir, "runs/x", "runs") == "/tmp/other_run/policy_adversary.npz"
    none = {"run": pro, "adversary_from": None}  # no adversary recorded: the export beside the protagonist
    assert robel_table.adversary_of(none, own, "/data/runs").endswith("a0.6-s1/policy_adversary.npz")
