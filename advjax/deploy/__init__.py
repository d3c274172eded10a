"""Running exported policies on ROBEL's real D'Claw, and rehearsing that on a simulated Dynamixel bus.

    python -m advjax.deploy --policy run/policy_protagonist.npz --port /dev/ttyUSB0 --episodes 5
    python -m advjax.deploy --policy run/policy_protagonist.npz --sim --sim-latency 0.02 --disturb random

Modules: `calibration` (IDs, control table, tick <-> SI units), `protocol` (Protocol 2.0 framing), `bus`
(the robot over the Dynamixel SDK), `sim_bus` (simulated port handler + MuJoCo physics), `task`
(observation, reward and disturbance in NumPy), `safety`, `reset`, `runner` (the 10 Hz loop), `compare`
(the same policy in the MJX env), `plot`, `clock`.
"""
