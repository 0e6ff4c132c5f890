"""The service for live robots, over real loopback sessions.

Time jumps, acknowledged control, start-up errors and message counting (issue 13).
"""

import json
import socket
import time

import numpy as np
import pytest

from sinav.service.config import config_from_mapping

PREFIX = "sinav"


def _config(**sections):
    base = {
        "service": {"robots": ["r0"], "rate": 20.0},
        "watchdog": {"max_track_age": 0.3, "max_robot_age": 0.3},
    }
    for name, values in sections.items():
        base.setdefault(name, {}).update(values)
    return config_from_mapping(base)


def _fresh(message):
    return message["status"] != "fallback_stale_input"


def _wait_status(peer, predicate, timeout=10.0):
    deadline = time.monotonic() + timeout
    while True:
        status = peer.get_json(f"{PREFIX}/status")
        if predicate(status):
            return status
        if time.monotonic() > deadline:
            raise AssertionError(f"status condition not met: {status['counters']}")


def _feed(feeder, peer, **kwargs):
    return feeder(
        peer,
        prefix=PREFIX,
        robots={"r0": ([0.0, 0.0], [0.0, 0.0])},
        pedestrians=[([5.0, 5.0], [0.0, 0.0])],
        **kwargs,
    )


@pytest.mark.parametrize("jump", [-3600.0, 3600.0])
def test_a_time_base_jump_resets_the_source_instead_of_locking_it_out(
    start_planner, open_peer, feeder, jump
):
    planner = start_planner(_config())
    peer = open_peer(planner.endpoint)
    commands = peer.inbox(f"{PREFIX}/robots/r0/cmd")
    inputs = _feed(feeder, peer)
    commands.wait_for(lambda m: sum(map(_fresh, m)) >= 2)
    before = len(commands.items)
    inputs.stamp_offset = jump  # a simulator restart, or a clock set an hour off
    status = _wait_status(
        peer,
        lambda s: (
            s["counters"]["time_jumps"].get("state/r0", 0) >= 1
            and s["counters"]["time_jumps"].get("tracks", 0) >= 1
        ),
    )
    # the planner goes on planning on the new time base: fresh commands after the jump
    commands.wait_for(lambda m: sum(map(_fresh, m[before + 2 :])) >= 3)
    assert status["counters"]["time_jumps"]["state/r0"] == 1
    assert status["counters"]["rejected"].get("state", {}).get("out_of_order", 0) == 0


def test_an_older_stamp_within_the_tolerance_is_out_of_order_and_the_reason_says_so(
    start_planner, open_peer, feeder
):
    planner = start_planner(_config())
    peer = open_peer(planner.endpoint)
    plans = peer.inbox(f"{PREFIX}/plan")
    inputs = _feed(feeder, peer)
    plans.wait_for(lambda m: sum(map(_fresh, m)) >= 2)
    inputs.send_states.clear()
    last = _wait_status(peer, lambda s: s["inputs"]["robots"]["r0"] is not None)
    assert last["counters"]["accepted"]["state"] >= 1
    # the robot now only sends states stamped 0.2 s in the past: rejected, never accepted
    stamp = time.time() - 0.2
    before = last["counters"]["rejected"].get("state", {}).get("out_of_order", 0)

    def old_state(status):
        peer.put(
            f"{PREFIX}/robots/r0/state",
            {"v": 1, "stamp": stamp, "position": [0.0, 0.0], "velocity": [0.0, 0.0]},
        )
        return status["counters"]["rejected"].get("state", {}).get("out_of_order", 0) >= before + 3

    _wait_status(peer, old_state)
    stale = plans.wait_for(lambda m: not _fresh(m[-1]) and "rejected" in m[-1]["reason"])[-1]
    assert "robot state of r0 is" in stale["reason"]
    assert "out_of_order" in stale["reason"] and "is not newer than" in stale["reason"]


