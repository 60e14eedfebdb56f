"""A run's output directory: SUMO's FCD and collision output, and the ``.sumocfg`` that replays them.

``sumo-gui -c replay.sumocfg`` in that directory replays the run (SUMO's
``fcd-replay`` device drives every recorded vehicle, the ego twin included,
along its recorded trajectory).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import libsumo

from ego_sim.traffic.net import VTYPE_FILE

FCD_FILE = "fcd.xml"
COLLISION_FILE = "collisions.xml"
REPLAY_FILE = "replay.sumocfg"
DERIVED_TYPES_FILE = "derived_types.add.xml"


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
        return ["--fcd-output", str(self.dir / FCD_FILE), "--collision-output", str(self.dir / COLLISION_FILE)]

    def start(self) -> None:
        """Once SUMO runs: copy the inputs and write a replay configuration (without an end yet)."""
        out = self.dir
        shutil.copyfile(self._net_path, out / self._net_path.name)
        shutil.copyfile(self._vtypes_path, out / VTYPE_FILE)
        (out / DERIVED_TYPES_FILE).write_text('<?xml version="1.0" encoding="UTF-8"?>\n<additional/>\n')
        self._write_config(end_s=None)

    def finish(self, end_s: float) -> None:
        """Before SUMO closes: the types SUMO made during the run, and the replay's end time [s]."""
        self._write_derived_types()
        self._write_config(end_s=end_s)

    def _write_derived_types(self) -> None:
        """Write the private types SUMO made ("ego@ego" when the twin's size differs from its type)."""
        vt = libsumo.vehicletype
        lines = []
        for tid in vt.getIDList():
            if "@" not in tid:
                continue
            lines.append(
                f'    <vType id="{tid}" vClass="{vt.getVehicleClass(tid)}" length="{vt.getLength(tid)!r}" '
                f'width="{vt.getWidth(tid)!r}" height="{vt.getHeight(tid)!r}" minGap="{vt.getMinGap(tid)!r}"/>'
            )
        body = "\n".join(lines)
        (self.dir / DERIVED_TYPES_FILE).write_text(
            f'<?xml version="1.0" encoding="UTF-8"?>\n<additional>\n{body}\n</additional>\n', encoding="utf-8"
        )

    def _write_config(self, *, end_s: float | None) -> None:
        end = "" if end_s is None else f'\n        <end value="{end_s!r}"/>'
        (self.dir / REPLAY_FILE).write_text(
            f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- Replays an ego-sim run: sumo-gui -c {REPLAY_FILE} (in this folder).
     SUMO's fcd-replay device moves every vehicle of {FCD_FILE} along its recorded
     trajectory: the ego twin ("ego") and its stand-in on a lane it overlaps ("ego.shadow")
     included. Recorded with seed {self._seed}. -->
<configuration>
    <input>
        <net-file value="{self._net_path.name}"/>
        <additional-files value="{VTYPE_FILE},{DERIVED_TYPES_FILE}"/>
    </input>
    <time>
        <begin value="0"/>{end}
        <step-length value="{self._dt!r}"/>
    </time>
    <processing>
        <collision.action value="warn"/>
        <collision.mingap-factor value="0"/>
        <time-to-teleport value="-1"/>
        <lanechange.duration value="{self._lane_change_duration_s!r}"/>
    </processing>
    <fcd_replay_device>
        <device.fcd-replay.files value="{FCD_FILE}"/>
    </fcd_replay_device>
    <report>
        <no-step-log value="true"/>
        <xml-validation value="never"/>
    </report>
</configuration>
""",
            encoding="utf-8",
        )
