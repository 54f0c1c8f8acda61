"""The uploaded fence is enabled before a mission starts: `upload` sets FENCE_TYPE, FENCE_ACTION
and FENCE_MARGIN from the .plan, `start-mission` sets FENCE_ENABLE and reads all four back, and
refuses to start when the fence is missing or does not come back enabled (on the emulator over
real sockets, and against vehicles that do not keep the values)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.errors import LinkError
from cropduster.missionfiles import read_mission_file
from cropduster.missionfiles.fence_params import enable_fence
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import spray_drone
from cropduster_sim.world import emulator_config_for

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"


def test_upload_sets_the_fence_params_and_start_mission_enables_the_fence(demo_plan: Path, capsys) -> None:
    plan = demo_plan / "drone-1.plan"
    m = read_mission_file(plan)
    assert (m.fence_action, m.fence_margin_m) == (1, 1.5)  # RTL; half the plan's 3 m margin
    cfg = emulator_config_for(
        load_mission(DEMO), EmulatorConfig(base_port=0, speedup=20.0, boot_s=1.0, params=spray_drone())
    )
    with EmulatorThread(cfg) as th:
        ports = [p for _, p in th.addresses]
        vals = lambda k, names: th.call(lambda: [th.vehicles[k].params[n] for n in names])  # noqa: E731
        names = ("FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "FENCE_MARGIN")
        assert vals(0, names) == [0, 7, 1, 2]  # ArduCopter's defaults: off, with the circle
        assert main(["upload", str(plan), "--vehicle", f"tcp:127.0.0.1:{ports[0]}"]) == 0
        assert vals(0, names) == [0, 5, 1, 1.5]  # altitude + polygon, no 150 m circle
        assert main(["start-mission", "--vehicle", f"tcp:127.0.0.1:{ports[0]}"]) == 0
        assert vals(0, names)[0] == 1
        assert th.call(lambda: th.vehicles[0].armed and th.vehicles[0].fence.enabled())
        # a .waypoints upload carries no fence: start-mission refuses, unless told
        assert (
            main(["upload", str(demo_plan / "drone-2.waypoints"), "--vehicle", f"tcp:127.0.0.1:{ports[1]}"])
            == 0
        )
        capsys.readouterr()
        assert main(["start-mission", "--vehicle", f"tcp:127.0.0.1:{ports[1]}"]) == 2
        err = capsys.readouterr().err.strip()
        assert "no fence on the vehicle" in err and len(err.splitlines()) == 1, err
        assert not th.call(lambda: th.vehicles[1].armed)
        assert main(["start-mission", "--vehicle", f"tcp:127.0.0.1:{ports[1]}", "--no-fence"]) == 0
        assert th.call(lambda: th.vehicles[1].armed)


class Keeps:
    """A MissionLink stand-in whose parameters keep only what ``keep`` lets through."""

    where = "stub"

    def __init__(self, **keep: float) -> None:
        self.values = {"FENCE_ENABLE": 0.0, "FENCE_TYPE": 5.0, "FENCE_ACTION": 1.0, "FENCE_MARGIN": 2.0}
        self.keep = keep

    def set_param(self, name: str, value: float, ptype: int = 0) -> float:
        self.values[name] = self.keep.get(name, value)
        return self.values[name]

    def params(self, names: tuple[str, ...]) -> dict[str, float]:
        return {n: self.values[n] for n in names}


@pytest.mark.parametrize(
    ("keep", "message"),
    [
        ({"FENCE_ENABLE": 0.0}, "FENCE_ENABLE = 0 after setting it to 1"),
    ],
)
def test_a_fence_that_does_not_come_back_enabled_refuses_the_start(keep, message) -> None:
    with pytest.raises(LinkError, match=message):
        enable_fence(Keeps(**keep))


def test_a_fence_without_polygon_or_action_refuses_the_start() -> None:
    link = Keeps()
    link.values["FENCE_TYPE"] = 3.0  # altitude and circle only: the mission's polygon is off
    with pytest.raises(LinkError, match="FENCE_TYPE = 3: the polygon fence is off"):
        enable_fence(link)
    link = Keeps()
    link.values["FENCE_ACTION"] = 0.0  # report only
    with pytest.raises(LinkError, match="FENCE_ACTION = 0"):
        enable_fence(link)
    assert enable_fence(Keeps())["FENCE_ENABLE"] == 1
