"""Benchmark of the Zenoh planner service: latency and a sustained crowd load.

Usage: ``python -m sinav.bench.bench_service [--duration 60] [--idle 10] [--pedestrians 200]
[--robots 3] [--input-rate 30] [--rate 20] [--service-nice 0] [--service-realtime 0]
[--json PATH] [--record LABEL]``.

``sinav serve`` runs as a separate process (its own interpreter, as deployed), on a loopback
TCP endpoint with scouting off. This process plays the world: ``--pedestrians`` walkers (constant
velocity, bouncing in a square, stepping away from robots within 1.5 m) published as tracks at
``--input-rate``, and ``--robots`` perfect velocity-controlled robots that integrate the
commands they receive and shuttle between two goals, publishing their states at the same rate.

Reported:

* the idle phase first (``--idle`` seconds with no input at all): cycle time of the service's
  own loop (median, p99, max; goal < 1 ms) and deadline misses (goal: none);
* latency from a pedestrian frame to the first command that used it (``tracks_stamp`` of the
  command; both stamps from this machine's clock), and from a robot state to its command:
  median, p99, max [ms]. It includes the wait for the next cycle (up to one period);
* cycles, deadline misses (goal: at most 0.1 %), skipped cycles, plan statuses;
* messages: frames sent vs received, accepted, rejected and overwritten by the service
  (overwritten: replaced in the service's input ring by a newer frame before a cycle read it;
  by design only the newest inputs are planned on), frames lost in transport (sent but never
  received), commands lost (sequence gaps at the robots);
* the service's resident memory after warm-up and at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

WARMUP_S = 5.0


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _toml(
    endpoint: str, robots: list[str], rate: float, pedestrians: int, goals, realtime: int = 0
) -> str:
    goal_lines = "\n".join(f"{r} = [[{g[0]}, {g[1]}]]" for r, g in zip(robots, goals, strict=True))
    return f"""
