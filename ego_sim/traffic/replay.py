"""A run's output directory: SUMO's FCD and collision output, and the ``.sumocfg`` that replays them.

``sumo -c DIR/replay.sumocfg`` (or ``sumo-gui``) replays the run. How, and why
so (facts of SUMO 1.28, its ``fcd-replay`` device and options):

* The replay drives every recorded vehicle along its recorded trajectory
  rather than letting SUMO's models drive the cars again: the ego twin was
  moved by MuJoCo, not by SUMO, so a re-simulation (from ``--vehroute-output``
  routes or a ``--save-state`` snapshot) would need the twin's trajectory
  anyway and would drift from the run at the first step a car's decision
  differs. ``--device.fcd-replay.files fcd.xml`` builds one vehicle per id of
  the FCD: it departs at its first record's time, on its lane, at its lane
  position (``pos``: the front bumper), and every later step it is moved to
  its record (``moveToXY`` with the lane given, speed mode 0, the recorded
  speed). A vehicle whose records end drives on at its last speed (a car at
  the road's end then arrives, as in the run). The speed SUMO reports in a
  vehicle's first step is its default depart speed, not the recorded one.
* SUMO inserts such a vehicle only if its insertion checks pass (room to
  the leader and follower at its speed); in dense traffic most recorded
  positions fail them, and a vehicle that waits holds up the ones behind it
  on the lane: a replay of 30 s at 100 veh/km/lane showed 252 of its 614
  vehicles. A vehicle inserted a step late also runs a step behind its
  record: the ego then ran into its own shadow. ``insertion-checks none``
  (the default of every vehicle's ``insertionChecks``) inserts each one
  where and when it was.
* The twin's shadow (see :mod:`~ego_sim.traffic.twin`) overlaps the twin by
  design and is no body; it is not in the FCD (its type has
  ``has.fcd.device=false``), so the replay does not build it and reports only
  collisions of real vehicles. (Leaving it in the FCD and unequipping it in
  the replay instead crashes SUMO 1.28: the device deletes the vehicle it
  does not equip and later reads it.) ``collisions.xml`` is SUMO's record of
  the run and does name the shadow (type ``ego.shadow``) when a car overlaps
  it; the bridge ignores those.
* SUMO writes outputs with ``--precision`` digits after the point (default
  2, which also shortens time stamps); every run writes :data:`FCD_PRECISION`,
  so that replayed positions, and the step a car at the road's end arrives,
  are the run's and not a rounding's.
* FCD time ``t`` is the state after the step that began at ``t``
  (libsumo's ``simulation.getTime()`` says ``t`` + one step then); for the
  twin it is the ego pose of the trace row at ``t``.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from xml.sax.saxutils import quoteattr

import libsumo

from ego_sim.traffic.conventions import SHADOW_TYPE, processing_options
from ego_sim.traffic.net import VTYPE_FILE

FCD_FILE = "fcd.xml"
COLLISION_FILE = "collisions.xml"
REPLAY_FILE = "replay.sumocfg"
DERIVED_TYPES_FILE = "derived_types.add.xml"

FCD_PRECISION = 6
"""Digits after the point in the run's output files (SUMO's ``--precision``; 1 um)."""


class SumoOutput:
    """The output directory of one SUMO run and the files in it.

    Args:
        out_dir: the directory (created if missing).
        net_path, vtypes_path: the run's net and vehicle types (copied there).
        seed, step_length_s, lane_change_duration_s: the run's SUMO settings,
            repeated in the replay configuration.
    """

    def __init__(
        self,
        out_dir: Path,
        *,
        net_path: Path,
        vtypes_path: Path,
        seed: int,
        step_length_s: float,
        lane_change_duration_s: float,
    ) -> None:
        self.dir = Path(out_dir)
        self._net_path = net_path
        self._vtypes_path = vtypes_path
        self._seed = seed
        self._dt = step_length_s
        self._lane_change_duration_s = lane_change_duration_s

    def sumo_options(self) -> list[str]:
        """SUMO's command-line options that write the outputs here (creates the directory)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        return [
            "--fcd-output",
            str(self.dir / FCD_FILE),
            "--collision-output",
            str(self.dir / COLLISION_FILE),
        ]

    def start(self) -> None:
        """Once SUMO runs: copy the inputs and write a replay configuration (without an end yet)."""
        out = self.dir
        shutil.copyfile(self._net_path, out / self._net_path.name)
        shutil.copyfile(self._vtypes_path, out / VTYPE_FILE)
        self._write_types([])
        self._write_config(end_s=None)

    def finish(self, end_s: float) -> None:
        """Before SUMO closes: the types made during the run, and the replay's end time [s]."""
        self._write_types(_derived_types())
        self._write_config(end_s=end_s)

    def _write_types(self, lines: list[str]) -> None:
        body = "".join(f"    {line}\n" for line in lines)
        (self.dir / DERIVED_TYPES_FILE).write_text(
            f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- Vehicle types SUMO made during the run: "<type>@<vehicle>" where a vehicle's size was set. -->
<additional>
{body}</additional>
""",
            encoding="utf-8",
        )

    def _write_config(self, *, end_s: float | None) -> None:
        end = "" if end_s is None else f'\n        <end value="{end_s!r}"/>'
        processing = "".join(
            f"\n        <{name} value={quoteattr(value)}/>"
            for name, value in {**processing_options(self._lane_change_duration_s), "insertion-checks": "none"}.items()
        )
        (self.dir / REPLAY_FILE).write_text(
            f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- Replays an ego-sim run: sumo -c {REPLAY_FILE} (or sumo-gui) in this folder.
     SUMO's fcd-replay device drives every vehicle of {FCD_FILE} along its recorded trajectory,
     the ego twin ("ego") included; each is inserted at its first record, without insertion
     checks. ({FCD_FILE} leaves out the twin's stand-in on a lane it overlaps, "{SHADOW_TYPE}":
     it is no body.) Recorded with seed {self._seed}. -->
<configuration>
    <input>
        <net-file value="{self._net_path.name}"/>
        <additional-files value="{VTYPE_FILE},{DERIVED_TYPES_FILE}"/>
    </input>
    <time>
        <begin value="0"/>{end}
        <step-length value="{self._dt!r}"/>
    </time>
    <processing>{processing}
    </processing>
    <fcd_replay_device>
        <device.fcd-replay.files value="{FCD_FILE}"/>
    </fcd_replay_device>
    <random_number>
        <seed value="{self._seed}"/>
    </random_number>
    <report>
        <no-step-log value="true"/>
        <xml-validation value="never"/>
    </report>
</configuration>
""",
            encoding="utf-8",
        )


def _derived_types() -> list[str]:
    """``<vType>`` lines for the private types SUMO made during the run ("ego@ego" when the twin's size was set)."""
    vt = libsumo.vehicletype
    lines = []
    for tid in vt.getIDList():
        if "@" not in tid or tid.startswith(SHADOW_TYPE):  # the shadow is not in the FCD
            continue
        r, g, b, _ = vt.getColor(tid)
        lines.append(
            f'<vType id={quoteattr(tid)} vClass="{vt.getVehicleClass(tid)}" length="{vt.getLength(tid)!r}" '
            f'width="{vt.getWidth(tid)!r}" height="{vt.getHeight(tid)!r}" minGap="{vt.getMinGap(tid)!r}" '
            f'color="{r},{g},{b}"/>'
        )
    return lines
