"""``pip install .`` (not editable): the wheel carries rules/, sumo_net/ and campaigns/ and runs from anywhere.

The wheel is built offline from a copy of the checkout (``pip wheel --no-build-isolation``
with the project venv's setuptools) and installed into a fresh venv. To stay fast and
offline, that venv sees the project venv's installed dependencies through a .pth file;
its own site-packages comes first, and ``ego_sim.__file__`` shows that the wheel's
ego_sim is the one imported, not the checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import sysconfig
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from ego_sim.paths import REPO_ROOT

pytestmark = pytest.mark.slow

# What setup.py and pyproject.toml need to build the wheel.
SOURCES = ("pyproject.toml", "setup.py", "README.md", "ego_sim", "rules", "sumo_net", "campaigns")
PIP = ("-m", "pip", "--disable-pip-version-check", "--no-input")


@dataclass(frozen=True)
class Installed:
    wheel: Path
    venv: Path
    site_packages: Path
    elsewhere: Path  # a working directory that is neither the checkout nor the venv
    cache: Path  # XDG_CACHE_HOME of the commands

    def run(self, *cmd: str | Path, cache: Path | None = None) -> subprocess.CompletedProcess[str]:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # the checkout must not leak in
        env["XDG_CACHE_HOME"] = str(cache or self.cache)
        env.setdefault("MUJOCO_GL", "egl")
        return subprocess.run(
            [str(c) for c in cmd], cwd=self.elsewhere, env=env, capture_output=True, text=True, timeout=300
        )

    def python(self, code: str) -> str:
        done = self.run(self.venv / "bin" / "python", "-c", code)
        assert done.returncode == 0, done.stderr
        return done.stdout

    def ego_sim(self, *args: str, cache: Path | None = None) -> subprocess.CompletedProcess[str]:
        return self.run(self.venv / "bin" / "ego-sim", *args, cache=cache)


def _check(cmd: Sequence[str | Path], cwd: Path | None = None) -> None:
    done = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"{' '.join(map(str, cmd))}\n{done.stdout}\n{done.stderr}"


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    root = tmp_path_factory.mktemp("install")
    src = root / "src"
    src.mkdir()
    for name in SOURCES:
        if (REPO_ROOT / name).is_dir():
            shutil.copytree(REPO_ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", ".*"))
        else:
            shutil.copy2(REPO_ROOT / name, src / name)
    dist = root / "dist"
    _check([sys.executable, *PIP, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", dist, src])
    (wheel,) = dist.glob("ego_sim-*.whl")

    venv = root / "venv"
    _check([sys.executable, "-m", "venv", "--without-pip", venv])
    purelib = subprocess.run(
        [venv / "bin" / "python", "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    site_packages = Path(purelib)
    # The project venv's dependencies, after the fresh venv's own site-packages. A directory
    # named in a .pth file is only added to sys.path: its own .pth files (the editable
    # install's finder among them) are not run.
    deps = [p for p in (*site.getsitepackages(), sysconfig.get_paths()["purelib"]) if Path(p).is_dir()]
    (site_packages / "ego_sim_test_deps.pth").write_text("".join(f"{p}\n" for p in dict.fromkeys(deps)))
    _check([sys.executable, *PIP, "--python", venv / "bin" / "python", "install", "--no-deps", "--no-index", wheel])

    elsewhere = root / "elsewhere"
    elsewhere.mkdir()
    return Installed(wheel=wheel, venv=venv, site_packages=site_packages, elsewhere=elsewhere, cache=root / "cache")


def test_the_wheel_carries_the_data_folders(installed: Installed) -> None:
    names = set(zipfile.ZipFile(installed.wheel).namelist())
    for path in ("rules/driving.pl", "sumo_net/road.net.xml", "sumo_net/vtypes.add.xml", "campaigns/paper.toml"):
        assert f"ego_sim/_data/{path}" in names
    assert {"ego_sim/__init__.py", "ego_sim/campaign/executors.py", "ego_sim/policy/compiler.py"} <= names
    assert not any(n.startswith(("tests/", "rules/", "sumo_net/")) or "__pycache__" in n for n in names)


def test_the_venv_imports_the_wheel_and_finds_its_data_there(installed: Installed) -> None:
    code = (
        "import json, ego_sim; from ego_sim import paths; spec = ego_sim.EpisodeSpec(); "
        "print(json.dumps({'file': ego_sim.__file__, 'root': str(paths.data_root()), 'rules': str(spec.rules), "
        "'rules_ok': spec.rules.is_file(), 'installed': paths.is_installed(), 'reports': str(paths.REPORTS_DIR), "
        "'paper': str(paths.CAMPAIGNS_DIR / 'paper.toml')}))"
    )
    found = json.loads(installed.python(code))
    package = installed.site_packages / "ego_sim"
    assert found["file"] == str(package / "__init__.py")
    assert found["root"] == str(package / "_data")
    assert found["rules"] == str(package / "_data" / "rules" / "driving.pl")
    assert found["rules_ok"] is True
    assert found["installed"] is True
    assert found["reports"] == str(installed.elsewhere / "reports")  # campaigns write where they are run
    assert Path(found["paper"]).is_file()


def test_policy_and_one_episode_from_another_directory(installed: Installed) -> None:
    policy = installed.ego_sim("policy", "--format", "json")
    assert policy.returncode == 0, policy.stderr
    rows = {(r["state"]["free_N"], r["state"]["free_NW"], r["state"]["free_SW"], r["state"]["free_W"]): r["action"]
            for r in json.loads(policy.stdout)["policy"]}  # fmt: skip
    assert rows[(False, True, False, True)] == "overtaking"  # FTFT, Table 1

    run = installed.ego_sim("run", "--config", "FTFT", "--perception", "ground_truth", "--duration", "2")
    assert run.returncode == 0, run.stderr
    assert "ideal action   overtaking" in run.stdout
    assert "ended by       duration" in run.stdout
    assert not any(installed.elsewhere.iterdir())  # it wrote nothing where it was run
    assert not installed.cache.exists()  # and used the package's own net as it is


def test_a_rebuilt_net_goes_to_the_cache_not_into_the_package(installed: Installed) -> None:
    packaged = installed.site_packages / "ego_sim" / "_data" / "sumo_net" / "road.net.xml"
    before = (packaged.read_bytes(), packaged.stat().st_mtime_ns)
    cache = installed.cache.with_name("net-cache")
    done = installed.ego_sim("net", "--force", cache=cache)
    assert done.returncode == 0, done.stderr
    cached = cache / "ego-sim" / "sumo_net"
    assert f"wrote {cached / 'road.net.xml'}" in done.stdout
    assert f"wrote {cached / 'road_3lanes.net.xml'}" in done.stdout  # both roads
    sources = {"road.nod.xml", "road.edg.xml", "road_3lanes.edg.xml", "vtypes.add.xml"}
    assert {p.name for p in cached.iterdir()} == sources | {"road.net.xml", "road_3lanes.net.xml"}
    assert (packaged.read_bytes(), packaged.stat().st_mtime_ns) == before
