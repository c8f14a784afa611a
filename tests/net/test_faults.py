"""Faults leave evidence (issue 28): a killed side's MCAP log is readable up to its last
second, the survivor says "peer lost" and ends its episode so, and SIGTERM or SIGHUP to
``teleop`` stop both programs as Ctrl-C does. Real programs on loopback."""

import json
import signal
import subprocess
import sys
import time

import pytest

from delaycomp.net.mcaplog import FLUSH_EVERY_S, read_log
from tests.net.conftest import free_port, rover_and_station, signal_and_collect

PEER = {"rover": "station", "station": "rover"}


def wait_status_line(proc):
    for line in proc.stderr:  # the station's first status line: the loop is running
        if line.startswith("station t="):
            return
    raise AssertionError("the station never ran")


def wait_line(proc, text):
    """The monotonic time at which ``proc`` printed a stderr line holding ``text``, and
    stderr up to that line."""
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if text in line:
            return time.monotonic(), "".join(seen)
    raise AssertionError(f"never printed {text!r}: {''.join(seen)[-2000:]}")


@pytest.mark.parametrize("killed", ["station", pytest.param("rover", marks=pytest.mark.slow)])
def test_a_killed_side_leaves_a_readable_log_and_the_other_says_peer_lost(tmp_path, killed):
    procs = rover_and_station(tmp_path, "--track", "A", "--delay", "0.3", "--max-time", "60")
    try:
        wait_status_line(procs["station"])
        time.sleep(3.0)
        t_kill = time.monotonic()
        procs[killed].kill()  # SIGKILL: no handler, no footer
        survivor = procs[PEER[killed]]
        lost_line = f"delaycomp {PEER[killed]}: peer lost: nothing from the {killed}"
        t_lost, err = wait_line(survivor, lost_line)
        out, _ = survivor.communicate(timeout=30)
    finally:
        for p in procs.values():
            p.kill()
    assert survivor.returncode == 0
    assert lost_line in err
    assert json.loads(out.strip().splitlines()[-1])["outcome"] == "peer_lost"
    # peer_lost_s = 5 s (safety.toml); timed to the line, not to the exit, which also writes
    # the logs and so takes longer on a loaded machine
    assert 5.0 < t_lost - t_kill < 7.0
    _, messages = read_log(tmp_path / f"{killed}.mcap")  # no footer, still readable
    ticks = [r["k"] for t, r in messages if t == f"/{killed}/tick"]
    # it ran 3 s (30 ticks) past tick 0; all but the last FLUSH_EVERY_S (1 s) are on disk
    assert len(ticks) >= 10 * (3.0 - FLUSH_EVERY_S) - 2 and ticks == list(range(len(ticks)))
    _, messages = read_log(tmp_path / f"{PEER[killed]}.mcap")
    assert [r for t, r in messages if t == "/run/end"][0]["outcome"] == "peer_lost"


@pytest.mark.parametrize("sig", [signal.SIGTERM,
                                 pytest.param(signal.SIGHUP, marks=pytest.mark.slow)])
def test_sigterm_or_sighup_to_teleop_stop_both_sides_like_ctrl_c(tmp_path, sig):
    run = subprocess.Popen([sys.executable, "-m", "delaycomp", "teleop", "--track", "A",
                            "--delay", "0.3", "--max-time", "60", "--out", str(tmp_path)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)  # only teleop gets the signal
    try:
        wait_status_line(run)
        run.send_signal(sig)
        out, err = run.communicate(timeout=60)
    finally:
        run.kill()
    assert run.returncode == 130, err[-2000:]
    summary = json.loads((tmp_path / "episode.json").read_text())["summary"]
    for side in ("rover", "station"):
        assert summary["realtime"][side]["outcome"] == "interrupted"
        assert summary["realtime"][side]["ticks"] < 200
    ps = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True)
    assert ps.stdout.strip() == ""  # no orphaned rover or station


def test_a_station_stopped_while_waiting_for_its_operator_stops_the_rover_too(tmp_path):
    procs = rover_and_station(tmp_path, "--track", "A",
                              station_options=("--console", str(free_port())))
    for line in procs["station"].stderr:
        if line.startswith("station: connected to the rover; waiting for the operator"):
            break
    time.sleep(1.0)
    outs = signal_and_collect(procs, "station", signal.SIGTERM)
    assert {side: p.returncode for side, p in procs.items()} == {"rover": 130, "station": 130}
    for side in procs:
        end = json.loads(outs[side].strip().splitlines()[-1])
        assert end["outcome"] == "interrupted" and end["ticks"] == 0
