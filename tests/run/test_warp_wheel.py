"""benchmarks/warp_wheel.sh's resplit and stash on a small stand-in archive: the parts it writes join back to
the MANIFEST's archive, each part's sha256 is checked, and a changed part is refused."""

import hashlib
import os
import subprocess

import numpy as np
import pytest

SCRIPT = os.path.join(os.path.dirname(__file__), "..", "..", "benchmarks", "warp_wheel.sh")


def sha(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


@pytest.fixture
def repo(tmp_path):
    """A git repo whose build/ is ignored, holding build/warp/c1..c3 as `build` leaves them (a 2.5 MiB archive in
    parts of 1 MiB, with a wheel and the kernels line in the last folder)."""
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / ".gitignore").write_text("build/\n")
    data = np.random.default_rng(0).integers(0, 256, int(2.5 * 2**20), dtype=np.uint8).tobytes()
    chunks = [data[i:i + 2**20] for i in range(0, len(data), 2**20)]
    lines = [f"wheel fake-1.0-py3-none-any.whl 3 {hashlib.sha256(b'whl').hexdigest()}",
             f"archive warp-slim.tar.xz {len(data)} {hashlib.sha256(data).hexdigest()}",
             "kernels warp-kernels-sm90.tar.xz 1.19.0 4 " + hashlib.sha256(b"kern").hexdigest() + " 1"]
    lines += [f"part warp-slim.tar.xz.part{i:02d} {len(c)} {hashlib.sha256(c).hexdigest()}" for i, c in enumerate(chunks)]
    lines.append(f"parts {len(chunks)}")
    for i, c in enumerate(chunks):
        d = tmp_path / "build" / "warp" / f"c{i + 1}"
        d.mkdir(parents=True)
        (d / f"warp-slim.tar.xz.part{i:02d}").write_bytes(c)
        (d / "MANIFEST").write_text("\n".join(lines) + "\n")
    last = tmp_path / "build" / "warp" / f"c{len(chunks)}"
    (last / "fake-1.0-py3-none-any.whl").write_bytes(b"whl")
    (last / "warp-kernels-sm90.tar.xz").write_bytes(b"kern")
    return tmp_path, data


def run(repo, *args, **env):
    return subprocess.run(["bash", os.path.abspath(SCRIPT), *args], cwd=repo, capture_output=True, text=True,
                          env={**os.environ, **env})


def test_resplit_makes_fewer_parts_that_join_to_the_same_archive_and_stash_checks_each(repo, tmp_path_factory):
    root, data = repo
    r = run(root, "resplit", "build/warp2", PART_MIB="2")
    assert r.returncode == 0, r.stderr + r.stdout
    new = root / "build" / "warp2"
    assert sorted(os.listdir(new)) == ["c1", "c2"]
    manifest = (new / "c2" / "MANIFEST").read_text().splitlines()
    parts = [ln.split() for ln in manifest if ln.startswith("part ")]
    assert [p[1] for p in parts] == ["warp-slim.tar.xz.part00", "warp-slim.tar.xz.part01"]
    assert "parts 2" in manifest and any(ln.startswith("archive ") and hashlib.sha256(data).hexdigest() in ln
                                         for ln in manifest)
    assert any(ln.startswith("kernels ") for ln in manifest) and any(ln.startswith("wheel ") for ln in manifest)
    joined = (new / "c1" / "warp-slim.tar.xz.part00").read_bytes() + (new / "c2" / "warp-slim.tar.xz.part01").read_bytes()
    assert joined == data
    for (_, name, size, digest), folder in zip(parts, ("c1", "c2")):
        assert int(size) == os.path.getsize(new / folder / name) and sha(new / folder / name) == digest
    # the wheels and the kernels travel with the last part
    assert {"fake-1.0-py3-none-any.whl", "warp-kernels-sm90.tar.xz"} <= set(os.listdir(new / "c2"))
    stash = tmp_path_factory.mktemp("stash")
    ok = run(root, "stash", "build/warp2/c1", STASH=str(stash))
    assert ok.returncode == 0 and (stash / "warp-slim.tar.xz.part00").read_bytes() == joined[:2 * 2**20]
    # a part that changed on the way is refused, with its sha256 and the MANIFEST's
    with open(new / "c2" / "warp-slim.tar.xz.part01", "r+b") as f:
        f.write(b"\0")
    bad = run(root, "stash", "build/warp2/c2", STASH=str(stash))
    assert bad.returncode == 3 and "refused: part warp-slim.tar.xz.part01" in bad.stdout


def test_resplit_refuses_parts_that_do_not_join_to_the_archive(repo):
    root, _ = repo
    (root / "build" / "warp" / "c2" / "warp-slim.tar.xz.part01").write_bytes(b"not the part")
    r = run(root, "resplit", "build/warp2", PART_MIB="2")
    assert r.returncode == 3 and "are not the MANIFEST's archive" in r.stdout
    assert not (root / "build" / "warp2").exists()
