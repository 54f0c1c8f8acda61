"""Preparing a vehicle's pump guard (cropduster.onboard.prepare) against the emulator's pieces in
one process: its FTP server over a scripts folder, its Lua host booting that folder (a reboot is
a new host), a fake vehicle on a simulated clock that runs 20x faster than the wall, and the
GuardMonitor fed with what the guard sends."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from cropduster.config import load_mission
from cropduster.onboard import SCRIPT_NAME, SCRIPT_PATH
from cropduster.onboard.config import GuardConfig, mission_guard_config
from cropduster.onboard.monitor import GuardMonitor
from cropduster.onboard.prepare import GuardError, prepare_guard
from cropduster_sim.ftp_server import FtpServer
from cropduster_sim.scripting import ScriptHost
from tests.onboard.test_onboard_ftp import Short
from tests.onboard.test_onboard_guard import FakeVehicle

ROOT = Path(__file__).resolve().parents[2]


class InProcessFtp:
    """An FtpChannel straight into an FtpServer."""

    def __init__(self, server: FtpServer) -> None:
        self.server = server
        self.replies: asyncio.Queue[bytes] = asyncio.Queue()

    def send(self, payload: bytes) -> None:
        for reply in self.server.handle(payload):
            self.replies.put_nowait(reply)

    async def receive(self, timeout_s: float) -> bytes | None:
        try:
            return await asyncio.wait_for(self.replies.get(), timeout_s)
        except TimeoutError:
            return None


class Reporting(FakeVehicle):
    """A fake vehicle whose texts and named values also reach a GuardMonitor."""

    monitor: GuardMonitor

    def send_text(self, severity: int, text: str) -> None:
        super().send_text(severity, text)
        self.monitor.on_statustext(text)

    def send_named_float(self, name: str, value: float) -> None:
        super().send_named_float(name, value)
        self.monitor.on_named_float(name, value)


class SimGuardVehicle:
    """A GuardVehicle made of the emulator's pieces; `run` moves its clock in the background."""

    def __init__(
        self, root: Path, origin, *, scripting: bool = True, server: FtpServer | None = None
    ) -> None:
        self.name = "vehicle 1"
        self.scripts = root / "scripts"
        self.scripts.mkdir(exist_ok=True)
        self.server = server or FtpServer(root)
        self.ftp = InProcessFtp(self.server)
        self.fake = Reporting(origin)
        self.fake.params["SCR_ENABLE"] = 0.0
        self.fake.armed = False
        self.monitor = GuardMonitor(clock=lambda: self.fake.t_ms / 1000.0)
        self.fake.monitor = self.monitor
        self.scripting = scripting
        self.reboots = 0
        self.param_sets: list[str] = []
        self.boot()

    def boot(self) -> None:
        self.host = ScriptHost(self.fake)
        if self.scripting:
            self.host.boot(self.scripts)

    async def run(self) -> None:
        while True:
            self.fake.advance(self.host, 20)
            await asyncio.sleep(0.001)

    def is_armed(self) -> bool:
        return self.fake.armed

    async def get_param(self, name: str) -> float | None:
        return self.fake.param_get(name)

    async def set_param(self, name: str, value: float) -> None:
        if not self.fake.param_set(name, value):
            raise RuntimeError(f"{name}: no such parameter")
        self.param_sets.append(name)

    async def reboot(self) -> None:
        self.reboots += 1
        self.fake.t_ms, self.fake.last_hb = 0, 0
        self.boot()


def prepare(v: SimGuardVehicle, cfg: GuardConfig, timeout_s: float = 5.0):
    async def go():
        clock = asyncio.create_task(v.run())
        try:
            return await prepare_guard(v, cfg, timeout_s=timeout_s)
        finally:
            clock.cancel()

    return asyncio.run(go())


@pytest.fixture(scope="module")
def demo():
    return load_mission(ROOT / "missions" / "demo-field.toml")


def test_a_fresh_vehicle_gets_the_script_a_reboot_and_its_configuration(tmp_path, demo):
    cfg = mission_guard_config(demo)
    v = SimGuardVehicle(tmp_path, demo.field.origin)
    result = prepare(v, cfg)
    assert (result.uploaded, result.rebooted, result.configured) == (True, True, True)
    assert (v.scripts / SCRIPT_NAME).read_bytes() == SCRIPT_PATH.read_bytes()
    assert v.fake.params["SCR_ENABLE"] == 1.0 and v.reboots == 1
    assert v.monitor.running(cfg.hash) and v.monitor.version == 1
    assert cfg.announcement in [t for _, _, t in v.fake.texts]

    v.param_sets.clear()
    again = prepare(v, cfg)  # the same mission: nothing is sent again
    assert (again.uploaded, again.rebooted, again.configured) == (False, False, False)
    assert v.param_sets == [] and v.reboots == 1

    changed = mission_guard_config(demo, pwm_off=1100)
    third = prepare(v, changed)  # a new configuration: parameters only
    assert (third.uploaded, third.rebooted, third.configured) == (False, False, True)
    assert v.monitor.running(changed.hash) and v.reboots == 1


def test_an_armed_vehicle_is_not_rebooted(tmp_path, demo):
    v = SimGuardVehicle(tmp_path, demo.field.origin)
    v.fake.armed = True
    with pytest.raises(GuardError, match=r"^vehicle 1: armed: cannot reboot") as err:
        prepare(v, mission_guard_config(demo), timeout_s=1.0)
    assert "\n" not in str(err.value) and v.reboots == 0


def test_a_corrupted_upload_stops_preparing(tmp_path, demo):
    v = SimGuardVehicle(tmp_path, demo.field.origin, server=Short(tmp_path, len(SCRIPT_PATH.read_bytes())))
    with pytest.raises(GuardError, match=r"^vehicle 1: guard script upload failed: .*refused"):
        prepare(v, mission_guard_config(demo), timeout_s=1.0)
    assert not (v.scripts / SCRIPT_NAME).exists() and v.reboots == 0


def test_firmware_without_scripting_is_refused_by_name(tmp_path, demo):
    v = SimGuardVehicle(tmp_path, demo.field.origin, scripting=False)
    with pytest.raises(GuardError, match=r"^vehicle 1: no pump guard runs"):
        prepare(v, mission_guard_config(demo), timeout_s=1.0)
