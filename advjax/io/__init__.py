"""What runs leave on disk and how it is read back: checkpoints, config.json, policy exports, loading runs
and exports as policies."""
