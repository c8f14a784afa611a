"""The real-time programs compile before their clock runs (net/runtime.py ``_warm_up``): the
throwaway loop drives until its simulated operator has decided on views and read its forward
latency, so the operator's numba kernels (sim/operators.py, sim/latency.py) are compiled too,
not on a live tick (where a compilation stalls the station for seconds)."""

import json
import subprocess
import sys

import pytest

from delaycomp.net.runtime import _warm_up
from delaycomp.sim.channel import parse_delay
from delaycomp.sim.episode import EpisodeConfig


@pytest.mark.parametrize("delay", ["0.3", "1.25", "20"])
def test_the_warm_up_drives_15_s_or_past_the_first_view_by_the_longest_perception(delay):
    # 10 Hz: at least 15 s (150 ticks); at 20 s one way the first view (sent at 0 s) is new in
    # the observation of step 200 (t = 20 s), and a perception delay is at most 1 s (10 ticks)
    # more, the step that sees the view counted once more: 211.
    config = EpisodeConfig.make(parse_delay(delay), case="delayed", track="A")
    assert _warm_up(config) == {"0.3": 150, "1.25": 150, "20": 211}[delay]


def test_after_the_warm_up_a_fresh_process_has_the_live_loops_kernels():
    """In a new process (numba compiles or loads a kernel on its first call only), the
    kernels a live station calls every tick or every latency reading all have a signature."""
    code = """
import json
from delaycomp.net.runtime import _warm_up
from delaycomp.sim.channel import parse_delay
from delaycomp.sim.episode import EpisodeConfig
from delaycomp.sim import grip, haptic, latency, operators, rover, tracks
_warm_up(EpisodeConfig.make(parse_delay("0.3"), case="delayed", track="A"))
kernels = {"latency._centred_changes": latency._centred_changes, "latency._std": latency._std,
           "latency._correlations": latency._correlations,
           "operators._steer": operators._steer, "operators._hands": operators._hands,
           "rover._rover_tick": rover._rover_tick, "haptic._master_step": haptic._master_step,
           "haptic._master_forces": haptic._master_forces, "grip._feel": grip._feel,
           "tracks.project_near": tracks.project_near}
print(json.dumps({name: bool(k.signatures) for name, k in kernels.items()}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=600).stdout
    compiled = json.loads(out.strip().splitlines()[-1])
    assert all(compiled.values()), compiled
