"""Run a campaign: expand the spec, run the episodes on an executor, write the CSVs and the report.

Files in the output folder::

    spec.toml          the spec as given (a copy, for the record)
    campaign.json      the resolved spec (name, kind, perception, ...) for the report
    policy.json        the policy solved once from the spec's rules file, with its Q-values
    episodes.csv       one row per episode (see ego_sim.campaign.log)
    confusion_<band>.csv, bands.csv, crashes.csv      paper campaigns
    density_summary.csv                               density campaigns
    report.html        the self-contained report
"""

from __future__ import annotations

import csv
import json
import logging
import os
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TextIO

from ego_sim.campaign.executors import Executor
from ego_sim.campaign.log import EPISODES_CSV, EpisodeLog
from ego_sim.campaign.outputs import film_failures, sumo_outputs, videos_up_front
from ego_sim.campaign.spec import CELL, CampaignSpec, expand, label
from ego_sim.campaign.worker import columns
from ego_sim.errors import UserError
from ego_sim.policy import DEFAULT_GAMMA, Limits, Policy
from ego_sim.provenance import provenance
from ego_sim.spec import BUILTIN_POLICIES, EpisodeSpec, campaign_fields
from ego_sim.types import Band

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class RunStats:
    """What one run of the runner did.

    Attributes:
        total: episodes in the campaign.
        skipped: episodes already in ``episodes.csv`` (``--resume``).
        ran: episodes run now.
        failed: of those, how many failed.
        wall_time_s: wall time of this run [s].
    """

    total: int
    skipped: int
    ran: int
    failed: int
    wall_time_s: float


class Progress:
    """One line on a stream: episodes done, failed, running, elapsed and estimated time left.

    On a terminal the line is rewritten in place (``\\r``) as episodes finish and, in between,
    every ``tick_s`` seconds, so the elapsed time moves while long episodes run; otherwise a line
    is printed at most every ``every_s`` seconds (also between episodes) and at the end.
    """

    def __init__(
        self, total: int, stream: TextIO | None, *, title: str, every_s: float = 10.0, tick_s: float = 1.0
    ) -> None:
        self.total = total
        self.stream = stream
        self.title = title
        self.done = 0
        self.failed = 0
        self.start = time.monotonic()
        self.every_s = every_s
        self.tick_s = tick_s
        self._last = -1e9
        self._tty = bool(stream is not None and hasattr(stream, "isatty") and stream.isatty())
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None

    def update(self, ok: bool) -> None:
        with self._lock:
            self.done += 1
            self.failed += 0 if ok else 1
            self._show(final=self.done == self.total)
        log.info("%d/%d episodes done (%d failed)", self.done, self.total, self.failed)

    def _show(self, final: bool = False) -> None:
        if self.stream is None:
            return
        now = time.monotonic()
        if not self._tty and not final and now - self._last < self.every_s:
            return
        self._last = now
        elapsed = now - self.start
        eta = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
        width = 24
        filled = int(width * self.done / self.total) if self.total else width
        bar = "#" * filled + "." * (width - filled)
        text = (
            f"{self.title} [{bar}] {self.done}/{self.total} done, {self.failed} failed, "
            f"elapsed {_clock(elapsed)}, ETA {_clock(eta) if self.done else '?'}"
        )
        end = "\n" if final or not self._tty else ""
        self.stream.write(("\r" if self._tty else "") + text + end)
        self.stream.flush()

    def _tick(self) -> None:
        period_s = self.tick_s if self._tty else self.every_s
        while not self._stop.wait(period_s):
            with self._lock:
                if self.done < self.total:
                    self._show()

    def start_line(self) -> None:
        if self.stream is None or not self.total:
            return
        if self._tty:
            self._show()
        self._ticker = threading.Thread(target=self._tick, name="ego-sim progress", daemon=True)
        self._ticker.start()

    def close(self) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        if self.stream is not None and self._tty and 0 < self.done < self.total:
            self.stream.write("\n")
            self.stream.flush()


