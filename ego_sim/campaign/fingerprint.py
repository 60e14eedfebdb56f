"""A campaign folder's fingerprint: what determines its episodes (the spec's episode-determining
fields, the content hashes of the rules file and of the road). A campaign resumes into a folder
only when the fingerprints are equal (:class:`ego_sim.campaign.store.CampaignStore`).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ego_sim.campaign.csvfile import brief


@dataclass(frozen=True, slots=True)
class Fingerprint:
    """What determines a folder's episodes; equal fingerprints give equal rows.

    Attributes:
        spec: the spec's episode-determining fields, nested tables flattened to dotted keys
            (JSON values).
        rules_sha256: content hash of the rules file(s).
        road_sha256: content hash of the road (the files in ``sumo_net/``).
    """

    spec: dict[str, Any]
    rules_sha256: str
    road_sha256: str

    @property
    def spec_sha256(self) -> str:
        return hashlib.sha256(json.dumps(self.spec, sort_keys=True).encode()).hexdigest()

    def to_json(self) -> str:
        return json.dumps(
            {"spec": self.spec, "rules_sha256": self.rules_sha256, "road_sha256": self.road_sha256}, sort_keys=True
        )

    @classmethod
    def from_json(cls, text: str) -> Fingerprint:
        data = json.loads(text)
        return cls(
            spec=dict(data["spec"]), rules_sha256=str(data["rules_sha256"]), road_sha256=str(data["road_sha256"])
        )

    def differences(self, stored: Fingerprint) -> list[str]:
        """What differs from ``stored`` (the folder's), in words: ``duration_s 3.0 there, 6.0 now``."""
        out = []
        for key in sorted(set(self.spec) | set(stored.spec)):
            old, new = stored.spec.get(key, "(absent)"), self.spec.get(key, "(absent)")
            if old != new:
                out.append(f"{key} {brief(old)} there, {brief(new)} now")
        if self.rules_sha256 != stored.rules_sha256:
            out.append("the rules file's content")
        if self.road_sha256 != stored.road_sha256:
            out.append("the road (its net, vehicle types or sources)")
        return out


def fingerprint(record: Mapping[str, Any], rules: Iterable[Path], nets: Iterable[Path]) -> Fingerprint:
    """The fingerprint of episodes made from ``record`` (episode-determining fields), the rules
    files ``rules`` and the SUMO nets ``nets``."""
    plain = json.loads(json.dumps(record, default=str))  # tuples, Paths and the like as JSON has them
    return Fingerprint(
        spec=_flatten(plain),
        rules_sha256=files_sha256(sorted(set(rules))),
        road_sha256=files_sha256(road_files(sorted(set(nets)))),
    )


def _flatten(record: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in record.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def road_files(nets: Iterable[Path]) -> tuple[Path, ...]:
    """Every file the roads of ``nets`` are read from: each net, the vehicle types beside it, and the
    plain-XML sources a stale net is rebuilt from (where there are any)."""
    from ego_sim.traffic.net import EDGE_FILE, NODE_FILE, VTYPE_FILE

    return tuple(
        f for net in nets for f in (net.parent / NODE_FILE, net.parent / EDGE_FILE, net, net.parent / VTYPE_FILE)
    )


def files_sha256(files: Iterable[Path]) -> str:
    """One hash over the names and contents of ``files`` (a missing file hashes as missing)."""
    digest = hashlib.sha256()
    for path in files:
        try:
            data = path.read_bytes()
        except OSError:
            data = b"(missing)"
        digest.update(f"{path.name}\0{len(data)}\0".encode())
        digest.update(data)
    return digest.hexdigest()
