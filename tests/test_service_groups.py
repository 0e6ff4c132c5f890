"""The service's pedestrian groups come from the motion window, over real loopback sessions.

The node is stepped by the test (no background loop, no sleeps): each simulated frame, 0.2 s
of tracker time apart, is put on ``<prefix>/tracks`` by a client peer, and the node is stepped
until its track bank holds it. Every cycle publishes ``<prefix>/groups`` (``groups_every =
1``; groups of two or more), which the peer collects.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from sinav import edm
from sinav.cycle import CycleConfig
from sinav.service.config import config_from_mapping

PREFIX = "sinav"
FRAME = 0.2  # [s] tracker time between frames
START = 1000.0  # [s] the tracker's stamp of the first frame
#: id: (start [m], velocity [m/s]). A pair walking together 0.8 m apart; two strangers whose
#: paths cross at right angles 0.4 m apart at t = 4 s, far from the pair.
WALKERS = {
    1: ((0.0, 0.0), (1.2, 0.0)),
    2: ((0.0, 0.8), (1.2, 0.0)),
    3: ((10.0, -2.2), (0.0, 1.3)),
    4: ((4.8, 3.4), (1.3, 0.0)),
}
#: frame 20: the tracker's estimate of walker 2 jumps 1 m sideways for one frame
SIDESTEP = {20: {2: (0.0, 1.0)}}


def _config(**service):
    return config_from_mapping(
        {
            # the tests step the node themselves; a 2 Hz period keeps a slow cycle on a loaded
            # machine from deferring a cycle's groups past the next scheduled start
            "service": {"robots": ["r0"], "rate": 2.0, "groups_every": 1, **service},
            "watchdog": {"max_track_age": 2.0, "max_robot_age": 2.0},
        }
    )


def _tracks(t: float, jumps: dict[int, tuple[float, float]], base: float) -> dict:
    """The walkers ``t`` seconds in, stamped ``base + t``; some off their path by ``jumps``."""
    rows = []
    for walker, (start, velocity) in WALKERS.items():
        x, y = np.add(start, t * np.asarray(velocity)) + jumps.get(walker, (0.0, 0.0))
        rows.append([walker, float(x), float(y), *map(float, velocity)])
    return {"v": 1, "stamp": base + t, "pedestrians": rows}


def _frame(node, peer, t: float, jumps: dict[int, tuple[float, float]], *, base: float = START):
    """Put the frame of tracker time ``base + t``; step the node until it planned on it."""
    message = _tracks(t, jumps, base)
    state = {"v": 1, "stamp": base + t, "position": [-10.0, -10.0], "velocity": [0, 0]}
    peer.put(f"{PREFIX}/tracks", message)
    peer.put(f"{PREFIX}/robots/r0/state", state)
    deadline = time.monotonic() + 5.0
    while True:  # cycles until the frame arrived
        out = node.step()
        if node.bank.stamp == message["stamp"] and not out.stale:
            return out
        assert time.monotonic() < deadline, f"frame at {base + t} not planned on"


def _run(node, peer, frames: int, jumps: dict[int, dict[int, tuple[float, float]]]):
    """Feed ``frames`` frames (position jumps [m] by frame and walker), each planned on.

    Returns the cycles' outputs and their seqs: the cycles stepped while a frame was still on
    its way (stale, or planned on the previous frame) publish groups too, and are not these.
    """
    outputs, planned = [], []
    for k in range(frames):
        outputs.append(_frame(node, peer, k * FRAME, jumps.get(k, {})))
        planned.append(node.counters.cycles)
    return outputs, planned


@pytest.fixture
def stepped_node(free_port, open_peer):
    """A node on a real loopback session and a connected client peer, closed at the end."""
    import zenoh

    from sinav.service.node import PlannerNode
    from sinav.service.zenoh_config import planner_session_config

    sessions = []

    def make(config, **node_options):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        config = config.with_overrides(listen=[endpoint])
        session = zenoh.open(planner_session_config(config))
        node = PlannerNode(config, session, **node_options)
        sessions.append((node, session))
        peer = open_peer(endpoint)
        for key in ("tracks", "robots/r0/state"):
            assert peer.matched(f"{PREFIX}/{key}")
        return node, peer

    yield make
    for node, session in sessions:
        node.shutdown()
        session.close()


def _groups(message: dict) -> set[frozenset[int]]:
    return {frozenset(group["ids"]) for group in message["groups"]}


def _one_frame_splits(outputs) -> int:
    """Cycles whose crowd, grouped on its own frame (no history), splits the pair 1, 2."""
    config = CycleConfig()
    split = 0
    for out in outputs:
        labels = edm.group_pedestrians(
            out.crowd.positions,
            out.crowd.velocities,
            max_distance=config.group_distance,
            max_velocity_difference=config.group_velocity_difference,
        )
        split += int(labels[out.crowd.ids == 1][0] != labels[out.crowd.ids == 2][0])
    return split


def _received(inbox, node) -> list[dict]:
    """The groups messages up to the node's last cycle (Zenoh keeps their order)."""
    last = node.counters.cycles
    return inbox.wait_for(lambda messages: bool(messages) and messages[-1]["seq"] == last)