def test_every_change_is_answered_with_its_request_id(start_planner, open_peer):
    planner = start_planner(_config(service={"robots": ["r0", "r1"]}, task={"s_min": 0.5}))
    peer = open_peer(planner.endpoint)
    acks = peer.inbox(f"{PREFIX}/ack")
    assert peer.matched(f"{PREFIX}/config")

    def answer(request_id):
        return next(
            a
            for a in acks.wait_for(lambda m: any(a["request_id"] == request_id for a in m))
            if a["request_id"] == request_id
        )

    peer.put(f"{PREFIX}/config", {"v": 1, "request_id": "too-high", "s_min": 5.0})
    refused = answer("too-high")
    assert refused["applied"] is False and refused["channel"] == "config"
    assert "s_min must lie in [0, 1]" in refused["reason"]
    zone = [[0.0, 0.0], [1.0, 1.0]]  # two points are no zone
    peer.put(f"{PREFIX}/config", {"v": 1, "request_id": "bad-zone", "zones": [zone]})
    assert "zones[0]" in answer("bad-zone")["reason"]
    peer.put(f"{PREFIX}/config", {"v": 1, "request_id": "ok", "s_min": 0.8})
    applied = answer("ok")
    assert applied["applied"] is True and applied["reason"] == ""
    assert peer.get_json(f"{PREFIX}/config")["s_min"] == 0.8  # applied before the answer
    peer.put(f"{PREFIX}/robots/robot9/goal", {"v": 1, "request_id": "who", "path": [[1, 1]]})
    unknown = answer("who")
    assert unknown["applied"] is False and unknown["robot"] == "robot9"
    assert "unknown robot 'robot9'" in unknown["reason"]
    peer.put(f"{PREFIX}/robots/r1/goal", {"v": 1, "request_id": "g1", "path": [[3, 4]]})
    assert answer("g1")["applied"] is True and answer("g1")["robot"] == "r1"
    peer.put(f"{PREFIX}/robots/r1/goal", b"not json")
    garbled = acks.wait_for(lambda m: any(a["request_id"] is None for a in m))
    assert [a for a in garbled if a["request_id"] is None][0]["applied"] is False
    status = peer.get_json(f"{PREFIX}/status")
    assert status["counters"]["rejected"]["goal"] == {"unknown_robot": 1, "decode": 1}
    assert status["counters"]["rejected"]["config"] == {"invalid": 2}
    assert status["task"]["goals"]["r1"] == [[3.0, 4.0]] and status["task"]["s_min"] == 0.8


def test_the_client_waits_for_the_answer_and_fails_on_a_rejection(start_planner, capsys):
    from sinav.cli import main

    planner = start_planner(_config(service={"robots": ["r0", "r1"]}))
    common = ["client", "--connect", planner.endpoint, "--timeout", "10"]
    assert main([*common, "config", "--s-min", "5"]) == 1
    assert "rejected" in capsys.readouterr().out
    assert main([*common, "config", "--zone", "0,0 1,1"]) == 1
    assert "zones[0]" in capsys.readouterr().out
    assert main([*common, "goal", "robot9", "1,1"]) == 1
    assert "unknown robot 'robot9'" in capsys.readouterr().out
    assert main([*common, "config", "--s-min", "0.8", "--zone", "0,0 1,0 1,1"]) == 0
    printed = capsys.readouterr().out
    assert "applied at cycle" in printed
    answer = printed.index("applied at cycle")
    task = json.loads(printed[printed.index("{", answer) :])  # printed right after the answer
    assert task["s_min"] == 0.8 and task["zones"] == [[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]]
    assert main([*common, "goal", "r1", "3,4", "5,6"]) == 0
    assert "applied at cycle" in capsys.readouterr().out