[service]
robots = {json.dumps(robots)}
rate = {rate}
max_pedestrians = {max(pedestrians, 1) * 2}
realtime_priority = {realtime}
[zenoh]
listen = ["{endpoint}"]
multicast_scouting = false
gossip_scouting = false
lease_ms = 1000
max_message_bytes = 4194304
[task]
s_min = 0.6
[task.goals]
{goal_lines}
"""


class World:
    """Pedestrians and robots of the benchmark, advanced in wall time by one thread."""

    def __init__(self, pedestrians: int, robots: list[str], seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.half = 15.0
        self.ped_pos = rng.uniform(-self.half, self.half, (pedestrians, 2))
        angle = rng.uniform(0, 2 * np.pi, pedestrians)
        speed = rng.uniform(0.8, 1.4, pedestrians)
        self.ped_vel = np.stack([np.cos(angle), np.sin(angle)], axis=1) * speed[:, None]
        self.robots = robots
        count = len(robots)
        lanes = np.linspace(-1.5, 1.5, count)
        self.goals_a = np.stack([np.full(count, -8.0), lanes], axis=1)
        self.goals_b = np.stack([np.full(count, 8.0), lanes], axis=1)
        self.robot_pos = self.goals_a.copy()
        self.robot_vel = np.zeros((count, 2))
        self.target_b = np.ones(count, dtype=bool)
        self.commands = np.zeros((count, 2))
        self.lock = threading.Lock()
        self.min_distance = np.inf

    def step(self, dt: float) -> None:
        """Advance by ``dt`` [s]."""
        with self.lock:
            self.robot_vel = self.commands.copy()
        self.robot_pos = self.robot_pos + dt * self.robot_vel
        offset = self.ped_pos[:, None, :] - self.robot_pos[None, :, :]
        distance = np.linalg.norm(offset, axis=2)
        self.min_distance = min(self.min_distance, float(distance.min()))
        near = distance < 1.5
        push = np.where(near[..., None], offset / np.maximum(distance, 1e-6)[..., None], 0.0).sum(1)
        self.ped_pos = self.ped_pos + dt * (self.ped_vel + 1.0 * push)
        for axis in range(2):
            out = np.abs(self.ped_pos[:, axis]) > self.half
            self.ped_vel[out, axis] *= -1.0
            self.ped_pos[:, axis] = np.clip(self.ped_pos[:, axis], -self.half, self.half)

    def goal_updates(self) -> list[tuple[int, np.ndarray]]:
        """Robots that reached their goal, with their next goal."""
        updates = []
        goals = np.where(self.target_b[:, None], self.goals_b, self.goals_a)
        reached = np.linalg.norm(self.robot_pos - goals, axis=1) < 0.5
        for index in np.nonzero(reached)[0]:
            self.target_b[index] = not self.target_b[index]
            updates.append(
                (int(index), self.goals_b[index] if self.target_b[index] else self.goals_a[index])
            )
        return updates


def run(args: argparse.Namespace) -> dict:
    """Run the service and the world; return the report."""
    import zenoh

    from sinav.service.zenoh_config import session_config, zenoh_settings

    robots = [f"robot{i}" for i in range(args.robots)]
    args.load_at_start = os.getloadavg()
    world = World(args.pedestrians, robots, args.seed)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    workdir = Path(tempfile.mkdtemp(prefix="sinav-bench-"))
    config = workdir / "sinav.toml"
    config.write_text(
        _toml(endpoint, robots, args.rate, args.pedestrians, world.goals_b, args.service_realtime)
    )
    service = subprocess.Popen(
        [sys.executable, "-m", "sinav.cli", "serve", "--config", str(config)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        # a robot computer gives its planner priority over other work (needs root)
        preexec_fn=(lambda: os.nice(args.service_nice)) if args.service_nice else None,
    )
    settings = zenoh_settings(
        connect=(endpoint,), multicast_scouting=False, gossip_scouting=False, lease_ms=1000
    )
    received: list[tuple[float, dict]] = []
    received_lock = threading.Lock()
    plans: list[dict] = []

    def on_command(sample) -> None:
        now = time.time()
        message = json.loads(sample.payload.to_bytes())
        index = robots.index(message["robot"])
        with world.lock:
            world.commands[index] = message["velocity"]
        with received_lock:
            received.append((now, message))

    def on_plan(sample) -> None:
        message = json.loads(sample.payload.to_bytes())
        plans.append(
            {
                "seq": message["seq"],
                "status": message["status"],
                "reason": message.get("reason") or "",
                "solve_ms": message["timings"]["solve_ms"],
                "cycle_ms": message["cycle_timings"]["total_ms"],
            }
        )

    try:
        deadline = time.monotonic() + 60
        session = None
        while session is None:
            candidate = zenoh.open(session_config(settings))
            waited = time.monotonic() + 1.0
            while not candidate.info.peers_zid() and time.monotonic() < waited:
                time.sleep(0.02)
            if candidate.info.peers_zid():
                session = candidate
            else:
                candidate.close()
                if service.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(
                        "the service did not start: " + service.communicate()[1].decode()[-2000:]
                    )
        with session:
            subscribers = [
                session.declare_subscriber("sinav/robots/*/cmd", on_command),
                session.declare_subscriber("sinav/plan", on_plan),
            ]
            tracks_pub = session.declare_publisher("sinav/tracks")
            state_pubs = [session.declare_publisher(f"sinav/robots/{r}/state") for r in robots]

            def status() -> dict:
                for reply in session.get("sinav/status", timeout=5.0):
                    if reply.ok is not None:
                        return json.loads(reply.ok.payload.to_bytes())
                raise RuntimeError("no status reply")

            idle = _idle_phase(status, args.idle)
            sent = {"tracks": 0, "state": 0}
            track_send: dict[float, float] = {}
            state_send: dict[float, float] = {}
            stop = threading.Event()

            def publish() -> None:
                period = 1.0 / args.input_rate
                next_time = time.monotonic()
                last = time.time()
                ids = np.arange(args.pedestrians)
                while not stop.is_set():
                    now = time.time()
                    world.step(now - last)
                    last = now
                    rows = np.column_stack([ids, world.ped_pos, world.ped_vel]).tolist()
                    for row in rows:
                        row[0] = int(row[0])
                    tracks_pub.put(json.dumps({"v": 1, "stamp": now, "pedestrians": rows}))
                    track_send[now] = time.time()
                    sent["tracks"] += 1
                    for pub, p, v in zip(state_pubs, world.robot_pos, world.robot_vel, strict=True):
                        pub.put(
                            json.dumps(
                                {
                                    "v": 1,
                                    "stamp": now,
                                    "position": p.tolist(),
                                    "velocity": v.tolist(),
                                }
                            )
                        )
                        sent["state"] += 1
                    state_send[now] = time.time()
                    for index, goal in world.goal_updates():
                        session.put(
                            f"sinav/robots/{robots[index]}/goal",
                            json.dumps({"v": 1, "path": [goal.tolist()]}),
                        )
                    next_time += period
                    stop.wait(max(0.0, next_time - time.monotonic()))

            publisher = threading.Thread(target=publish, name="world", daemon=True)
            publisher.start()
            stop.wait(WARMUP_S)
            before = status()
            sent_before = dict(sent)
            with received_lock:
                first_index = len(received)
            plans_first = len(plans)
            samples = []
            started = time.monotonic()
            while time.monotonic() - started < args.duration:
                stop.wait(min(10.0, args.duration - (time.monotonic() - started)))
                current = status()
                samples.append(
                    {"t": time.monotonic() - started, "rss_bytes": current["process"]["rss_bytes"]}
                )
            after = status()
            sent_after = dict(sent)
            stop.set()
            publisher.join(5)
            for subscriber in subscribers:
                subscriber.undeclare()
            with received_lock:
                window = received[first_index:]
            plan_window = plans[plans_first:]
    finally:
        if service.poll() is None:
            service.send_signal(signal.SIGTERM)
        try:
            service.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            service.kill()
            service.communicate()
    return _report(
        args,
        idle,
        robots,
        before,
        after,
        sent_before,
        sent_after,
        window,
        plan_window,
        track_send,
        state_send,
        samples,
        world,
    )


def _idle_phase(status, seconds: float) -> dict:
    """Cycles with no input at all: the service's own cycle times and deadline misses."""
    start = status()
    time.sleep(seconds)  # the service runs on its own; this process only waits
    end = status()
    c0, c1 = start["counters"], end["counters"]
    cycles = c1["cycles"] - c0["cycles"]
    return {
        "duration_s": seconds,
        "cycles": cycles,
        "deadline_misses": c1["deadline_misses"] - c0["deadline_misses"],
        "cycles_since_start": c1["cycles"],
        "deadline_misses_since_start": c1["deadline_misses"],
        "skipped": c1["skipped_cycles"] - c0["skipped_cycles"],
        "stale_cycles": c1["stale_cycles"] - c0["stale_cycles"],
        # the service's cycle_ms window holds its last 1000 cycles: here, every cycle so far
        "cycle_ms": c1["cycle_ms"],
        "stage_ms": c1["stage_ms"],
        "goal_ms": 1.0,
    }


