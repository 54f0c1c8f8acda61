"""The cropduster-sim command: ready lines, real ports, clean SIGTERM/SIGINT exit, one-line errors."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from cropduster_sim.__main__ import main
from cropduster_sim.testing import Gcs

DEMO = str(Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml")


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--home", "100,0"], "--home"),
        (["--home", "a,b"], "--home"),
        (["--signing-key", "abc"], "signing_key"),
        (["--speedup", "0"], "speedup"),
        (["--vehicles", "0"], "vehicles"),
        (["--drop", "1.5"], "drop"),
        (["--sensors-out", "udp:127.0.0.1:9"], "--sensors-out"),
        (["--mission", "no/such/file.toml"], "file.toml"),
        (["--host", "0.0.0.0"], "loopback"),  # all interfaces: refused without --allow-remote
        (["--host", "8.8.8.8"], "loopback"),
        (["--mission", DEMO, "--sensors-out", "udp:8.8.8.8:9"], "loopback"),
        (["--mission", DEMO, "--home", "10,10"], "--home"),  # the mission's origin places them
        (["--params", "no/such.parm"], "--params"),
    ],
)
def test_bad_arguments_exit_2_naming_the_option(argv, fragment, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("cropduster-sim: error:") and fragment in err and err.count("\n") == 1


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_serves_prints_addresses_and_stops_cleanly(tmp_path, sig):
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cropduster_sim",
            "--vehicles",
            "2",
            "--speedup",
            "20",
            "--base-port",
            "0",
            "--log",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = [proc.stdout.readline() for _ in range(2)]
        ports = [int(line.rsplit(":", 1)[1]) for line in lines]
        # numbered by system id, 1..N, as `cropduster fly` numbers them
        assert [line.split()[:4] for line in lines] == [
            ["vehicle", "1", "sysid", "1"],
            ["vehicle", "2", "sysid", "2"],
        ]
        for i, port in enumerate(ports):
            g = Gcs(port)
            try:
                assert g.wait_heartbeat().get_srcSystem() == i + 1
                for _ in range(3):
                    assert g.recv("HEARTBEAT") is not None
            finally:
                g.close()
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)  # drain and close the pipes
    assert (tmp_path / "tracks.csv").read_text().count("\n") > 2
    assert (tmp_path / "stats.json").exists()
    # each client's traffic as a .tlog that pymavlink reads back, stamped on the simulated clock
    from cropduster.link.codec import connect

    # one per client, by system id and the vehicle's own count of clients from 1
    assert sorted(p.name for p in tmp_path.glob("*.tlog")) == ["v1-c1.tlog", "v2-c1.tlog"]
    tlogs = sorted(tmp_path.glob("v1-c*.tlog"))
    log = connect(str(tlogs[0]))
    beats = []
    try:
        while (m := log.recv_match(type="HEARTBEAT")) is not None:
            if m.get_srcSystem() == 1:
                beats.append(m._timestamp)
    finally:
        log.close()
    assert len(beats) >= 2
    gaps = [b - a for a, b in zip(beats, beats[1:], strict=False)]
    # 1 Hz heartbeats on the simulated clock (stamped with the vehicle's time, so wall-clock
    # jitter does not show; a late tick may catch one beat up, so check the mean rate)
    assert min(gaps) >= 0 and (beats[-1] - beats[0]) / len(gaps) == pytest.approx(1.0, abs=0.1)


def test_fixed_ports_like_sitl():
    """--base-port P: vehicle i on P + 10 i and, as SITL's second serial port, P + 10 i + 2."""
    import socket

    from cropduster_sim.emulator import EmulatorConfig, EmulatorThread

    for _ in range(20):  # find a base with P, P+2, P+10, P+12 free
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        base = s.getsockname()[1]
        s.close()
        if base > 65000:
            continue
        try:
            with EmulatorThread(EmulatorConfig(vehicles=2, base_port=base, speedup=20)):
                for i in range(2):
                    for port in (base + 10 * i, base + 10 * i + 2):
                        g = Gcs(port)
                        try:
                            assert g.wait_heartbeat().get_srcSystem() == i + 1
                        finally:
                            g.close()
            return
        except OSError:
            continue  # a port in the range was taken meanwhile: try another base
    pytest.fail("no free port range found")


def test_params_file_errors_name_the_file_line_and_parameter(tmp_path, capsys):
    bad = tmp_path / "bad.parm"
    bad.write_text("SPRAY_ENABLE 1\nSERVO9_FUNCTION twenty-two\n")
    assert main(["--params", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.parm" in err and "line 2" in err and err.count("\n") == 1
    bad.write_text("SYSID_MYGCS 250\n")  # renamed MAV_GCS_SYSID in ArduCopter 4.7
    assert main(["--params", str(bad)]) == 2
    assert "SYSID_MYGCS: no such ArduCopter parameter" in capsys.readouterr().err


def test_params_file_configures_the_spray_drone():
    parm = Path(__file__).resolve().parents[2] / "sim" / "params" / "spray-drone.parm"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cropduster_sim",
            "--speedup",
            "20",
            "--base-port",
            "0",
            "--params",
            str(parm),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        port = int(proc.stdout.readline().rsplit(":", 1)[1])
        g = Gcs(port)
        try:
            assert g.wait_heartbeat() is not None
            got = {}
            for name in ("SERVO9_FUNCTION", "SERVO10_FUNCTION", "SPRAY_ENABLE", "SERVO9_MIN"):
                g.mav.param_request_read_send(1, 0, name.encode(), -1)
                m = g.recv("PARAM_VALUE", cond=lambda m, n=name: m.param_id == n)
                got[name] = m.param_value
            assert got == {
                "SERVO9_FUNCTION": 22,
                "SERVO10_FUNCTION": 23,
                "SPRAY_ENABLE": 1,
                "SERVO9_MIN": 1000,
            }
        finally:
            g.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)


def test_help_is_plain_text_and_numbers_vehicles_from_1(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for markup in ("``", ":mod:", ":func:", ":class:", "python -m sim "):
        assert markup not in out
    assert "vehicle 0" not in out and "of vehicle 1" in out
    assert "vehicle n has system id n" in " ".join(out.split())