def test_every_message_is_counted_even_when_overwritten_before_a_cycle(start_planner, open_peer):
    planner = start_planner(_config())
    peer = open_peer(planner.endpoint)
    assert peer.matched(f"{PREFIX}/tracks")
    sent, stamp = 1500, time.time()
    for index in range(sent):  # a flood: far more frames than the 20 Hz cycle reads
        stamp = max(stamp + 1e-6, time.time())
        peer.put(f"{PREFIX}/tracks", {"v": 1, "stamp": stamp, "pedestrians": [[1, index, 0.0]]})
    status = _wait_status(peer, lambda s: s["counters"]["received"].get("tracks", 0) >= sent)
    counters = status["counters"]
    assert counters["received"]["tracks"] == sent
    rejected = sum(counters["rejected"].get("tracks", {}).values())
    overwritten = counters["overwritten"].get("tracks", 0)
    assert counters["accepted"]["tracks"] + rejected + overwritten == sent
    assert overwritten > 0


def test_a_busy_port_or_a_bad_endpoint_is_one_line_and_exit_2(capsys, free_port):
    from sinav.cli import main

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        for extra in ([], ["--check"]):
            assert main(["serve", "--listen", endpoint, *extra]) == 2
            error = capsys.readouterr().err.strip()
            assert error.startswith("sinav serve: error: [zenoh] listen[0]")
            assert "cannot listen there" in error and len(error.splitlines()) == 1
    listen = f"tcp/127.0.0.1:{free_port()}"
    bad = ["--listen", listen, "--connect", "tcp/no-such-host.invalid:7447"]
    assert main(["serve", *bad]) == 2
    assert "does not resolve" in capsys.readouterr().err


def test_keys_lists_the_ros_topics_with_their_rmw_zenoh_keys(tmp_path, capsys):
    from sinav.cli import main

    path = tmp_path / "ros.toml"
    path.write_text('[service]\nrobots = ["r0"]\n[ros]\nenabled = true\ndomain_id = 4\n')
    assert main(["serve", "--config", str(path), "--keys"]) == 0
    printed = capsys.readouterr().out
    assert "sinav/ack" in printed
    assert "4/r0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_" in printed
    assert "/r0/odom" in printed and "nav_msgs/msg/Odometry" in printed
    assert "/sinav/detections" in printed and "geometry_msgs/msg/PoseArray" in printed


def test_stale_cycles_reuse_the_braking_plan_only_while_nothing_changed(
    zenoh_test_settings, free_port, open_peer
):
    import zenoh

    from sinav.service.node import PlannerNode
    from sinav.service.zenoh_config import planner_session_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = _config().with_overrides(listen=[endpoint])
    with zenoh.open(planner_session_config(config)) as session:
        node = PlannerNode(config, session)
        peer = open_peer(endpoint)
        assert peer.matched(f"{PREFIX}/robots/r0/state")

        def state_at(x, y):
            message = {"v": 1, "stamp": time.time(), "position": [x, y], "velocity": [0.5, 0.0]}
            peer.put(f"{PREFIX}/robots/r0/state", message)
            deadline = time.monotonic() + 5
            while True:  # cycles until the state arrived
                out = node.step()
                if out.plan.positions[0, 0].tolist() == [x, y]:
                    return out
                assert time.monotonic() < deadline, "state not planned on"

        first = state_at(2.0, 3.0)
        again = node.step()  # no tracks: stale; nothing new: the same plan, re-stamped
        assert first.stale and again.stale and "no pedestrian tracks" in again.reason
        assert again.plan.stamp > first.plan.stamp
        assert np.array_equal(again.plan.positions, first.plan.positions)
        assert again.plan.reason == again.reason  # re-stamped with this cycle's reason
        assert again.crowd.count == 0 and again.crowd.stamp == again.plan.stamp
        assert again.crowd.means.shape == (0, node.mpc_config.horizon, 2)
        assert again.plan.positions[0, -1, 0] > 2.0  # braking from 0.5 m/s along +x
        moved = state_at(5.0, 6.0)  # a new state gives a new braking plan from there
        assert moved.plan.positions[0, 0].tolist() == [5.0, 6.0]
        node.shutdown()


