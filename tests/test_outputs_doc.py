"""docs/outputs.md documents every column of episodes.csv, of the trace and every key of ``run --json``."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ego_sim.campaign.worker import columns, result_row
from ego_sim.paths import REPO_ROOT
from ego_sim.record import DECISION_HEADER, TRACE_HEADER, TRACE_SENSOR_HEADER
from ego_sim.result import EpisodeResult
from ego_sim.run_command import JSON_ONLY, summary_json
from ego_sim.spec import EpisodeSpec

DOC = REPO_ROOT / "docs" / "outputs.md"


def _section(title: str) -> str:
    text = DOC.read_text(encoding="utf-8")
    parts = re.split(r"^## ", text, flags=re.M)
    (section,) = [p for p in parts if p.startswith(title)]
    return section


def _documented(title: str) -> set[str]:
    """The names in the first cell of the section's table rows."""
    return set(re.findall(r"^\| `([^`]+)` \|", _section(title), flags=re.M))


def _json_keys() -> list[str]:
    return list(summary_json(EpisodeResult.of(EpisodeSpec())))


@pytest.mark.parametrize(
    ("title", "names"),
    [
        ("episodes.csv", columns()),
        ("The trace", [*TRACE_HEADER, *TRACE_SENSOR_HEADER]),
        ("The decision trace", DECISION_HEADER),
        ("`ego-sim run --json`", _json_keys()),
    ],
)
def test_every_output_column_has_an_entry(title: str, names: list[str]) -> None:
    documented = _documented(title)
    missing = [n for n in names if n not in documented]
    assert not missing, f"docs/outputs.md, section {title!r}: no entry for {missing}"
    extra = documented - set(names)
    assert not extra, f"docs/outputs.md, section {title!r}: entries for columns that do not exist: {sorted(extra)}"


def test_json_keys_are_the_csv_names() -> None:
    csv_columns = set(columns())
    assert [k for k in _json_keys() if k not in csv_columns] == []
    assert set(JSON_ONLY) <= set(_json_keys())


def test_paper_rows_leave_the_density_empty() -> None:
    row = result_row(EpisodeResult.of(EpisodeSpec(config="FTFT")))
    assert row["density_veh_per_km_per_lane"] is None  # written as an empty cell
    assert summary_json(EpisodeResult.of(EpisodeSpec(config="FTFT")))["density_veh_per_km_per_lane"] is None
    density = EpisodeResult.of(EpisodeSpec(kind="density", config=None, density_veh_per_km_per_lane=30))
    assert density.density_veh_per_km_per_lane == 30.0


def test_the_readme_links_the_outputs_doc() -> None:
    assert "docs/outputs.md" in (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    text = DOC.read_text(encoding="utf-8")
    assert "front bumper" in text
    assert "`ego.shadow`" in text
    assert Path(DOC).is_file()
