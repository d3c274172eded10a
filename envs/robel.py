"""ROBEL 0.1.2's own D'Claw valve model, as the sim-to-sim reference of DClawTurnFixed.

ROBEL's wheel on PyPI ships the MJCF and meshes of `DClawTurnFixed-v0` (`robel/dclaw/assets/`,
`robel/robel-scenes/`), but installing it pulls mujoco-py and gym. `fetch` takes only those files from the
wheel (`pip download --no-deps robel==0.1.2`) into a cache and drops the `<?xml ...?>` declaration that
follows each licence comment (current MuJoCo refuses a declaration after a comment):

    python -m envs.robel            # fetch into ~/.cache/advjax/robel-0.1.2 (or $ADVJAX_ROBEL_DIR)

`reference()` fetches it on first use (one line on stderr says so) unless ADVJAX_ROBEL_FETCH=0, so
`evaluate.py --sim2sim robel` and the tests that compare against ROBEL need no set-up step.

`load_model()` compiles the cached model with ROBEL's own solver settings (2.5 ms, Newton, 50 iterations,
elliptic cone, as written in its MJCF) and `Reference` carries what the task logic of `envs.dclaw` needs to
run on it in MuJoCo C (joint addresses, ROBEL's 40 substeps per 10 Hz step, the reset state), so the same
observation, action mapping and reward are used on both models.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile

import mujoco
import numpy as np

VERSION = "0.1.2"
SCENE = "robel/dclaw/assets/dclaw3xh_valve3_v0.xml"
# What the valve scene includes: its own asset folder and three scene folders of robel-scenes.
_KEEP = ("robel/dclaw/assets/", "robel/robel-scenes/dclaw/", "robel/robel-scenes/dclaw_stations/",
         "robel/robel-scenes/scenes/")
_DECLARATION = re.compile(r"^\s*<\?xml[^>]*\?>\s*$", re.MULTILINE)
FETCH_HINT = "python -m envs.robel"
FETCH_ENV = "ADVJAX_ROBEL_FETCH"  # "0": reference() never downloads (the model must be in the cache)

CLAW_JOINTS = tuple(f"{f}J{i}{j}" for f, i in (("FF", 1), ("MF", 2), ("TH", 3)) for j in range(3))
VALVE_JOINT = "valve_OBJRx"
N_SUBSTEPS = 40  # ROBEL's frame_skip for the D'Claw: 40 x 2.5 ms per 10 Hz step


class MissingReference(RuntimeError):
    """ROBEL's model is not in the cache (or the cache is unreadable); the message says how to fetch it."""


def cache_dir() -> str:
    return os.environ.get("ADVJAX_ROBEL_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "advjax", f"robel-{VERSION}")


def scene_path(root: str | None = None) -> str:
    return os.path.join(root or cache_dir(), SCENE)


def extract(wheel: str, root: str) -> str:
    """Copies the D'Claw valve scene's files out of ROBEL's wheel into `root`, without XML declarations."""
    with zipfile.ZipFile(wheel) as z:
        names = [n for n in z.namelist() if n.startswith(_KEEP) and not n.endswith("/")]
        if SCENE not in names:
            raise MissingReference(f"{wheel} has no {SCENE}; is it robel=={VERSION}'s wheel?")
        for name in names:
            data = z.read(name)
            if name.endswith(".xml"):
                data = _DECLARATION.sub("", data.decode()).encode()
            path = os.path.join(root, name)
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(path, "wb") as f:
                f.write(data)
    return scene_path(root)


def fetch(root: str | None = None) -> str:
    """Downloads robel==0.1.2's wheel without its dependencies and extracts the model into `root`."""
    root = root or cache_dir()
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", "--timeout", "30",
               "--retries", "2", f"robel=={VERSION}", "-d", tmp]
        done = subprocess.run(cmd, capture_output=True, text=True)
        wheels = [f for f in os.listdir(tmp) if f.endswith(".whl")]
        if done.returncode != 0 or not wheels:
            raise MissingReference(f"pip could not download robel=={VERSION}: "
                                   f"{(done.stderr or done.stdout).strip().splitlines()[-1:]}")
        staging = root + ".part"
        shutil.rmtree(staging, ignore_errors=True)
        extract(os.path.join(tmp, wheels[0]), staging)
        shutil.rmtree(root, ignore_errors=True)
        os.replace(staging, root)
    return scene_path(root)


