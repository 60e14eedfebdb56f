"""The provenance record a campaign stores in campaign.json and the report prints at its top."""

from __future__ import annotations

import hashlib
import json
import re
import subprocess
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

import pytest

import ego_sim
from ego_sim import paths
from ego_sim.provenance import KEYS, provenance, sha256


def test_provenance_records_code_simulators_inputs_and_command() -> None:
    rules = paths.DEFAULT_RULES
    when = datetime(2026, 3, 1, 12, 30, 5, tzinfo=UTC)
    record = provenance(rules=rules, argv=["ego-sim", "campaign", "campaigns/smoke.toml", "--out", "a b"], now=when)
    assert tuple(record) == KEYS
    assert record["ego_sim_version"] == ego_sim.__version__
    assert record["sumo_version"] == metadata.version("libsumo")
    assert record["mujoco_version"] == metadata.version("mujoco")
    assert record["problog_version"] == metadata.version("problog")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=paths.REPO_ROOT, capture_output=True, text=True).stdout
    assert record["git_commit"] == head.strip()
    assert re.fullmatch(r"[0-9a-f]{40}", record["git_commit"] or "")
    assert record["git_dirty"] in ("yes", "no")
    assert record["rules_file"] == str(rules)
    assert record["rules_sha256"] == hashlib.sha256(rules.read_bytes()).hexdigest()
    road = paths.SUMO_NET_DIR / "road.net.xml"
    assert record["road_file"] == str(road)
    assert record["road_sha256"] == hashlib.sha256(road.read_bytes()).hexdigest()
    assert record["command_line"] == "ego-sim campaign campaigns/smoke.toml --out 'a b'"
    assert record["date"] == "2026-03-01T12:30:05+00:00"
    assert json.loads(json.dumps(record)) == record  # campaign.json holds it as it is


def test_outside_a_checkout_the_commit_is_unknown_not_someone_elses(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(paths, "REPO_ROOT", tmp_path)
    record = provenance(road=tmp_path / "missing.net.xml", argv=[])
    assert (record["git_commit"], record["git_dirty"]) == (None, None)
    assert (record["road_sha256"], record["rules_file"], record["rules_sha256"]) == (None, None, None)
    assert record["command_line"] is None
    assert datetime.fromisoformat(str(record["date"])).tzinfo is not None


def test_sha256_of_a_file(tmp_path: Path) -> None:
    f = tmp_path / "r.pl"
    f.write_bytes(b"free(n).\n")
    assert sha256(f) == hashlib.sha256(b"free(n).\n").hexdigest()
    assert sha256(tmp_path / "nope") is None