def test_the_solver_gets_what_the_rest_of_the_cycle_leaves_of_the_deadline(
    free_port, zenoh_test_settings
):
    from types import SimpleNamespace

    import zenoh

    from sinav.service.node import PlannerNode
    from sinav.service.zenoh_config import planner_session_config

    config = _config().with_overrides(listen=[f"tcp/127.0.0.1:{free_port()}"])  # 20 Hz: 40 ms
    with zenoh.open(planner_session_config(config)) as session:
        node = PlannerNode(config, session)
        # the cap: 80 % of the deadline (32 ms) or MpcConfig's own limit if smaller (50 ms)
        assert node.mpc_config.time_limit_s == pytest.approx(0.032)
        planner = node.planner

        def cycles(count, after_planning, stale=False):
            out = SimpleNamespace(stale=stale)
            for _ in range(count):
                node._tune_solver_budget(out, after_planning)

        cycles(99, 0.025)  # 25 ms from planning to commands: not yet re-tuned
        assert node.mpc_config.time_limit_s == pytest.approx(0.032)
        cycles(1, 0.025)
        assert node.mpc_config.time_limit_s == pytest.approx(0.040 - 0.025 - 0.002)
        assert node.planner is not planner and node.planner.config.time_limit_s == pytest.approx(
            0.013
        )
        cycles(200, 0.001, stale=True)  # stale cycles neither predict nor plan: not measured
        assert node.mpc_config.time_limit_s == pytest.approx(0.013)
        cycles(200, 0.003)  # 3 ms: back to the cap, never above it
        assert node.mpc_config.time_limit_s == pytest.approx(0.032)
        cycles(200, 0.055)  # an overloaded machine: never below a quarter of the cap
        assert node.mpc_config.time_limit_s == pytest.approx(0.008)
        assert node.status_message().counters["solver_budget_changes"] == 3
        node.shutdown()


def test_the_planning_limit_counts_from_the_scheduled_start(free_port, open_peer):
    """A cycle that starts later than its budget brakes at once and still publishes."""
    import zenoh

    from sinav import mpc
    from sinav.service.node import PlannerNode
    from sinav.service.zenoh_config import planner_session_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = _config(watchdog={"max_track_age": 5.0, "max_robot_age": 5.0}).with_overrides(
        listen=[endpoint]
    )
    with zenoh.open(planner_session_config(config)) as session:
        node = PlannerNode(config, session)
        peer = open_peer(endpoint)
        assert peer.matched(f"{PREFIX}/tracks") and peer.matched(f"{PREFIX}/robots/r0/state")
        stamp = time.time()
        peer.put(f"{PREFIX}/tracks", {"v": 1, "stamp": stamp, "pedestrians": [[1, 6, 6, 0, 0]]})
        peer.put(
            f"{PREFIX}/robots/r0/state",
            {"v": 1, "stamp": stamp, "position": [0.0, 0.0], "velocity": [0.0, 0.0]},
        )
        deadline = time.monotonic() + 5
        while (out := node.step()).stale:  # cycles until both inputs arrived
            assert time.monotonic() < deadline, "inputs not planned on"
        assert out.plan.status is mpc.PlanStatus.OPTIMAL, out.plan.reason
        budget = node.mpc_config.time_limit_s
        published = node.commands_published_at
        late = node.step(scheduled=node.clock() - budget - 0.002)  # started past its budget
        assert late.plan.status is mpc.PlanStatus.FALLBACK_DEADLINE
        assert "no time left for a solve" in late.plan.reason
        assert late.plan.timings.solve_ms == 0.0
        assert node.commands_published_at > published  # the braking commands went out
        on_time = node.step()
        assert on_time.plan.status is mpc.PlanStatus.OPTIMAL, on_time.plan.reason
        node.shutdown()
