"""ego-sim: explainable driving-behavior policies from probabilistic-logic MDPs,
tested in a SUMO (traffic) + MuJoCo (ego car) co-simulation.

The Python API (see the README's "Python API")::

    solve(path, gamma=0.9)            the policy of an MDP-ProbLog program (ego_sim.policy)
    EpisodeSpec(...), run_episode()   one co-simulated episode (ego_sim.spec, ego_sim.episode)
    load_spec(path), run_campaign()   a campaign from a TOML spec, into CSV and HTML (ego_sim.campaign)

Nothing happens at import time: these names are imported on first use, and
simulators are imported where they are used.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

if TYPE_CHECKING:
    from ego_sim.campaign.runner import CampaignOutcome
    from ego_sim.campaign.spec import CampaignSpec, load_spec
    from ego_sim.episode import run_episode
    from ego_sim.policy import solve
    from ego_sim.spec import EpisodeSpec

__version__ = "0.1.0"

__all__ = ["EpisodeSpec", "__version__", "load_spec", "run_campaign", "run_episode", "solve"]

# public name -> the module that defines it, imported when the name is first used
_LAZY = {
    "solve": "ego_sim.policy",
    "EpisodeSpec": "ego_sim.spec",
    "run_episode": "ego_sim.episode",
    "load_spec": "ego_sim.campaign.spec",
}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


def run_campaign(
    spec: CampaignSpec | str | Path,
    out_dir: str | Path | None = None,
    *,
    workers: int | None = None,
    executor: str = "local",
    resume: bool = False,
    retry_failed: bool = False,
    overwrite: bool = False,
    progress: TextIO | None = sys.stderr,
) -> CampaignOutcome:
    """Run a campaign as ``ego-sim campaign`` does and return what it wrote (``outcome.summary``, ``.report``).

    Args:
        spec: a loaded :class:`~ego_sim.campaign.spec.CampaignSpec` or the path of its TOML file.
        out_dir: the output folder (default: ``reports/<spec name>/``, see :mod:`ego_sim.paths`).
        workers: worker processes (default: the cores this process may use).
        executor: ``"local"`` (worker processes) or ``"dask"`` (a local Dask cluster).
        resume, retry_failed, overwrite, progress: as in
            :func:`ego_sim.campaign.runner.run_campaign`.

    Workers are fresh interpreters that do not import the calling script, so a
    script needs no ``if __name__ == "__main__":`` guard around this call.

    Raises:
        UserError: a bad spec, a bad rules file, or an output folder of another campaign.
    """
    from ego_sim import paths
    from ego_sim.campaign import runner
    from ego_sim.campaign.command import _cores
    from ego_sim.campaign.executors import make_executor
    from ego_sim.campaign.spec import CampaignSpec, load_spec

    campaign = spec if isinstance(spec, CampaignSpec) else load_spec(spec)
    out = Path(out_dir) if out_dir is not None else paths.REPORTS_DIR / campaign.name
    pool = make_executor(
        executor, workers=_cores() if workers is None else workers, episode_timeout_s=campaign.episode_timeout_s
    )
    return runner.run_campaign(
        campaign, out, pool, resume=resume, retry_failed=retry_failed, overwrite=overwrite, progress=progress
    )