def load_model(root: str | None = None) -> mujoco.MjModel:
    """ROBEL's DClawTurnFixed model from the cache, with its own settings; a one-line error if missing."""
    path = scene_path(root)
    if not os.path.isfile(path):
        raise MissingReference(f"ROBEL's D'Claw model is not at {path}; fetch it with `{FETCH_HINT}` "
                               f"(or set ADVJAX_ROBEL_DIR to a folder that holds it)")
    try:
        return mujoco.MjModel.from_xml_path(path)
    except ValueError as e:  # MuJoCo's compile errors
        first = str(e).strip().splitlines()[0] if str(e).strip() else "unknown error"
        raise MissingReference(f"ROBEL's model at {path} does not load ({first}); fetch it again with "
                               f"`{FETCH_HINT}`") from None


@dataclasses.dataclass(frozen=True)
class Reference:
    """ROBEL's model with the addresses the DClawTurnFixed task logic reads (`envs.dclaw.c_episode`)."""

    model: mujoco.MjModel
    claw_qpos: np.ndarray  # [9] qpos addresses in CLAW_JOINTS order (the env's joint order)
    claw_dof: np.ndarray  # [9]
    valve_qpos: int
    n_substeps: int = N_SUBSTEPS

    def reset_data(self, reset_pose) -> mujoco.MjData:
        """ROBEL's reset: claw at `reset_pose` at rest with its set-points there, valve at 0."""
        d = mujoco.MjData(self.model)
        d.qpos[self.claw_qpos] = np.asarray(reset_pose, np.float32)
        d.ctrl[:] = np.asarray(reset_pose, np.float32)
        mujoco.mj_forward(self.model, d)
        return d


def reference(root: str | None = None, fetch_missing: bool | None = None) -> Reference:
    """ROBEL's model (from the cache `root`, default cache_dir()) with the task's addresses. Where the cache has
    no model it is fetched first (`fetch`), with one line on stderr, unless `fetch_missing` is False (default:
    not where ADVJAX_ROBEL_FETCH=0); a MissingReference (one line) where it cannot be had."""
    if fetch_missing is None:
        fetch_missing = os.environ.get(FETCH_ENV, "1") != "0"
    if fetch_missing and not os.path.isfile(scene_path(root)):
        print(f"fetching ROBEL {VERSION}'s D'Claw model (its MJCF and meshes, from the robel wheel on PyPI) into "
              f"{root or cache_dir()}; once", file=sys.stderr, flush=True)
        fetch(root)
    m = load_model(root)
    joints = [m.joint(n).id for n in CLAW_JOINTS]
    # ROBEL's actuators are declared in joint order; the task writes ctrl in CLAW_JOINTS order.
    if [int(m.actuator_trnid[i, 0]) for i in range(m.nu)] != joints:
        raise MissingReference("ROBEL's model has its actuators in another order than its claw joints")
    return Reference(m, np.array([m.jnt_qposadr[j] for j in joints]), np.array([m.jnt_dofadr[j] for j in joints]),
                     int(m.jnt_qposadr[m.joint(VALVE_JOINT).id]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=f"Fetch ROBEL {VERSION}'s D'Claw valve model (MJCF and meshes "
                                            f"only, no robel package) into a cache.")
    p.add_argument("--dir", default=None, help=f"cache folder (default {cache_dir()}, or $ADVJAX_ROBEL_DIR)")
    p.add_argument("--check", action="store_true", help="only check that the cached model loads")
    args = p.parse_args(argv)
    try:
        path = scene_path(args.dir) if args.check else fetch(args.dir)
        m = load_model(args.dir)
    except MissingReference as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"ROBEL {VERSION} D'Claw model at {path}: {m.nbody} bodies, {m.ngeom} geoms, {m.nu} actuators")
    return 0


if __name__ == "__main__":
    sys.exit(main())