def _clock(seconds: float) -> str:
    if seconds != seconds:  # NaN
        return "?"
    s = round(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def run_episodes(
    episodes: Sequence[EpisodeSpec],
    out_dir: Path,
    executor: Executor,
    *,
    resume: bool = False,
    retry_failed: bool = False,
    overwrite: bool = False,
    progress: TextIO | None = None,
    title: str = "campaign",
) -> RunStats:
    """Run ``episodes`` (each labelled with an ``episode_id``) into ``out_dir/episodes.csv``.

    With ``resume`` only episodes missing from the CSV run (and, with ``retry_failed``,
    those recorded as failed). The file ends sorted in the order of ``episodes``.
    """
    start = time.monotonic()
    out_dir.mkdir(parents=True, exist_ok=True)
    log = EpisodeLog(out_dir / EPISODES_CSV, columns(), resume=resume, overwrite=overwrite)
    order = [label(e, "episode_id") for e in episodes]
    try:
        _check_same_campaign(log, episodes)
        if retry_failed:
            log.drop(log.ids() - log.ids(ok_only=True))
    except BaseException:
        log.close()
        raise
    have = log.ids()
    todo = [e for e in episodes if label(e, "episode_id") not in have]
    bar = Progress(len(todo), progress, title=title)
    failed = 0
    interrupted = True
    try:
        bar.start_line()
        for index, row in executor.run(todo):
            row.setdefault("episode_id", label(todo[index], "episode_id"))
            log.append(row)
            ok = row.get("status") == "ok"
            failed += 0 if ok else 1
            bar.update(ok)
        interrupted = False
    finally:
        bar.close()
        if interrupted:
            log.close()
        else:
            log.finish(order)
    return RunStats(
        total=len(episodes),
        skipped=len(episodes) - len(todo),
        ran=len(todo),
        failed=failed,
        wall_time_s=time.monotonic() - start,
    )


def _check_same_campaign(log: EpisodeLog, episodes: Sequence[EpisodeSpec]) -> None:
    """Refuse to resume into a CSV written for another spec (an id with another seed, or another campaign)."""
    seeds = {label(e, "episode_id"): str(e.seed) for e in episodes}
    names = {label(e, "campaign") for e in episodes}
    for row in log.rows:
        episode = row.get("episode_id", "")
        if row.get("campaign", "") not in names:
            raise UserError(
                f"holds episodes of campaign {row.get('campaign')!r}, not {', '.join(sorted(names))!r}",
                where=log.path,
                hint="use another --out, or --overwrite",
            )
        if episode in seeds and row.get("seed") != seeds[episode]:
            raise UserError(
                f"episode {episode} has seed {row.get('seed')} there but {seeds[episode]} in the spec; "
                "the spec changed since it was written",
                where=log.path,
                hint="use another --out, or --overwrite",
            )


def spec_record(spec: CampaignSpec) -> dict[str, object]:
    """The resolved spec as plain JSON values (``campaign.json``): the campaign's own keys, every
    episode parameter the sweep leaves alone, and the sweep (field -> its values)."""
    skip = {*dict(spec.sweep), *CELL.values()}  # the swept fields, and the other kind's cell
    template = {k: v for k, v in asdict(spec.template).items() if k in campaign_fields() and k not in skip}
    record: dict[str, object] = {
        "name": spec.name,
        "description": spec.description,
        "spec_file": str(spec.path),
        "seed": spec.seed,
        "repetitions": spec.repetitions,
        "seeds": list(spec.seeds),
        "episode_timeout_s": spec.episode_timeout_s,
        "sumo_output": spec.sumo_output,
        "video": spec.video,
        "episodes": spec.n_episodes,
        **template,
        "sweep": {k: [asdict(v) if isinstance(v, Band) else v for v in values] for k, values in spec.sweep},
    }
    return json.loads(json.dumps(record, default=str))


def solve_policy(rules: Path, limits: Limits, gamma: float = DEFAULT_GAMMA) -> Policy:
    """Solve ``rules`` with discount ``gamma`` under ``limits`` in a child process, refused unless the
    simulator can drive it (:func:`ego_sim.episode.check_policy`)."""
    from ego_sim.episode import check_policy
    from ego_sim.policy import solve

    policy = solve(rules, gamma=gamma, limits=limits)
    check_policy(policy, rules)
    return policy


def write_policy(rules: Path, out_dir: Path, policy: Policy | None = None) -> Path:
    """Write the policy solved from ``rules`` (solved here, under the default limits, if not given)
    to ``out_dir/policy.json`` (the report's policy table)."""
    if policy is None:
        policy = solve_policy(rules, Limits())
    record = {
        "rules": str(rules),
        "gamma": policy.gamma,
        "fluents": list(policy.fluents),
        "actions": list(policy.actions),
        "rows": policy.rows(),
    }
    path = out_dir / "policy.json"
    _write_text(path, json.dumps(record, indent=1, sort_keys=True, default=str) + "\n")
    return path


def _rows_by_id(path: Path) -> dict[str, dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return {row["episode_id"]: row for row in csv.DictReader(f)}


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


@dataclass(frozen=True, slots=True)
class CampaignOutcome:
    """A finished campaign: its folder, what ran, and the report."""

    out_dir: Path
    stats: RunStats
    report: Path
    summary: str


def run_campaign(
    spec: CampaignSpec,
    out_dir: Path,
    executor: Executor,
    *,
    resume: bool = False,
    retry_failed: bool = False,
    overwrite: bool = False,
    progress: TextIO | None = sys.stderr,
    limits: Limits | None = None,
) -> CampaignOutcome:
    """The whole campaign: files, policy, episodes, tables, report; returns the printed summary too.

    ``limits`` bound the up-front solve of the rules file (default: ``Limits()``)."""
    from ego_sim.report.build import build_report

    out_dir.mkdir(parents=True, exist_ok=True)
    episodes, executor = sumo_outputs(expand(spec), executor, spec.sumo_output, out_dir)
    episodes = videos_up_front(episodes, spec.video, out_dir)
    # Solve first, under the limits and on resume too, every rules file and discount of the campaign: one
    # the solver rejects, one that outgrows the limits or one the simulator cannot drive stops the campaign
    # before any episode runs; the workers then solve in-process. The report shows the first one's policy.
    limits = limits if limits is not None else Limits()
    files = [*spec.values("rules"), *(Path(f) for f in (*spec.values("policy"), *spec.values("reference")) if f)]
    files = [f for f in files if str(f) not in BUILTIN_POLICIES]
    policies = [solve_policy(r, limits, g) for r in dict.fromkeys(files) for g in spec.values("gamma")]
    if not (resume and (out_dir / "policy.json").exists()):
        write_policy(spec.values("rules")[0], out_dir, policies[0])
    try:
        source = spec.path.read_text(encoding="utf-8")
    except OSError:
        source = ""
    _write_text(out_dir / "spec.toml", source)
    record = {**spec_record(spec), "provenance": provenance(rules=spec.values("rules")[0], road=spec.template.net)}
    _write_text(out_dir / "campaign.json", json.dumps(record, indent=1) + "\n")
    stats = run_episodes(
        episodes,
        out_dir,
        executor,
        resume=resume,
        retry_failed=retry_failed,
        overwrite=overwrite,
        progress=progress,
        title=f"{spec.name} ({executor.name})",
    )
    if spec.video == "failures":
        film_failures(episodes, _rows_by_id(out_dir / "episodes.csv"), executor, out_dir)
    built = build_report(out_dir)
    return CampaignOutcome(out_dir=out_dir, stats=stats, report=built.report, summary=built.summary)
