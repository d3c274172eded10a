"""Running exported policies on ROBEL's real D'Claw, and rehearsing that on a simulated Dynamixel bus.

    python -m advjax.deploy --policy run/policy_protagonist.npz --port /dev/ttyUSB0 --episodes 5
    python -m advjax.deploy --policy run/policy_protagonist.npz --sim --sim-latency 0.02 --disturb random

Modules: `calibration` (IDs, control table, tick <-> SI units), `protocol` (Protocol 2.0 framing), `bus`
(the robot over the Dynamixel SDK), `sim_bus` (simulated port handler + MuJoCo physics), `task`
(the env's observation and reward in NumPy, and the library's NumPy disturbance), `safety`, `reset`,
`runner` (the 10 Hz loop), `plot`, `clock`. An application on top of the library: it uses `envs.dclaw`,
`advjax.training.disturbance`, `advjax.io.policy` and, for the same policy in the MJX env, `advjax.evaluation.sim2sim.mjx_success`;
nothing in the library imports it.
"""