def test_a_pair_walking_together_is_one_stable_group_and_crossing_strangers_none(stepped_node):
    node, peer = stepped_node(_config())
    groups = peer.inbox(f"{PREFIX}/groups")
    # frame 20 (t = 4 s, the strangers' crossing): the tracker puts walker 2 1 m off its path
    outputs, planned = _run(node, peer, 40, SIDESTEP)
    messages = _received(groups, node)
    # the groups of every cycle planned on a new frame of the walkers
    seen = [_groups(message) for message in messages if message["seq"] in planned]
    assert len(seen) == 40
    assert all(found == {frozenset({1, 2})} for found in seen), seen
    # the crowds they came from show the jump: grouped one frame at a time, the pair splits
    assert _one_frame_splits(outputs) >= 1
    # the history spans the window at the configured interval, no more
    window, interval = node.config.groups.window, node.config.service.groups_interval
    history = node.group_history
    assert 2 <= history.samples <= window / interval + 1
    assert np.all(np.diff(history.stamps) >= interval - 1e-9)
    assert history.stamps[-1] - history.stamps[0] <= window + 1e-9
    assert outputs[-1].crowd.stamp - history.stamps[-1] < interval
    status = node.status_dict()
    assert status["inputs"]["group_history_samples"] == history.samples
    assert status["config"]["groups"]["window"] == window


def test_the_groups_follow_the_configured_window(stepped_node):
    """A zero window is the newest frame alone: the tracker's jump splits the pair there."""
    node, peer = stepped_node(
        config_from_mapping(
            {
                "service": {
                    "robots": ["r0"],
                    "rate": 2.0,
                    "groups_every": 1,
                    "groups_interval": 0.0,
                },
                "watchdog": {"max_track_age": 2.0, "max_robot_age": 2.0},
                "groups": {"window": 0.0},
            }
        )
    )
    groups = peer.inbox(f"{PREFIX}/groups")
    _, planned = _run(node, peer, 24, SIDESTEP)
    messages = _received(groups, node)
    seen = [_groups(message) for message in messages if message["seq"] in planned]
    assert frozenset({1, 2}) in seen[0]
    assert any(frozenset({1, 2}) not in found for found in seen)
    assert node.group_history.samples == 1


def test_the_history_rides_out_latency_jitter_and_starts_afresh_on_a_new_time_base(stepped_node):
    """On the node's clock (set by the test) a late frame puts the crowd behind the history."""
    now = [0.0]
    node, peer = stepped_node(_config(), clock=lambda: now[0])
    groups = peer.inbox(f"{PREFIX}/groups")
    planned = []  # the seq of every cycle planned on the walkers
    _frame(node, peer, 0.0, {})
    planned.append(node.counters.cycles)
    now[0] = 0.5  # half a second on: the crowd is predicted 0.5 s past the frame, and kept
    assert not node.step().stale
    planned.append(node.counters.cycles)
    assert node.group_history.samples == 2
    assert node.group_history.stamps[-1] == pytest.approx(START + 0.5)
    now[0] = 0.55  # the frame of t = 0.2 s arrives only now: the crowd is at START + 0.2
    out = _frame(node, peer, 0.2, {})
    planned.append(node.counters.cycles)
    assert out.crowd.stamp == pytest.approx(START + 0.2)
    assert node.group_history.samples == 2  # not a new time base, and not a sample yet
    now[0] = 0.6  # the tracker restarts an hour back: a new time base, a new history
    out = _frame(node, peer, 0.25, {}, base=START - 3600.0)
    planned.append(node.counters.cycles)
    assert node.counters.time_jumps["tracks"] == 1
    assert node.group_history.samples == 1
    assert node.group_history.stamps[0] == pytest.approx(out.crowd.stamp)
    messages = _received(groups, node)
    assert not node.counters.rejected.get("groups")
    walking = [_groups(m) for m in messages if m["seq"] in planned]
    assert len(walking) == len(planned)
    assert all(found == {frozenset({1, 2})} for found in walking), walking
