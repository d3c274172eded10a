"""The command-line layer: flags (cli), the host loop of train.py (host, host_format), interrupts, the
compilation cache, the CPU thread pool and the stderr filter."""
