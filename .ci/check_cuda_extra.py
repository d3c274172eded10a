"""CI: the `cuda` extra pins every package exactly (JAX's plugins at the pinned jax version), and those releases
exist on the package index.

Resolved with `pip install --dry-run --no-deps` (metadata only: nothing is installed, and the NVIDIA runtime
libraries that the plugin pulls in are not resolved here).
"""

import json
import re
import subprocess
import sys
import tempfile
import tomllib

with open("pyproject.toml", "rb") as f:
    project = tomllib.load(f)["project"]
jax_version = next(r.split("==")[1] for r in project["dependencies"] if r.startswith("jax=="))
pins = project["optional-dependencies"]["cuda"]
for req in pins:
    exact = re.fullmatch(r"([A-Za-z0-9_.-]+)(?:\[[^\]]+\])?==([^,;\s]+)", req)
    if not exact or (exact.group(1).startswith("jax") and exact.group(2) != jax_version):
        sys.exit(f"cuda extra: {req} must be pinned exactly (==), JAX's plugins at jax's version {jax_version}")
with tempfile.NamedTemporaryFile(suffix=".json") as report:
    subprocess.run([sys.executable, "-m", "pip", "install", "-qq", "--dry-run", "--no-deps", "--ignore-installed",
                    "--report", report.name, *pins], check=True)
    found = {i["metadata"]["name"]: i["metadata"]["version"] for i in json.load(open(report.name))["install"]}
wanted = {re.split(r"[\[=]", r)[0]: r.split("==")[1] for r in pins}
if found != wanted:
    sys.exit(f"cuda extra: resolved {found}, wanted {wanted}")
print(f"cuda extra resolves: {', '.join(f'{k}=={v}' for k, v in sorted(found.items()))}")