def _percentiles(values) -> dict:
    array = np.asarray(values, dtype=float)
    if array.size == 0:
        return {"count": 0}
    return {
        "count": int(array.size),
        "median": float(np.median(array)),
        "p99": float(np.percentile(array, 99)),
        "max": float(array.max()),
    }


def _reason_counts(plans: list[dict], top: int = 6) -> dict[str, int]:
    """The most frequent fallback reasons, numbers masked ("cycle took # ms, ...")."""
    counts: dict[str, int] = {}
    for plan in plans:
        if plan["status"].startswith("fallback"):
            reason = re.sub(r"-?\d+(\.\d+)?", "#", plan["reason"].split(";")[0])[:120]
            counts[reason] = counts.get(reason, 0) + 1
    return dict(sorted(counts.items(), key=lambda item: -item[1])[:top])


def _report(
    args,
    idle,
    robots,
    before,
    after,
    sent_before,
    sent_after,
    window,
    plan_window,
    track_send,
    state_send,
    samples,
    world,
) -> dict:
    c0, c1 = before["counters"], after["counters"]
    cycles = c1["cycles"] - c0["cycles"]
    misses = c1["deadline_misses"] - c0["deadline_misses"]
    tracks_latency, state_latency = [], []
    seen_tracks: set[float] = set()
    seen_state: set[float] = set()
    by_robot: dict[str, list[int]] = {r: [] for r in robots}
    for received_at, message in window:
        by_robot[message["robot"]].append(message["seq"])
        stamp = message.get("tracks_stamp")
        if message["robot"] == robots[0] and stamp is not None and stamp not in seen_tracks:
            seen_tracks.add(stamp)
            if stamp in track_send:
                tracks_latency.append((received_at - track_send[stamp]) * 1e3)
        stamp = message.get("state_stamp")
        if message["robot"] == robots[0] and stamp is not None and stamp not in seen_state:
            seen_state.add(stamp)
            if stamp in state_send:
                state_latency.append((received_at - state_send[stamp]) * 1e3)
    lost = 0
    for seqs in by_robot.values():
        if seqs:
            seqs = sorted(set(seqs))
            lost += (seqs[-1] - seqs[0] + 1) - len(seqs)

    def delta(counter: str, channel: str) -> int:
        return c1[counter].get(channel, 0) - c0[counter].get(channel, 0)

    def rejected(channel: str) -> int:
        return sum(c1["rejected"].get(channel, {}).values()) - sum(
            c0["rejected"].get(channel, {}).values()
        )

    statuses = {k: v - c0["statuses"].get(k, 0) for k, v in c1["statuses"].items()}
    rss0 = before["process"]["rss_bytes"]
    rss1 = after["process"]["rss_bytes"]
    sent_tracks = sent_after["tracks"] - sent_before["tracks"]
    sent_states = sent_after["state"] - sent_before["state"]
    return {
        "benchmark": "service",
        "settings": {
            "duration_s": args.duration,
            "service_nice": args.service_nice,
            "service_realtime": args.service_realtime,
            "solver_budget_ms": c1.get("solver_budget_ms"),
            "solver_budget_changes": c1.get("solver_budget_changes"),
            "load_average_at_start": list(args.load_at_start),
            "load_average_at_end": list(os.getloadavg()),
            "pedestrians": args.pedestrians,
            "robots": args.robots,
            "input_rate_hz": args.input_rate,
            "cycle_rate_hz": args.rate,
            "warmup_s": WARMUP_S,
            "deadline_ms": after["deadline_ms"],
        },
        "idle": idle,
        "latency_ms": {
            "tracks_to_command": _percentiles(tracks_latency),
            "state_to_command": _percentiles(state_latency),
        },
        "cycles": {
            "count": cycles,
            "expected": int(args.duration * args.rate),
            "deadline_misses": misses,
            "deadline_miss_percent": 100.0 * misses / max(cycles, 1),
            "goal_percent": 0.1,
            "skipped": c1["skipped_cycles"] - c0["skipped_cycles"],
            "cycle_ms": _percentiles([p["cycle_ms"] for p in plan_window]),
            "solve_ms": _percentiles([p["solve_ms"] for p in plan_window]),
            "statuses": {k: v for k, v in statuses.items() if v},
            "fallback_reasons": _reason_counts(plan_window),
            "last_late_cycles": c1.get("last_late_cycles", []),
            "service_stage_ms_last_window": c1["stage_ms"],
            "service_step_ms_last_window": c1["cycle_ms"],
        },
        "messages": {
            "tracks_sent": sent_tracks,
            "tracks_received": delta("received", "tracks"),
            "tracks_accepted": delta("accepted", "tracks"),
            "tracks_rejected": rejected("tracks"),
            "tracks_overwritten": delta("overwritten", "tracks"),
            "tracks_lost_in_transport": sent_tracks - delta("received", "tracks"),
            "states_sent": sent_states,
            "states_received": delta("received", "state"),
            "states_accepted": delta("accepted", "state"),
            "states_rejected": rejected("state"),
            "states_overwritten": delta("overwritten", "state"),
            "states_lost_in_transport": sent_states - delta("received", "state"),
            "time_jumps": {
                k: v - c0.get("time_jumps", {}).get(k, 0)
                for k, v in c1.get("time_jumps", {}).items()
            },
            "rejected_total": c1["rejected_total"] - c0["rejected_total"],
            "commands_received": len(window),
            "commands_lost": lost,
        },
        "memory": {
            "rss_after_warmup_mb": None if rss0 is None else rss0 / 2**20,
            "rss_end_mb": None if rss1 is None else rss1 / 2**20,
            "growth_mb": None if rss0 is None or rss1 is None else (rss1 - rss0) / 2**20,
            "samples_mb": [
                None if s["rss_bytes"] is None else round(s["rss_bytes"] / 2**20, 2)
                for s in samples
            ],
        },
        "world": {"min_robot_pedestrian_distance_m": world.min_distance},
        "environment": {
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "versions": after["versions"],
        },
    }


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run, print a summary, optionally write JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="sustained run [s] (60)")
    parser.add_argument(
        "--idle", type=float, default=10.0, help="idle phase first, no input at all [s] (10)"
    )
    parser.add_argument("--pedestrians", type=int, default=200)
    parser.add_argument("--robots", type=int, default=3)
    parser.add_argument("--input-rate", type=float, default=30.0, help="tracks + states [Hz]")
    parser.add_argument("--rate", type=float, default=20.0, help="planner cycle rate [Hz]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--service-nice",
        type=int,
        default=0,
        help="run the service at this nice increment (e.g. -5 as root, as a robot computer "
        "would give its planner priority; 0 = as this process)",
    )
    parser.add_argument(
        "--service-realtime",
        type=int,
        default=0,
        metavar="PRIORITY",
        help="[service] realtime_priority of the service: SCHED_FIFO at this priority "
        "(1-99, root; 0 = off), as a robot computer would run its planner",
    )
    parser.add_argument("--json", type=Path, default=None, help="write the report here")
    parser.add_argument(
        "--record",
        metavar="LABEL",
        default=None,
        help="store the report under LABEL in bench/results/service.json (the README table: "
        "python -m sinav.bench.service_table --render)",
    )
    args = parser.parse_args(argv)
    report = run(args)
    lat = report["latency_ms"]
    cyc = report["cycles"]
    msg = report["messages"]
    mem = report["memory"]
    nan = float("nan")
    tracks, state = lat["tracks_to_command"], lat["state_to_command"]
    idle = report["idle"]
    print(
        f"idle: {idle['cycles']} cycles, deadline misses {idle['deadline_misses']} "
        f"({idle['deadline_misses_since_start']} of {idle['cycles_since_start']} since the "
        "service started), service "
        f"cycle p50 {idle['cycle_ms']['p50']:.3f} ms p99 {idle['cycle_ms']['p99']:.3f} ms max "
        f"{idle['cycle_ms']['max']:.3f} ms (goal < 1 ms)"
    )
    print(
        f"tracks -> command latency: median {tracks.get('median', nan):.1f} ms, "
        f"p99 {tracks.get('p99', nan):.1f} ms"
    )
    print(
        f"state  -> command latency: median {state.get('median', nan):.1f} ms, "
        f"p99 {state.get('p99', nan):.1f} ms"
    )
    print(
        f"cycles {cyc['count']} (expected {cyc['expected']}), deadline misses "
        f"{cyc['deadline_misses']} ({cyc['deadline_miss_percent']:.3f} %, goal <= 0.1 %), "
        f"skipped {cyc['skipped']}; solver budget {report['settings']['solver_budget_ms']:.1f} ms; "
        f"plan_cycle p50 {cyc['cycle_ms'].get('median', nan):.1f} ms "
        f"p99 {cyc['cycle_ms'].get('p99', nan):.1f} ms; statuses {cyc['statuses']}"
    )
    print(f"fallback reasons {cyc['fallback_reasons']}")
    print(
        f"service step ms {cyc['service_step_ms_last_window']}; stages "
        f"{json.dumps(cyc['service_stage_ms_last_window'])}"
    )
    print(
        f"messages: track frames sent {msg['tracks_sent']}, received {msg['tracks_received']} "
        f"(accepted {msg['tracks_accepted']}, rejected {msg['tracks_rejected']}, overwritten "
        f"{msg['tracks_overwritten']}); rejected in all {msg['rejected_total']}; commands lost "
        f"{msg['commands_lost']} of {msg['commands_received']}"
    )
    print(
        f"service RSS {mem['rss_after_warmup_mb']:.1f} MB after warm-up -> "
        f"{mem['rss_end_mb']:.1f} MB at the end (growth {mem['growth_mb']:+.2f} MB); "
        f"samples {mem['samples_mb']}"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2))
    if args.record is not None:
        from sinav.bench.service_table import RESULTS_PATH, record

        record(report, args.record)
        print(f"recorded as {args.record!r} in {RESULTS_PATH}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
