"""Training as pure functions: players as policies, the batched rollout, disturbances, the chunk of a
run's schedule (trainer), populations, sharding over devices and the target check."""
