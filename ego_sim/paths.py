"""Where the project's data files are.

The package runs from a checkout (an editable install); data folders sit at
the repository's top level beside ``ego_sim/``.
"""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
SUMO_NET_DIR = REPO_ROOT / "sumo_net"
RULES_DIR = REPO_ROOT / "rules"
CAMPAIGNS_DIR = REPO_ROOT / "campaigns"
REPORTS_DIR = REPO_ROOT / "reports"
DEFAULT_RULES = RULES_DIR / "driving.pl"
