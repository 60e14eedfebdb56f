"""Run a campaign: expand the spec, run the episodes on an executor, write the CSVs and the report.

Files in the output folder::

    campaign.sqlite    the store: every finished episode and what produced it (ego_sim.campaign.store)
    campaign.lock      locked while a campaign (or report) writes the folder
    spec.toml          the spec as given (a copy, for the record)
    campaign.json      the resolved spec (name, kind, perception, ...) for the report
    policy.json        the policy solved once from the spec's rules file, with its Q-values
    episodes.csv       one row per episode, exported from the store
    confusion_<band>.csv, bands.csv, crashes.csv, scenarios.csv      paper campaigns
    density_summary.csv                                              density campaigns
    agreement.csv, disagreement_causes.csv, safety.csv, worst_episodes.csv
    sweep_<field>.csv                                                swept episode parameters
    policies.csv, policies_by_scenario.csv                           campaigns comparing policies
    states.csv                                                       state campaigns (per lane, state, band)
    report.html        the self-contained report

Every check (the folder's lock, its episodes, the spec, rules and road they were run with, the
rules file's policy) passes before the first of these files is written.
"""

from __future__ import annotations

import hashlib
import importlib
import itertools
import json
import logging
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, TextIO

from ego_sim.campaign.executors import Executor
from ego_sim.campaign.fingerprint import Fingerprint, fingerprint
from ego_sim.campaign.outputs import film_failures, sumo_outputs, videos_up_front
from ego_sim.campaign.spec import CELL, CampaignSpec, expand, label
from ego_sim.campaign.store import CampaignStore, stored_rows
from ego_sim.policy import Limits
from ego_sim.provenance import provenance
from ego_sim.rulebook import Rulebook
from ego_sim.spec import BUILTIN_POLICIES, EpisodeSpec, campaign_fields, road_net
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
    """Run ``episodes`` (each labelled with an ``episode_id``) into ``out_dir``'s store and ``episodes.csv``.

    With ``resume`` only episodes missing from the store run (and, with ``retry_failed``, those
    recorded as failed); the folder must hold these same episodes. ``episodes.csv`` ends sorted
    in the order of ``episodes``.
    """
    with CampaignStore.open(out_dir, episodes_fingerprint(episodes), resume=resume, overwrite=overwrite) as store:
        store.start(retry_failed=retry_failed)
        return _run(store, episodes, executor, progress=progress, title=title)


