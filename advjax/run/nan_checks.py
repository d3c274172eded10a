"""NaN checks of a chunk's metrics and parameters (stop without saving, name the agent and member)."""

from __future__ import annotations
import jax
import jax.numpy as jnp
import numpy as np
from advjax.io import checkpoint
from advjax.training.population import member_name


def _finite_check(population: bool):
    """The jitted check behind parameters_finite (built once per kind of run, compiled once per shape)."""
    def agent_ok(state):
        leaves = jax.tree.leaves((state.actor_params, state.critic_params, state.log_temperature))
        per_leaf = [jnp.isfinite(x.reshape(x.shape[0] if population else 1, -1)).all(axis=1) for x in leaves]
        return jnp.stack(per_leaf).all(axis=0)

    return jax.jit(lambda pro, adv: jnp.stack([agent_ok(pro), agent_ok(adv)], axis=1))


def parameters_finite(ts, population: bool):
    """Whether each agent's learned parameters are all finite, in one device call: bools [members, 2]
    (protagonist, adversary), one row for a lone run (a population's leaves have a leading member axis)."""
    return jax.device_get(_finite_check(population)(ts.pro, ts.adv))


def first_non_finite(metrics, params_ok):
    """(agent, what, iteration index) for the earliest NaN/inf in one agent pair's losses (the protagonist's
    first at the same iteration), or in its parameters (params_ok: that pair's row of parameters_finite;
    index -1: checked only at the chunk's end), or None."""
    found = []
    for name, values in metrics.items():
        bad = ~np.isfinite(np.asarray(values))
        if bad.any():
            agent = "protagonist" if name.startswith("pro/") else "adversary"
            found.append((int(np.argmax(bad)), agent != "protagonist", agent, name.split("/", 1)[-1]))
    if found:
        index, _, agent, what = min(found)
        return agent, what, index
    for agent, ok in zip(("protagonist", "adversary"), params_ok):
        if not ok:
            return agent, "parameters", -1
    return None


def check_finite(ts, per_member: list, members, run_dir: str) -> None:
    """Raises FloatingPointError naming the agent (and member) and iteration of the first non-finite loss or
    parameter of a chunk (`per_member`: its metrics, one dict per member)."""
    params_ok = parameters_finite(ts, population=bool(members))
    for i, m in enumerate(per_member):
        bad = first_non_finite(m, params_ok[i])
        if bad:
            agent, what, j = bad
            when = (f"at iteration {int(m['iteration'][j])}" if j >= 0 else
                    f"in the chunk ending at iteration {int(m['iteration'][-1])}")
            who = f" (population member {member_name(*members[i])})" if members else ""
            step = checkpoint.latest_saved_step(run_dir)
            kept = (f"{run_dir} keeps its checkpoint of iteration {step}" if step is not None else
                    "no checkpoint had been written yet")
            raise FloatingPointError(
                f"non-finite {what} of the {agent}{who} {when}; stopped without saving ({kept}); train a new "
                f"run (--out) with lower learning rates, --n-step or LayerNorm critics"
            )
