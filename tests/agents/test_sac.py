"""Tests of the SAC losses, networks, n-step returns and a tiny learning run."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from advjax.agents.networks import (LOG_STD_MAX, LOG_STD_MIN, Actor, Critics, deterministic_action, sample_tanh_gaussian, tanh_gaussian_log_prob)
from advjax.config import SACConfig
from advjax.agents.nstep import nstep_transitions
from advjax.agents.sac import (actor_loss, categorical_projection, critic_loss, critic_target, fused_losses, make_optimizer, make_sac, polyak, resolve_target_entropy, temperature_loss)
from advjax.types import Transition

OBS, ACT, B = 3, 2, 8
# grad_clip set so the optimiser-state layout matches every variant built from TINY.
TINY = SACConfig(hidden=(16, 16), critic_hidden=(16, 16), batch_size=B, grad_clip=10.0)


def _random_batch(key, batch=B, discount=0.9):
    ks = jax.random.split(key, 4)
    return Transition(
        obs=jax.random.normal(ks[0], (batch, OBS)),
        action=jax.random.uniform(ks[1], (batch, ACT), minval=-1, maxval=1),
        reward=jax.random.normal(ks[2], (batch,)),
        discount=jnp.full((batch,), discount),
        next_obs=jax.random.normal(ks[3], (batch, OBS)),
    )


@pytest.fixture(scope="module")
def tiny():
    """A tiny agent and its initial state."""
    sac = make_sac(OBS, ACT, TINY)
    return sac, jax.jit(sac.init)(jax.random.key(0))


# ---------------------------------------------------------------- critic target


def test_critic_target_formula_by_hand():
    reward = jnp.array([1.0, 2.0, -0.5])
    discount = jnp.array([0.99, 0.0, 0.5])
    next_q_min = jnp.array([3.0, 4.0, -2.0])
    next_log_pi = jnp.array([-1.0, 0.5, 2.0])
    got = critic_target(reward, discount, next_q_min, next_log_pi, 0.2)
    want = [1.0 + 0.99 * (3.0 + 0.2), 2.0, -0.5 + 0.5 * (-2.0 - 0.4)]
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_critic_loss_equals_hand_computation(tiny):
    sac, state = tiny
    cfg = dataclasses.replace(TINY, reward_scale=2.0)
    batch = _random_batch(jax.random.key(1))
    key = jax.random.key(2)
    # Make the target network differ from the online one, so a mix-up would show.
    target_params = jax.tree.map(lambda x: 1.5 * x, state.critic_params)
    log_temperature = jnp.log(0.3)

    @jax.jit
    def loss_and_parts(state, target_params, batch):
        loss, aux = critic_loss(
            state.critic_params, target_params, state.actor_params, log_temperature, batch, key,
            critic_apply=sac.critic_apply, actor_apply=sac.actor_apply, cfg=cfg,
        )
        # The pieces of the target, rebuilt from the public networks and the same key.
        mean, log_std = sac.actor_apply(state.actor_params, batch.next_obs)
        next_action, next_log_pi = sample_tanh_gaussian(mean, log_std, key)
        next_q = sac.critic_apply(target_params, batch.next_obs, next_action)
        q = sac.critic_apply(state.critic_params, batch.obs, batch.action)
        return loss, aux, next_q, next_log_pi, q

    loss, aux, next_q, next_log_pi, q = jax.device_get(loss_and_parts(state, target_params, batch))
    y = 2.0 * np.asarray(batch.reward) + np.asarray(batch.discount) * (next_q.min(-1) - 0.3 * next_log_pi)
    assert q.shape == (B, 2)
    want = sum(np.mean((q[:, i] - y) ** 2) for i in range(2))
    np.testing.assert_allclose(aux["target"], y, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(loss, want, rtol=1e-5)


# ---------------------------------------------------------------- truncation / termination


def test_truncation_bootstraps_and_termination_does_not():
    gamma = 0.9
    T = 3
    reward = jnp.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])  # [T, B=2]
    terminated = jnp.array([[False, False], [False, True], [False, False]])
    obs = jnp.arange(T * 2, dtype=jnp.float32).reshape(T, 2, 1)
    next_obs = obs + 100.0
    action = jnp.zeros((T, 2, 1))

    one = nstep_transitions(obs, action, reward, next_obs, terminated, 1, gamma)
    # Env 0 is never terminated: its last step is a truncation and bootstraps.
    np.testing.assert_allclose(one.discount[:, 0], [gamma] * 3, rtol=1e-6)
    # Env 1 terminates at t=1; t=2 is a fresh episode cut by the rollout end.
    np.testing.assert_allclose(one.discount[:, 1], [gamma, 0.0, gamma], rtol=1e-6)

    three = nstep_transitions(obs, action, reward, next_obs, terminated, 3, gamma)
    np.testing.assert_allclose(three.discount[:, 0], [gamma**3, gamma**2, gamma], rtol=1e-6)
    np.testing.assert_allclose(three.reward[:, 0], [1 + 0.9 * 2 + 0.81 * 3, 2 + 0.9 * 3, 3], rtol=1e-6)
    np.testing.assert_allclose(three.next_obs[:, 0, 0], next_obs[T - 1, 0, 0])  # all windows end at T-1
    np.testing.assert_allclose(three.discount[:, 1], [0.0, 0.0, gamma], rtol=1e-6)
    np.testing.assert_allclose(three.reward[:, 1], [1 + 0.9 * 2, 2, 3], rtol=1e-6)

    # The target at the truncated last step includes the next value; at a termination it is r alone.
    next_q, next_log_pi, temp = 5.0, -1.0, 0.1
    y = critic_target(one.reward[T - 1, 0], one.discount[T - 1, 0], next_q, next_log_pi, temp)
    np.testing.assert_allclose(y, 3.0 + gamma * (5.0 + 0.1), rtol=1e-6)
    y_term = critic_target(one.reward[1, 1], one.discount[1, 1], next_q, next_log_pi, temp)
    np.testing.assert_allclose(y_term, 2.0, rtol=1e-6)


# ---------------------------------------------------------------- adversary sign


def test_max_objective_on_negated_reward_negates_targets(tiny):
    sac, state = tiny
    batch = _random_batch(jax.random.key(3), discount=0.0)  # zero next values
    negated = batch.replace(reward=-batch.reward)
    kw = dict(critic_apply=sac.critic_apply, actor_apply=sac.actor_apply, cfg=TINY)
    args = (state.critic_params, state.target_critic_params, state.actor_params, state.log_temperature)
    _, aux = critic_loss(*args, batch, jax.random.key(4), **kw)
    _, aux_neg = critic_loss(*args, negated, jax.random.key(4), **kw)
    np.testing.assert_allclose(aux_neg["target"], -aux["target"], rtol=1e-6)
    np.testing.assert_allclose(aux["target"], batch.reward, rtol=1e-6)
    # The literal adversary's critic learns the protagonist-style target of r.
    literal = dataclasses.replace(TINY, objective="literal")
    _, aux_lit = critic_loss(*args, _random_batch(jax.random.key(3)), jax.random.key(4), **{**kw, "cfg": literal})
    _, aux_max = critic_loss(*args, _random_batch(jax.random.key(3)), jax.random.key(4), **kw)
    np.testing.assert_allclose(aux_lit["target"], aux_max["target"], rtol=1e-6)


@pytest.fixture(scope="module")
def linear_critic_step():
    """For each objective: (actor loss, hand-written loss, change of Q at the mean action after one SGD step)."""
    c = jnp.array([1.0, -2.0])
    # Q linear in the action; the two members differ by a constant, so min picks one.
    def critic_apply(params, obs, a):
        return jnp.stack([a @ c, a @ c + 1.0], axis=-1)
    actor = Actor(ACT, TINY.hidden)
    obs = jax.random.normal(jax.random.key(5), (512, OBS))
    log_temperature = jnp.log(1e-4)  # entropy negligible: only the Q term drives the step
    key = jax.random.key(7)

    @jax.jit
    def run(init_key):
        params = actor.init(init_key, obs)
        def q_of(p):
            return jnp.mean(deterministic_action(actor.apply(p, obs)[0]) @ c)
        mean, log_std = actor.apply(params, obs)
        a, lp = sample_tanh_gaussian(mean, log_std, key)
        out = {}
        for objective, direction in (("consistent", 1.0), ("literal", -1.0)):
            kw = dict(critic_apply=critic_apply, actor_apply=actor.apply, cfg=dataclasses.replace(TINY, objective=objective))
            def loss_fn(p):
                return actor_loss(p, None, log_temperature, obs, key, **kw)
            (loss, log_pi), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
            new_params = optax.apply_updates(params, jax.tree.map(lambda g: -1e-2 * g, grads))
            # The loss is literally mean(alpha * log_pi -/+ min Q).
            want = jnp.mean(1e-4 * lp - direction * (a @ c))
            out[objective] = (loss, want, jnp.max(jnp.abs(log_pi - lp)), q_of(new_params) - q_of(params))
        return out

    return jax.device_get(run(jax.random.key(6)))


@pytest.mark.parametrize("objective, direction", [("consistent", 1.0), ("literal", -1.0)])
def test_actor_moves_along_or_against_a_linear_critic(linear_critic_step, objective, direction):
    loss, want, log_pi_err, moved = linear_critic_step[objective]
    np.testing.assert_allclose(loss, want, rtol=1e-5, atol=1e-7)
    assert log_pi_err < 1e-5
    assert direction * moved > 0, f"{objective}: Q of the mean action moved by {moved}"


# ---------------------------------------------------------------- n-step


def _nstep_reference(reward, next_obs, terminated, n, gamma):
    T, Bn = reward.shape
    ret, disc, nobs = np.zeros((T, Bn)), np.zeros((T, Bn)), np.zeros_like(next_obs)
    for b in range(Bn):
        for t in range(T):
            g, d, last = 0.0, 1.0, t
            for k in range(n):
                if t + k >= T:
                    break
                g += gamma**k * reward[t + k, b]
                last = t + k
                if terminated[t + k, b]:
                    d = 0.0
                    break
                d = gamma ** (k + 1)
            ret[t, b], disc[t, b], nobs[t, b] = g, d, next_obs[last, b]
    return ret, disc, nobs


@pytest.mark.parametrize("n", [1, 3])
def test_nstep_matches_python_loop(n):
    rng = np.random.default_rng(n)
    T, Bn, gamma = 9, 6, 0.9
    obs = rng.normal(size=(T, Bn, 2)).astype(np.float32)
    action = rng.normal(size=(T, Bn, 1)).astype(np.float32)
    reward = rng.normal(size=(T, Bn)).astype(np.float32)
    next_obs = rng.normal(size=(T, Bn, 2)).astype(np.float32)
    terminated = rng.random((T, Bn)) < 0.25
    got = nstep_transitions(obs, action, reward, next_obs, terminated, n, gamma)
    ret, disc, nobs = _nstep_reference(reward, next_obs, terminated, n, gamma)
    np.testing.assert_allclose(got.reward, ret, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got.discount, disc, rtol=1e-6)
    np.testing.assert_array_equal(got.next_obs, nobs)
    np.testing.assert_array_equal(got.obs, obs)
    np.testing.assert_array_equal(got.action, action)
    if n == 1:  # exact reduction to one-step transitions
        np.testing.assert_array_equal(got.reward, reward)
        np.testing.assert_array_equal(got.discount, np.float32(gamma) * (1 - terminated.astype(np.float32)))
        np.testing.assert_array_equal(got.next_obs, next_obs)


# ---------------------------------------------------------------- tanh Gaussian


def test_tanh_gaussian_log_prob_matches_change_of_variables():
    mean = jnp.array([[0.3, -0.7, 1.2]] * 2000)
    log_std = jnp.array([[-0.5, 0.0, 0.4]] * 2000)
    action, log_prob = sample_tanh_gaussian(mean, log_std, jax.random.key(8))
    a = np.asarray(action, np.float64)
    keep = np.all(np.abs(a) < 0.999, axis=-1)  # finite differences need room inside (-1, 1)
    a, lp = a[keep], np.asarray(log_prob, np.float64)[keep]
    m, s = np.asarray(mean[0], np.float64), np.exp(np.asarray(log_std[0], np.float64))
    h = 1e-6
    u = np.arctanh(a)
    du_da = (np.arctanh(a + h) - np.arctanh(a - h)) / (2 * h)  # numerical Jacobian of tanh^-1
    ref = np.sum(-0.5 * ((u - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi) + np.log(du_da), axis=-1)
    np.testing.assert_allclose(lp, ref, rtol=1e-3, atol=2e-3)


def test_tanh_gaussian_density_integrates_to_one_and_is_stable():
    # 1-D density on a fine grid of pre-tanh values: sum of p(a) da over (-1, 1).
    u = jnp.linspace(-12.0, 12.0, 200_001, dtype=jnp.float32)[:, None]
    mean, log_std = jnp.array([0.8]), jnp.array([0.7])
    p = np.exp(np.asarray(tanh_gaussian_log_prob(u, mean, log_std), np.float64))
    a = np.tanh(np.asarray(u[:, 0], np.float64))
    total = np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(a))
    assert abs(total - 1.0) < 2e-3, total
    # Deep in the saturated tails the naive log(1 - tanh^2) is -inf; ours stays finite.
    far = tanh_gaussian_log_prob(jnp.array([[30.0], [-30.0]]), jnp.zeros(1), jnp.zeros(1))
    assert np.all(np.isfinite(far))
    expected = -0.5 * 900 - 0.5 * math.log(2 * math.pi) - 2 * (math.log(2) - 30)
    np.testing.assert_allclose(far, [expected, expected], rtol=1e-5)


# ---------------------------------------------------------------- networks and act


def test_networks_shapes_and_bounds(tiny):
    sac, state = tiny
    obs = jax.random.normal(jax.random.key(9), (4, 5, OBS))

    @jax.jit
    def outputs(params, obs, key):
        _, extreme_log_std = sac.actor_apply(params.actor_params, 1e3 * obs)
        mean, _ = sac.actor_apply(params.actor_params, obs)
        action = sac.act(params.actor_params, obs, key)
        det = sac.act(params.actor_params, obs, None, deterministic=True)
        traced = sac.act(params.actor_params, obs, key, jnp.array(True))
        q = sac.critic_apply(params.critic_params, obs, action)
        return extreme_log_std, mean, action, det, traced, q

    log_std, mean, action, det, traced, q = outputs(state, obs, jax.random.key(10))
    assert mean.shape == log_std.shape == action.shape == (4, 5, ACT)
    assert np.all(log_std >= LOG_STD_MIN) and np.all(log_std <= LOG_STD_MAX)
    assert np.all(np.abs(action) <= 1)
    np.testing.assert_allclose(det, jnp.tanh(mean), rtol=1e-6)
    np.testing.assert_allclose(traced, det, rtol=1e-6)
    assert q.shape == (4, 5, 2)
    # Two separately initialised parameter sets, stacked on a leading ensemble axis.
    for leaf in jax.tree.leaves(state.critic_params):
        assert leaf.shape[0] == 2
    kernel = state.critic_params["params"]["ensemble"]["MLP_0"]["Dense_0"]["kernel"]
    assert not np.allclose(kernel[0], kernel[1])
    ln = jax.jit(Critics((16,), 3, layer_norm=True).init)(jax.random.key(0), obs, action)
    assert "LayerNorm_0" in ln["params"]["ensemble"]["MLP_0"]


def test_alpha_loss_direction():
    # Entropy below target (log_pi high) must raise alpha: d loss / d log_temperature < 0.
    g = jax.grad(temperature_loss)(jnp.log(0.2), jnp.full((4,), 3.0), -2.0)
    assert g < 0
    g = jax.grad(temperature_loss)(jnp.log(0.2), jnp.full((4,), -5.0), -2.0)
    assert g > 0


# ---------------------------------------------------------------- update


@pytest.fixture(scope="module")
def delayed():
    cfg = dataclasses.replace(TINY, actor_delay=2, tau=0.1)
    sac = make_sac(OBS, ACT, cfg)
    return cfg, sac, jax.jit(sac.update)


def test_delayed_actor_and_polyak(delayed, tiny):
    cfg, sac, update = delayed
    state = tiny[1]  # same networks and optimiser layout as this agent
    batch = _random_batch(jax.random.key(12))
    flags = []
    for i in range(3):
        new, metrics = update(state, batch, jax.random.key(20 + i))
        actor_changed = not all(
            np.array_equal(a, b) for a, b in zip(jax.tree.leaves(state.actor_params), jax.tree.leaves(new.actor_params))
        )
        assert actor_changed == (i % 2 == 0)
        assert (new.log_temperature != state.log_temperature) == (i % 2 == 0)
        flags.append(float(metrics["actor_updated"]))
        expected_target = jax.tree.map(
            lambda t, o: (1 - cfg.tau) * t + cfg.tau * o, state.target_critic_params, new.critic_params
        )
        for got, want in zip(jax.tree.leaves(new.target_critic_params), jax.tree.leaves(expected_target)):
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
        assert set(metrics) >= {"critic_loss", "actor_loss", "temperature_loss", "temperature", "q_mean", "entropy"}
        assert all(np.isfinite(v) for v in metrics.values())
        state = new
    assert flags == [1.0, 0.0, 1.0]
    assert int(state.steps) == 3 and state.steps.dtype == jnp.int32


def test_mean_metrics_averages_the_actors_losses_over_the_updates_that_ran_it(delayed, tiny):
    from advjax.agents.sac import mean_metrics
    cfg, sac, update = delayed
    state, steps = tiny[1], []
    for i in range(4):
        state, metrics = update(state, _random_batch(jax.random.key(40 + i)), jax.random.key(50 + i))
        steps.append(metrics)
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *steps)
    mean = mean_metrics(stacked)
    ran = np.asarray(stacked["actor_updated"]) == 1
    assert ran.tolist() == [True, False, True, False]
    for k in ("entropy", "actor_loss", "temperature_loss"):
        np.testing.assert_allclose(mean[k], np.asarray(stacked[k])[ran].mean(), rtol=1e-6)
    assert abs(float(mean["entropy"])) > 1e-3  # the skipped steps' zeros would halve it
    np.testing.assert_allclose(mean["critic_loss"], np.asarray(stacked["critic_loss"]).mean(), rtol=1e-6)
    # Over rollouts of a simultaneous phase: each agent's entries weighted by its own share of actor updates.
    rollouts = {"pro/entropy": jnp.asarray([1.0, 3.0]), "pro/actor_updated": jnp.asarray([1.0, 0.5]),
                "adv/entropy": jnp.asarray([2.0, 4.0]), "adv/actor_updated": jnp.asarray([0.0, 1.0]),
                "pro/return": jnp.asarray([10.0, 20.0])}
    m = mean_metrics(rollouts)
    np.testing.assert_allclose([m["pro/entropy"], m["adv/entropy"], m["pro/return"]], [(1 + 1.5) / 1.5, 4.0, 15.0])


# ---------------------------------------------------------------- fused update


def _separate_reference(sac, cfg, state, batch, key):
    """What fused_update must equal, as three separate value_and_grad steps from the public pieces.

    Same keys as the update; the actor step is taken on the PRE-update critic, the alpha step with its log_pi.
    Returns (new state, (actor grads, critic grads, log_temperature grad)).
    """
    critic_key, actor_key = jax.random.split(key)
    kw = dict(critic_apply=sac.critic_apply, actor_apply=sac.actor_apply, cfg=cfg)
    _, g_critic = jax.value_and_grad(critic_loss, has_aux=True)(
        state.critic_params, state.target_critic_params, state.actor_params, state.log_temperature, batch, critic_key, **kw
    )
    (_, log_pi), g_actor = jax.value_and_grad(actor_loss, has_aux=True)(
        state.actor_params, state.critic_params, state.log_temperature, batch.obs, actor_key, **kw
    )
    _, g_alpha = jax.value_and_grad(temperature_loss)(state.log_temperature, log_pi, resolve_target_entropy(cfg, ACT))

    def step(lr, clip, grads, params, opt_state):
        updates, opt_state = make_optimizer(lr, clip).update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    actor_params, actor_opt_state = step(cfg.actor_lr, cfg.grad_clip, g_actor, state.actor_params, state.actor_opt_state)
    critic_params, critic_opt_state = step(
        cfg.critic_lr, cfg.grad_clip, g_critic, state.critic_params, state.critic_opt_state
    )
    log_temperature, temperature_opt_state = step(cfg.temperature_lr, None, g_alpha, state.log_temperature, state.temperature_opt_state)
    new = state.replace(
        actor_params=actor_params, actor_opt_state=actor_opt_state, critic_params=critic_params,
        critic_opt_state=critic_opt_state, log_temperature=log_temperature, temperature_opt_state=temperature_opt_state,
        target_critic_params=polyak(state.target_critic_params, critic_params, cfg.tau), steps=state.steps + 1,
    )
    return new, (g_actor, g_critic, g_alpha)


def _assert_trees_close(got, want, rtol=1e-5, atol=1e-6):
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(g, w, rtol=rtol, atol=atol)


@pytest.fixture(scope="module", params=["consistent", "literal"])
def fused_and_reference(request, tiny):
    """Two fused updates and their reference from a state whose target and temperature differ from init."""
    cfg = dataclasses.replace(TINY, fused_update=True, objective=request.param, tau=0.1)
    sac = make_sac(OBS, ACT, cfg)
    state = tiny[1].replace(
        target_critic_params=jax.tree.map(lambda x: 1.5 * x, tiny[1].critic_params), log_temperature=jnp.log(0.3)
    )
    batches = [_random_batch(jax.random.key(40 + i)) for i in range(2)]
    keys = [jax.random.key(50 + i) for i in range(2)]

    @jax.jit
    def run(state):
        ref, fused, out = state, state, []
        for batch, key in zip(batches, keys):  # two steps, so the second Adam step depends on gradient sizes
            grads_fused = jax.grad(fused_losses, has_aux=True)(
                (fused.actor_params, fused.critic_params, fused.log_temperature), fused.target_critic_params, batch,
                *jax.random.split(key), critic_apply=sac.critic_apply, actor_apply=sac.actor_apply, cfg=cfg,
                target_entropy=resolve_target_entropy(cfg, ACT),
            )[0]
            ref, grads_ref = _separate_reference(sac, cfg, ref, batch, key)
            fused, metrics = sac.update(fused, batch, key)
            out.append((grads_fused, grads_ref, metrics))
        return ref, fused, out

    return jax.device_get(run(state))


@pytest.mark.slow
def test_fused_update_equals_three_separate_steps(fused_and_reference):
    ref, fused, steps = fused_and_reference
    for grads_fused, grads_ref, metrics in steps:
        # Each parameter group gets exactly the gradient of its own loss.
        _assert_trees_close(grads_fused, grads_ref)
        assert set(metrics) == {"critic_loss", "q_mean", "temperature", "actor_updated", "actor_loss",
                                "temperature_loss", "entropy"}
        assert all(np.isfinite(v) for v in metrics.values()) and metrics["actor_updated"] == 1.0
    for name in ("actor_params", "critic_params", "target_critic_params", "log_temperature",
                 "actor_opt_state", "critic_opt_state", "temperature_opt_state"):
        _assert_trees_close(getattr(fused, name), getattr(ref, name))
    assert int(fused.steps) == 2
    np.testing.assert_allclose(steps[-1][2]["temperature"], np.exp(ref.log_temperature), rtol=1e-6)


def test_fused_update_differs_from_the_default_order(tiny):
    """Default: actor on the freshly updated critic; fused: actor on the pre-update critic."""
    cfg = dataclasses.replace(TINY, critic_lr=0.05)  # a large critic step, so the two critics differ clearly
    default, fused = make_sac(OBS, ACT, cfg), make_sac(OBS, ACT, dataclasses.replace(cfg, fused_update=True))
    batch, key = _random_batch(jax.random.key(60)), jax.random.key(61)
    kw = dict(critic_apply=default.critic_apply, actor_apply=default.actor_apply, cfg=cfg)

    @jax.jit
    def run(state):
        for i in range(3):  # warm Adam up, so an update's size depends on its gradient, not just its sign
            state, _ = default.update(state, _random_batch(jax.random.key(62 + i)), jax.random.key(65 + i))
        new_default, m_default = default.update(state, batch, key)
        new_fused, m_fused = fused.update(state, batch, key)
        actor_key = jax.random.split(key)[1]
        def loss_on(critic):
            return actor_loss(state.actor_params, critic, state.log_temperature, batch.obs, actor_key, **kw)[0]
        return state, new_default, m_default, new_fused, m_fused, loss_on(state.critic_params), loss_on(
            new_default.critic_params
        )

    state, new_default, m_default, new_fused, m_fused, loss_pre, loss_post = jax.device_get(run(tiny[1]))
    # The critic step is the same computation in both paths.
    _assert_trees_close(new_fused.critic_params, new_default.critic_params)
    np.testing.assert_allclose(m_fused["critic_loss"], m_default["critic_loss"], rtol=1e-5)
    # The actor losses are those on the pre- and post-update critic, which differ.
    np.testing.assert_allclose(m_fused["actor_loss"], loss_pre, rtol=1e-5)
    np.testing.assert_allclose(m_default["actor_loss"], loss_post, rtol=1e-5)
    assert abs(loss_pre - loss_post) > 1e-3, (loss_pre, loss_post)
    # And so do the actor steps.
    def step(new):
        return np.concatenate([np.ravel(n - o) for n, o in zip(jax.tree.leaves(new.actor_params), jax.tree.leaves(state.actor_params))])
    d_default, d_fused = step(new_default), step(new_fused)
    assert np.linalg.norm(d_default - d_fused) > 1e-2 * np.linalg.norm(d_default)


# ---------------------------------------------------------------- bfloat16 compute


@pytest.fixture(scope="module")
def bf16(tiny):
    sac = make_sac(OBS, ACT, dataclasses.replace(TINY, compute_dtype="bfloat16"))
    return sac, jax.jit(sac.init)(jax.random.key(0))


def test_bfloat16_keeps_float32_params_and_outputs(bf16, tiny):
    (sac16, state16), (sac32, state32) = bf16, tiny
    # One parameter (and optimiser-state) tree for both: same names, shapes, float32 dtypes, even same values.
    assert jax.tree.structure(state16) == jax.tree.structure(state32)
    for a, b in zip(jax.tree.leaves(state16), jax.tree.leaves(state32)):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert {x.dtype for x in jax.tree.leaves((state16.actor_params, state16.critic_params))} == {jnp.dtype("float32")}

    obs = jax.random.normal(jax.random.key(70), (64, OBS))

    @jax.jit
    def outputs(params):  # the bf16 networks on the float32 agent's parameters, and the float32 ones
        action = sac32.act(params.actor_params, obs, jax.random.key(71))
        return [(s.act(params.actor_params, obs, jax.random.key(71)), *s.actor_apply(params.actor_params, obs),
                 s.critic_apply(params.critic_params, obs, action)) for s in (sac16, sac32)]

    got, want = jax.device_get(outputs(state32))
    for g, w in zip(got, want):  # action, mean, log_std, Q
        assert g.dtype == np.float32 and g.shape == w.shape
        scale = max(1.0, float(np.max(np.abs(w))))
        np.testing.assert_allclose(g, w, atol=0.05 * scale)
    assert not np.array_equal(got[3], want[3]), "the bf16 critic computed exactly in float32"


@pytest.mark.parametrize("fused", [False, True])
def test_bfloat16_update_is_finite(fused):
    cfg = dataclasses.replace(TINY, compute_dtype="bfloat16", layer_norm=True, fused_update=fused)
    sac = make_sac(OBS, ACT, cfg)

    @jax.jit
    def run(key):
        state = sac.init(key)
        new, metrics = sac.update(state, _random_batch(jax.random.key(80)), jax.random.key(81))
        return state, new, metrics

    state, new, metrics = jax.device_get(run(jax.random.key(0)))
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(state)):
        assert a.dtype == b.dtype and np.all(np.isfinite(a))
    assert not np.array_equal(new.actor_params["params"]["Dense_0"]["kernel"],
                              state.actor_params["params"]["Dense_0"]["kernel"])
    assert all(np.isfinite(v) and v.dtype == np.float32 for v in metrics.values())


# ---------------------------------------------------------------- learning


def _bandit_batch(key, batch_size):
    k_obs, k_act = jax.random.split(key)
    obs = jax.random.uniform(k_obs, (batch_size, 2), minval=-1, maxval=1)
    action = jax.random.uniform(k_act, (batch_size, 2), minval=-1, maxval=1)
    reward = -jnp.sum(jnp.square(action - obs), axis=-1)
    # Every step ends the episode, so the problem is a contextual bandit.
    return Transition(obs=obs, action=action, reward=reward, discount=jnp.zeros_like(reward), next_obs=obs)


@pytest.fixture(scope="module", params=[0, 51], ids=["scalar", "c51"])
def bandit_errors(request):
    # Rewards lie in [-8, 0]; the distributional critic's support covers them.
    cfg = SACConfig(
        hidden=(32, 32), critic_hidden=(32, 32), actor_lr=1e-3, critic_lr=1e-3, temperature_lr=1e-3,
        gamma=0.5, init_temperature=0.1, batch_size=128, critic_atoms=request.param, v_min=-10.0, v_max=2.0,
    )
    sac = make_sac(2, 2, cfg)

    @jax.jit
    def train_and_eval(key):
        init_key, train_key, eval_key = jax.random.split(key, 3)
        state0 = sac.init(init_key)

        def step(state, k):
            k_batch, k_update = jax.random.split(k)
            return sac.update(state, _bandit_batch(k_batch, cfg.batch_size), k_update)

        state, _ = jax.lax.scan(step, state0, jax.random.split(train_key, 300))
        obs = jax.random.uniform(eval_key, (1000, 2), minval=-1, maxval=1)
        def err(a):
            return jnp.mean(jnp.sum(jnp.square(a - obs), axis=-1))
        random_action = jax.random.uniform(jax.random.key(1), obs.shape, minval=-1, maxval=1)
        return (
            err(sac.act(state.actor_params, obs, None, deterministic=True)),
            err(sac.act(state0.actor_params, obs, None, deterministic=True)),
            err(random_action),
        )

    return [float(x) for x in train_and_eval(jax.random.key(0))]


@pytest.mark.slow
def test_sac_learns_a_continuous_bandit(bandit_errors):
    trained, untrained, random = bandit_errors
    # Zero action scores E||obs||^2 = 2/3, a uniform random one 4/3.
    assert untrained > 0.4 and random > 1.0
    assert trained < 0.1, bandit_errors


# ---------------------------------------------------------------- distributional critic


def test_categorical_projection_keeps_mass_and_mean_and_clips():
    support = jnp.linspace(-2.0, 2.0, 5)  # atoms 1 apart
    rng = np.random.default_rng(0)
    probs = jnp.asarray(rng.dirichlet(np.ones(5), size=4), jnp.float32)
    returns = jnp.asarray(rng.uniform(-2.0, 2.0, size=(4, 5)), jnp.float32)
    out = categorical_projection(returns, probs, support)
    np.testing.assert_allclose(out.sum(-1), 1.0, atol=1e-6)
    np.testing.assert_allclose((out * support).sum(-1), (probs * returns).sum(-1), atol=1e-5)
    # A mass on an atom stays there; one between atoms splits by distance; one outside goes to the edge.
    one = jnp.array([1.0, 0, 0, 0, 0])
    np.testing.assert_allclose(categorical_projection(jnp.full(5, 1.0), one, support), [0, 0, 0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(categorical_projection(jnp.full(5, 0.25), one, support), [0, 0, 0.75, 0.25, 0],
                               atol=1e-6)
    np.testing.assert_allclose(categorical_projection(jnp.full(5, -7.0), one, support), [1, 0, 0, 0, 0], atol=1e-6)


def test_distributional_critic_learns_the_discounted_return():
    """Critic steps only, on a two-state chain: s0 -> s1 with reward 1, then s1 -> s1 with reward 0.5 and
    discount 0.5 (value 1 at s1), so Q(s0) = 1 + 0.5 * 1 = 1.5 whatever the action; the temperature is tiny."""
    cfg = dataclasses.replace(TINY, critic_atoms=41, v_min=-1.0, v_max=3.0, critic_lr=3e-3, init_temperature=1e-6)
    sac = make_sac(1, ACT, cfg)
    state = sac.init(jax.random.key(0))
    s0, s1 = jnp.zeros((64, 1)), jnp.ones((64, 1))
    batch = Transition(obs=jnp.concatenate([s0, s1]), action=jnp.zeros((128, ACT)),
                       reward=jnp.concatenate([jnp.full(64, 1.0), jnp.full(64, 0.5)]),
                       discount=jnp.full(128, 0.5), next_obs=jnp.concatenate([s1, s1]))
    optimizer = make_optimizer(cfg.critic_lr, None)
    apply = Critics(cfg.critic_hidden, cfg.n_critics, atoms=cfg.critic_atoms).apply

    @jax.jit
    def step(carry, key):
        params, target, opt_state = carry
        def loss_fn(p):
            return critic_loss(p, target, state.actor_params, jnp.log(1e-06), batch, key, critic_apply=apply, actor_apply=sac.actor_apply, cfg=cfg)
        (loss, _), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        return (params, polyak(target, params, 0.05), opt_state), loss

    carry = (state.critic_params, state.target_critic_params, optimizer.init(state.critic_params))
    carry, losses = jax.lax.scan(step, carry, jax.random.split(jax.random.key(1), 1500))
    q = sac.critic_apply(carry[0], jnp.array([[0.0], [1.0]]), jnp.zeros((2, ACT)))  # expected returns [2, n]
    np.testing.assert_allclose(q[0], 1.5, atol=0.08)
    np.testing.assert_allclose(q[1], 1.0, atol=0.08)
    assert losses[-1] < losses[0]


# ---------------------------------------------------------------- config


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("gamma", 0.0, "gamma"),
        ("gamma", 1.5, "gamma"),
        ("tau", 0.0, "tau"),
        ("tau", 2.0, "tau"),
        ("actor_lr", 0.0, "actor_lr"),
        ("critic_lr", -1e-3, "critic_lr"),
        ("temperature_lr", 0.0, "temperature_lr"),
        ("init_temperature", 0.0, "init_temperature"),
        ("batch_size", 0, "batch_size"),
        ("reward_scale", -1.0, "reward_scale"),
        ("actor_delay", 0, "actor_delay"),
        ("grad_clip", 0.0, "grad_clip"),
        ("objective", "minimise", "objective"),
        ("hidden", (16, 0), "hidden"),
        ("n_critics", 0, "n_critics"),
        ("target_entropy", float("nan"), "target_entropy"),
        ("compute_dtype", "float16", "compute_dtype"),
        ("fused_update", 1, "fused_update"),
        ("critic_atoms", 1, "critic_atoms"),
        ("v_max", -200.0, "v_min < v_max"),
    ],
)
def test_config_validation(field, value, message):
    with pytest.raises(ValueError, match=message):
        SACConfig(**{field: value})


def test_fused_update_rejects_a_delayed_actor():
    with pytest.raises(ValueError, match="fused_update=True .* actor_delay=1, got actor_delay=2"):
        SACConfig(fused_update=True, actor_delay=2)
    assert SACConfig(fused_update=True).actor_delay == 1


def test_config_defaults_are_valid():
    cfg = SACConfig(hidden=[8, 8])
    assert cfg.hidden == (8, 8) and cfg.objective == "consistent" and cfg.target_entropy is None