def _run(
    store: CampaignStore, episodes: Sequence[EpisodeSpec], executor: Executor, *, progress: TextIO | None, title: str
) -> RunStats:
    start = time.monotonic()
    position = {label(e, "episode_id"): i for i, e in enumerate(episodes)}
    have = store.ids()
    todo = [e for e in episodes if label(e, "episode_id") not in have]
    bar = Progress(len(todo), progress, title=title)
    failed = 0
    try:
        bar.start_line()
        for index, row in executor.run(todo):
            episode = str(row.setdefault("episode_id", label(todo[index], "episode_id")))
            store.add(position.get(episode, len(position)), row)
            ok = row.get("status") == "ok"
            failed += 0 if ok else 1
            bar.update(ok)
    finally:
        bar.close()
    return RunStats(
        total=len(episodes),
        skipped=len(episodes) - len(todo),
        ran=len(todo),
        failed=failed,
        wall_time_s=time.monotonic() - start,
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


# Fields of a spec record that do not change what its episodes do: free text, where the spec
# file, the rules file and the road's net are (their contents are hashed instead), a count
# derived from the others, how long a worker waits for an episode, and which SUMO outputs and
# videos are kept.
NOT_DETERMINING: frozenset[str] = frozenset(
    {"description", "spec_file", "path", "rules", "net", "episodes", "episode_timeout_s", "sumo_output", "video"}
)


def determining_record(spec: CampaignSpec) -> dict[str, Any]:
    """The spec's canonical episode-determining content: its record without the fields above, at any depth."""
    return _without(spec_record(spec), NOT_DETERMINING)


def _without(value: Any, keys: frozenset[str]) -> Any:
    if isinstance(value, dict):
        return {k: _without(v, keys) for k, v in value.items() if k not in keys}
    if isinstance(value, list | tuple):
        return [_without(v, keys) for v in value]
    return value


def policy_files(spec: CampaignSpec) -> list[Path]:
    """Every file the campaign's models are read from: its rules (each file of LANE=FILE pairs), the
    policies and references given as files (not the built-in policies), and their vocabularies (given,
    or beside a rules file), each once."""
    from ego_sim.episode import rules_by_lane

    rules = [f for r in spec.values("rules") for f in rules_by_lane(r).values()]
    files = [*rules, *(Path(f) for f in (*spec.values("policy"), *spec.values("reference")) if f)]
    files = [f for f in files if str(f) not in BUILTIN_POLICIES]
    vocabularies = [Path(v) for v in spec.values("vocabulary") if v is not None]
    vocabularies += [f.with_suffix(".toml") for f in files if f.with_suffix(".toml").exists()]
    return list(dict.fromkeys([*files, *vocabularies]))


def campaign_fingerprint(spec: CampaignSpec) -> Fingerprint:
    """What a resume of ``spec`` must find in the folder: its determining fields, its rules files, the road."""
    return fingerprint(determining_record(spec), policy_files(spec), spec.values("net"))


# Fields of an episode that say where it writes, not what it does, and the files hashed instead.
_EPISODE_OUTPUTS = ("trace_path", "sumo_output_dir", "video_path", "rules", "net")


def episodes_fingerprint(episodes: Sequence[EpisodeSpec]) -> Fingerprint:
    """The fingerprint of episodes run without a campaign spec: every episode's own fields, hashed."""
    from ego_sim.episode import rules_by_lane

    records = [{k: v for k, v in asdict(e).items() if k not in _EPISODE_OUTPUTS} for e in episodes]
    text = json.dumps(records, sort_keys=True, default=str)
    return fingerprint(
        {"episodes": len(records), "episodes_sha256": hashlib.sha256(text.encode()).hexdigest()},
        [f for e in episodes for f in rules_by_lane(e.rules).values()],
        [e.net for e in episodes],
    )


def solve_models(spec: CampaignSpec, limits: Limits) -> list[Rulebook]:
    """Solve, under ``limits`` in child processes, the models of every combination of the campaign's
    rules files (``rules``, or ``policy`` when that is a rules file), references, vocabularies, roads and
    discounts, each refused unless the simulator can drive it
    (:func:`ego_sim.episode.rulebook_of`)."""
    from ego_sim.episode import reference_rulebook, rulebook_of

    out, references = [], []
    for rules, policy, reference, vocabulary, lanes, gamma in itertools.product(
        spec.values("rules"), spec.values("policy"), spec.values("reference"), spec.values("vocabulary"),
        spec.values("lanes"), spec.values("gamma"),
    ):  # fmt: skip
        episode = replace(
            spec.template, rules=rules, policy=policy, reference=reference, vocabulary=vocabulary, lanes=lanes,
            gamma=gamma,
        )  # fmt: skip
        out.append(rulebook_of(episode, limits))
        references.append(reference_rulebook(episode, limits))
    return out


def policy_json(book: Rulebook | Path) -> str:
    """The text of ``policy.json`` (the report's policy tables): every rules file's policy of ``book``,
    the first model's at the top level, as a one-file campaign has it, and every model under ``models``
    with the lanes it decides in. A rules file alone is solved here (two-lane road, default limits)."""
    if not isinstance(book, Rulebook):
        from ego_sim import rulebook

        book = rulebook.load({None: Path(book)}, 2, limits=Limits())
    records = []
    for model in book.distinct():
        policy = model.policy
        records.append(
            {
                "rules": str(model.rules),
                "vocabulary": model.vocabulary.name,
                "lanes": [k for k, m in enumerate(book.models) if m is model],
                "gamma": policy.gamma,
                "fluents": list(policy.fluents),
                "actions": list(policy.actions),
                "manoeuvres": dict(model.vocabulary.actions),
                "rows": policy.rows(),
            }
        )
    record = {**records[0], "models": records}
    return json.dumps(record, indent=1, sort_keys=True, default=str) + "\n"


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

    ``limits`` bound the up-front solve of the rules file (default: ``Limits()``). The folder
    stays locked from the first check to the report.
    """
    episodes, executor = sumo_outputs(expand(spec), executor, spec.sumo_output, out_dir)
    episodes = videos_up_front(episodes, spec.video, out_dir)
    limits = limits if limits is not None else Limits()
    # Local workers start up (imports) while the models are solved; a failed solve stops them again.
    start_workers = getattr(executor, "start_workers", None)
    if start_workers is not None:
        start_workers(len(episodes))
    try:
        return _campaign(spec, out_dir, executor, episodes, resume, retry_failed, overwrite, progress, limits)
    finally:
        stop_workers = getattr(executor, "stop_workers", None)
        if stop_workers is not None:
            stop_workers()


def _campaign(
    spec: CampaignSpec,
    out_dir: Path,
    executor: Executor,
    episodes: Sequence[EpisodeSpec],
    resume: bool,
    retry_failed: bool,
    overwrite: bool,
    progress: TextIO | None,
    limits: Limits,
) -> CampaignOutcome:
    with CampaignStore.open(out_dir, campaign_fingerprint(spec), resume=resume, overwrite=overwrite) as store:
        # Solve first, under the limits and on resume too, every rules file and discount of the campaign: one
        # the solver rejects, one that outgrows the limits or one the simulator cannot drive stops the campaign
        # before any episode runs and before the folder is written; a local executor's workers get them solved. The
        # report shows the first one's policy (a resume keeps the one stored with its episodes).
        books = solve_models(spec, limits)
        policy = store.stored_policy() or policy_json(books[0])
        try:
            source = spec.path.read_text(encoding="utf-8")
        except OSError:
            source = ""
        # The first model's rules file (of LANE=FILE pairs, the first lane's) and the net of the template's road.
        first = books[0].distinct()[0].rules
        record = {**spec_record(spec), "provenance": provenance(rules=first, road=road_net(spec.template))}
        store.start(
            campaign=json.dumps(record, indent=1) + "\n",
            spec_toml=source,
            policy=policy,
            retry_failed=retry_failed,
        )
        # The report's modules (pandas: about 0.3 s) are imported while the workers run, not after them; only
        # now, as the solve above forks a child (a fork while a thread imports could hang the child).
        importing = threading.Thread(target=importlib.import_module, args=("ego_sim.report.build",), daemon=True)
        importing.start()
        stats = _run(store, episodes, executor, progress=progress, title=f"{spec.name} ({executor.name})")
        store.finish()
        if spec.video == "failures":
            film_failures(episodes, {r["episode_id"]: r for r in stored_rows(out_dir)}, executor, out_dir)
        importing.join()
        from ego_sim.report.build import build_report

        built = build_report(out_dir, export=False)
    return CampaignOutcome(out_dir=out_dir, stats=stats, report=built.report, summary=built.summary)
