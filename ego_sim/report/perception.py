"""Perception quality per band: how well the sensors saw what ground truth has (occupancy per
region, velocity and lane-offset errors), as a table and as the report's section.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import pandas as pd

from ego_sim.report.cells import esc
from ego_sim.report.tables import Row, bands_in, columns_frame, numbers
from ego_sim.types import CONFIG_REGIONS

PERCEPTION_REGIONS: tuple[str, ...] = tuple(f"occupancy_accuracy_{r}" for r in CONFIG_REGIONS)


def perception_table(rows: Sequence[Row]) -> pd.DataFrame:
    """Per band, over the successful episodes that ran the sensors: the mean occupancy accuracy per
    region and over all four, the worst episode's, and velocity RMSE and lane-offset RMS (mean, worst).

    Empty when no episode has perception figures (ground-truth campaigns).
    """
    columns = ["occupancy_accuracy", *PERCEPTION_REGIONS, "velocity_rmse_mps", "lane_offset_rms_m"]
    df = columns_frame(rows, ["status", "band", *columns])
    df = df[df["status"] == "ok"]
    values = df[columns].apply(numbers).assign(band=df["band"])
    values = values[values[columns].notna().any(axis=1)]
    if values.empty:
        return pd.DataFrame()
    table = values.groupby("band", sort=False).agg(
        episodes=("occupancy_accuracy", "count"),
        **{c: (c, "mean") for c in (*PERCEPTION_REGIONS, "occupancy_accuracy")},
        worst_occupancy_accuracy=("occupancy_accuracy", "min"),
        velocity_rmse_mps=("velocity_rmse_mps", "mean"),
        worst_velocity_rmse_mps=("velocity_rmse_mps", "max"),
        lane_offset_rms_m=("lane_offset_rms_m", "mean"),
        worst_lane_offset_rms_m=("lane_offset_rms_m", "max"),
    )
    return table.reindex([b for b in bands_in(rows) if b in table.index])


def section(rows: Sequence[Row]) -> str:
    table = perception_table(rows)
    if table.empty:
        return ""
    head = (
        "<tr><th class=l rowspan=2>band</th><th rowspan=2>episodes</th><th colspan=6>occupancy accuracy</th>"
        "<th colspan=2>velocity RMSE [m/s]</th><th colspan=2>lane offset RMS [m]</th></tr><tr>"
        + "".join(f"<th>{esc(c.rsplit('_', 1)[1])}</th>" for c in PERCEPTION_REGIONS)
        + "<th>all four</th><th>worst episode</th><th>mean</th><th>worst</th><th>mean</th><th>worst</th></tr>"
    )

    def accuracy(x: float) -> str:
        if math.isnan(x):
            return "<td>–</td>"
        alpha = min(0.7, 4 * (1 - x))
        return f'<td style="background:rgba(203,24,29,{alpha:.2f})">{100 * x:.1f}%</td>'

    def metres(x: float, digits: int = 3) -> str:
        return "<td>–</td>" if math.isnan(x) else f"<td>{x:.{digits}f}</td>"

    body = "".join(
        f"<tr><td class=l>{esc(band)}</td><td>{int(r['episodes'])}</td>"
        + "".join(accuracy(float(r[c])) for c in (*PERCEPTION_REGIONS, "occupancy_accuracy"))
        + accuracy(float(r["worst_occupancy_accuracy"]))
        + "".join(
            metres(float(r[c]))
            for c in ("velocity_rmse_mps", "worst_velocity_rmse_mps", "lane_offset_rms_m", "worst_lane_offset_rms_m")
        )
        + "</tr>"
        for band, r in table.iterrows()
    )
    return (
        "<h2>Perception quality</h2>"
        '<p class="muted">Means over the episodes that ran the sensors. Occupancy: the share of the policy\'s '
        "decisions at which perception saw a region as ground truth has it (N ahead, NW ahead-left, "
        "SW behind-left, W beside). Velocity RMSE: tracked against true car velocities. Lane offset RMS: "
        "the lane keeper's believed offset in its lane against the true one. Worst: the worst episode.</p>"
        f'<div class="wide"><table id="perception"><thead>{head}</thead><tbody>{body}</tbody></table></div>'
    )
