"""The JAX-vs-Warp agreement check run on the H100 (2026-12-23, call 5 of the session), as it was sent inline:
256 envs of DClawTurnFixed `fast`, the same 40 steps of uniform random actions under each backend; prints each
backend's mean return and mean |final valve angle| and the per-env |difference| of the final valve angle.

    PYTHONPATH=$PWD:/tmp/site XLA_PYTHON_CLIENT_PREALLOCATE=false python3 results/step_latency_h100/agree_check.py
"""
import jax, jax.numpy as jnp, numpy as np
print('card:', jax.devices()[0].device_kind)
import envs
n, T = 256, 40
acts = jax.random.uniform(jax.random.key(7), (T, n, 9), minval=-1.0, maxval=1.0)
for impl in ('jax', 'warp'):
    kw = dict(impl='warp', warp_naconmax=48*n) if impl == 'warp' else {}
    env = envs.make('DClawTurnFixed', physics='fast', **kw)
    if impl == 'warp':
        m = env.mjx_model; env.mjx_model = m.replace(opt=m.opt.replace(_impl=m.opt._impl.replace(warn_overflow=0)))
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), n))
    def roll(s, acts):
        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, (s.reward, s.data.qpos[:, env.valve_qpos], s.metrics['success_once'])
        return jax.lax.scan(body, s, acts)
    s, (r, v, succ) = jax.jit(roll)(s, acts)
    r, v = np.asarray(r), np.asarray(v)
    np.save(f'/tmp/valve_{impl}.npy', v)
    print(impl, 'mean return %.2f' % r.sum(0).mean(), 'mean |final valve| %.4f rad' % np.abs(v[-1]).mean(),
          'ncon-final %s' % (np.asarray(s.data._impl.ncon).tolist() if impl=='jax' and hasattr(s.data._impl,'ncon') else '-'),
          'finite', bool(np.isfinite(r).all()))
a, b = np.load('/tmp/valve_jax.npy'), np.load('/tmp/valve_warp.npy')
d = np.abs(a[-1] - b[-1])
print('final valve |jax - warp|: median %.4f p90 %.4f max %.4f rad; step-1 max %.2e' % (np.median(d), np.percentile(d, 90), d.max(), np.abs(a[0]-b[0]).max()))
