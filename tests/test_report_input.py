"""``ego-sim report`` on folders it cannot trust: written by an earlier version (an episodes.csv and
no store), cut, foreign, binary or crafted. Bad input is refused with one line and exit 2 and the
folder is left as it was; a value from data never names a file outside the folder, and never
reaches the terminal with its control characters.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import pytest

from ego_sim import cli
from ego_sim.campaign.worker import Row, columns, failed_row, result_row
from ego_sim.result import EpisodeResult
from ego_sim.spec import EpisodeSpec


def result(i: int, band: str = "slow") -> Row:
    return result_row(
        EpisodeResult(
            kind="paper", seed=100 + i, config="FTFT", band=band, density_veh_per_km_per_lane=0.0,
            perception="sensors", ideal_action="overtaking", chosen_action="overtaking", correct=True,
            sim_time_s=3.0, wall_time_s=0.5, distance_m=20.0,
            labels={"campaign": "t", "episode_id": f"FTFT-{band}-r{i:02d}", "repetition": str(i)},
        )
    )  # fmt: skip


def legacy_folder(folder: Path, rows: list[Row]) -> Path:
    """A folder as earlier versions wrote it: episodes.csv (csv's \\r\\n line ends), policy.json. Returns the CSV."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "episodes.csv"
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=columns(), restval="", extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    policy = {"rules": "driving.pl", "fluents": ["free_N"], "actions": ["overtaking"], "rows": []}
    (folder / "policy.json").write_text(json.dumps(policy))
    return path


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _lines(path: Path) -> list[bytes]:
    return path.read_bytes().splitlines(keepends=True)


def _set(folder: Path, row: int, **values: str) -> None:
    """Set cells of one row of ``folder``'s episodes.csv (0 = the first row after the header)."""
    path = folder / "episodes.csv"
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    rows[row] |= values
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


BAD: dict[str, Callable[[Path], None]] = {
    "binary": lambda d: (d / "episodes.csv").write_bytes(bytes(range(256)) * 8),
    "not UTF-8": lambda d: (d / "episodes.csv").write_bytes(b"episode_id,status\n\xff\xfe,ok\n"),
    "empty": lambda d: (d / "episodes.csv").write_bytes(b""),
    "a header only": lambda d: (d / "episodes.csv").write_bytes(_lines(d / "episodes.csv")[0]),
    "foreign": lambda d: (d / "episodes.csv").write_text("band,episodes,ok\nslow,16,16\nfast,16,15\n"),
    "cut last line": lambda d: (d / "episodes.csv").write_bytes((d / "episodes.csv").read_bytes()[:-40]),
    "cut line inside": lambda d: (d / "episodes.csv").write_bytes(
        b"".join(_lines(d / "episodes.csv")[:2]) + _lines(d / "episodes.csv")[2][:50] + b"\n"
    ),
    "a row twice": lambda d: (d / "episodes.csv").write_bytes(
        (d / "episodes.csv").read_bytes() + _lines(d / "episodes.csv")[1]
    ),
    "an unknown status": lambda d: (d / "episodes.csv").write_bytes(
        (d / "episodes.csv").read_bytes().replace(b",ok,", b",okay,", 1)
    ),
    "a band with an escape": lambda d: (d / "episodes.csv").write_bytes(
        (d / "episodes.csv").read_bytes().replace(b",slow,", b",\x1b[31mslow,", 1)
    ),
    "a number that is text": lambda d: _set(d, 0, sim_time_s="three"),
    "a number no episode gives": lambda d: _set(d, 1, distance_m="1e308"),
    "a negative count": lambda d: _set(d, 0, decisions="-2"),
    "a count that is not whole": lambda d: _set(d, 2, hard_brakes="1.5"),
    "more agreeing than decisions": lambda d: _set(d, 1, decisions="3", decisions_agreeing="4"),
    "a density of zero": lambda d: _set(d, 0, kind="density", density_veh_per_km_per_lane="0"),
    "policy not JSON": lambda d: (d / "policy.json").write_text('{"rows": ['),
    "policy not UTF-8": lambda d: (d / "policy.json").write_bytes(b'{"rules": "\xff"}'),
    "policy rows not a list": lambda d: (d / "policy.json").write_text('{"rows": 5}'),
    "policy row not an object": lambda d: (d / "policy.json").write_text('{"rows": [7]}'),
    "policy state not an object": lambda d: (d / "policy.json").write_text('{"rows": [{"state": 3, "action": "x"}]}'),
    "policy fluents not names": lambda d: (d / "policy.json").write_text('{"fluents": 4, "rows": [{"state": {}}]}'),
    "campaign.json not an object": lambda d: (d / "campaign.json").write_text("[1, 2]"),
    "a store that is not one": lambda d: (d / "campaign.sqlite").write_bytes(b"SQLite format 2\0" + bytes(200)),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_refused_with_one_line_and_nothing_rewritten(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "folder"
    legacy_folder(folder, [result(0), result(1), result(2, "fast")])
    BAD[case](folder)
    before = snapshot(folder)
    assert cli.main(["report", str(folder)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"ego-sim report: {folder}/"), lines[0]
    assert "\x1b" not in captured.err
    assert captured.out == ""
    assert snapshot(folder) == before  # no table, no report.html, nothing rewritten


def test_a_bad_line_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "folder"
    path = legacy_folder(folder, [result(0), result(1), result(2)])
    path.write_bytes(path.read_bytes() + _lines(path)[2])
    assert cli.main(["report", str(folder)]) == 2
    assert f"{path}:5: episode 'FTFT-slow-r01' is there twice (first on line 3)" in capsys.readouterr().err


def test_a_band_from_data_never_names_a_file_outside_the_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "campaigns" / "crafted"
    crafted = dict(result(1), band="x/../../../escaped")
    legacy_folder(folder, [result(0), crafted])
    (folder / "confusion_x").mkdir()  # the crafted band climbs out of the folder through it
    before = snapshot(tmp_path)
    assert cli.main(["report", str(folder)]) == 2
    assert "band 'x/../../../escaped' is not a band name" in capsys.readouterr().err
    assert snapshot(tmp_path) == before  # nothing written, inside the folder or outside it
    assert not list(tmp_path.rglob("escaped*"))


def test_control_characters_from_data_are_escaped_on_the_terminal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    labels = (("campaign", "t"), ("episode_id", "FTFT-slow-\x1b]0;pwned\x07"), ("repetition", "9"))
    failed = failed_row(EpisodeSpec(config="FTFT", band="slow", labels=labels), "boom \x1b[2J\x1b[31mred\u202e")
    folder = tmp_path / "folder"
    legacy_folder(folder, [result(0), failed])
    assert cli.main(["report", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "1 episodes failed" in out
    assert not any(c in out for c in "\x1b\x07\r\u202e")
    assert "FTFT-slow-\\x1b]0;pwned\\x07: boom \\x1b[2J\\x1b[31mred\\u202e" in out


@pytest.mark.parametrize("value", ["nan", "-inf", "0", "-5", "1e-320", "1e-300", "-1e11"])
@pytest.mark.parametrize("kind", ["paper", "density"])
def test_odd_numbers_are_shown_not_a_traceback(kind: str, value: str, tmp_path: Path) -> None:
    identity = {"episode_id", "status", "kind", "band", "density_veh_per_km_per_lane"}
    rows = [dict(result(i), kind=kind, density_veh_per_km_per_lane="1e11" if i else "5") for i in range(3)]
    numbers = [f.name for f in dataclasses.fields(EpisodeResult) if f.type in ("float", "float | None")]
    rows[1] |= {c: value for c in numbers if c not in identity}
    legacy_folder(tmp_path, rows)
    assert cli.main(["report", str(tmp_path)]) == 0
    assert (tmp_path / "report.html").is_file()
