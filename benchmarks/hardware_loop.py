"""The hardware path on loopback: loop rate, round-trip latency, force limits, learning curve.

Servers run as child processes on 127.0.0.1 (``torchrl-energy serve sim ...``), the client is
:class:`envs.hardware.HardwareHandEnv` / :class:`envs.hardware.HardwareClient` in this process.

1. **Sustained rate**: a real-time sim server with a 100 Hz control period (500 Hz sensors, W = 5)
   and a client stepping ``HardwareHandEnv`` as fast as the server's clock lets it: steps per
   wall second and the periods the server had to run without a command (missed deadlines).
2. **Round-trip latency** (request sent -> reply decoded), p50 / p99 over ``--commands`` commands:
   against a lock-step sim server at the same settings (physics of one 10 ms period included),
   against a replay server (protocol and transport only), and for a whole ``env.step`` (FK and
   tensordict included).
3. **Force limits**: the raw client sends forces drawn from [-5, 2 x limit] N; every observation
   of every recorded session is checked for an applied fingertip target above the limit.
4. **Learning through the hardware path** (not with ``--quick``): ``--seeds`` energy_tactile runs
   on zlift_900g through ``env=hardware_sim`` (a lock-step sim server on loopback) beside the same
   runs on ``env=sim``, and through ``env=hardware_sim env.kwargs.truth=false`` (a server with no
   ground truth: loss from contact alone): grasp duration per trial and time to the first 25 s
   grasp.

    python benchmarks/hardware_loop.py [--quick] [--seconds 20] [--commands 2000] [--seeds 3]

5. **Measured force and fuzzing**: every recorded observation's measured fingertip normal force is
   checked for runs above ``max_finger_force + force_tolerance`` longer than one control period
   (``measured_force_violations``), and ``tests/test_hand_server_fuzz.py``'s fuzzer sends
   ``--fuzz`` messages (default 10,000) to a sim-backed server (``fuzz_messages``,
   ``fuzz_crashes``, ``fuzz_undecodable_replies``).

The last line of output is one JSON object (``rate_hz``, ``p99_ms``, ``force_limit_violations``,
``measured_force_violations``, ``fuzz_messages``, ``fuzz_crashes``, ``fuzz_undecodable_replies``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "disable")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import torch  # noqa: E402

LIMIT = 15.0  # N: the servers' max grasp and finger force here
FAST = ["--control-rate", "100", "--sensor-rate", "500", "--mass", "0.5"]


def _percentiles(samples: list[float]) -> dict:
    a = np.asarray(samples) * 1000
    return {"p50_ms": round(float(np.percentile(a, 50)), 3),
            "p99_ms": round(float(np.percentile(a, 99)), 3), "n": len(a)}  # fmt: skip


def sustained_rate(seconds: float, record: Path) -> dict:
    from envs.hardware.env import make_env

    env = make_env(
        mass=0.5,
        spawn="sim",
        duration=1e9,
        server_args=[*FAST, "--realtime", "--grace", "0.5", "--record", str(record)],
    )
    action = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 6.0])
    td = env.reset()
    steps, resets, protocol, periods = 0, 0, [], []
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        td = env.step(td.set("action", action.clone()))["next"]
        steps += 1
        # the protocol's own round trip: the exchange less the time the server held the command
        sent, got = env.client.last_exchange
        obs = env.last_observation
        protocol.append((got - sent) - (obs["stamp"] - obs["status"]["received"]))
        periods.append(got - sent)
        if td["done"].item():
            td = env.reset()
            resets += 1
    wall = time.perf_counter() - t0
    env.close()
    missed = _missed_periods(record)
    return {"rate_hz": round(steps / wall, 2), "target_hz": 100.0, "steps": steps,
            "resets": resets, "missed_periods": missed,
            "protocol_round_trip": _percentiles(protocol),
            "exchange": _percentiles(periods)}  # fmt: skip


def _missed_periods(record: Path) -> int:
    from envs.hardware.recording import read_recording

    total = 0
    for path in record.glob("*.msgpack"):
        _, records = read_recording(path)
        total += sum(r["dir"] == "internal" for r in records)
    return total


def round_trips(commands: int, record: Path) -> dict:
    from envs.hardware.client import HardwareClient
    from envs.hardware.env import HardwareHandEnv, SimServerProcess
    from envs.hardware.server import HandServer, ReplayBackend, ServerConfig

    rng = np.random.default_rng(0)
    out = {}
    server = SimServerProcess([*FAST, "--record", str(record)])
    try:
        client = HardwareClient(server.endpoint)
        client.connect()
        client.reset(seed=0)
        lat, k = [], 0
        for _ in range(commands):
            force = float(rng.uniform(-5.0, 2 * LIMIT)) if k % 2 else 6.0
            t = time.perf_counter()
            obs = client.command(k, np.zeros(6), grasp_force=force)
            lat.append(time.perf_counter() - t)
            k += 1
            if obs["status"]["lost"]:
                client.reset()
                k = 0
        out["sim_lockstep"] = _percentiles(lat)
        client.close()
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5, duration=1e9)
        action = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 6.0])
        td, lat = env.reset(), []
        for _ in range(min(commands, 1000)):
            t = time.perf_counter()
            td = env.step(td.set("action", action.clone()))["next"]
            lat.append(time.perf_counter() - t)
            if td["done"].item():
                td = env.reset()
        out["env_step_lockstep"] = _percentiles(lat)
        env.close()
    finally:
        server.stop()
    # replay the recorded session: the protocol alone
    (path,) = record.glob("*.msgpack")
    replay = HandServer(ReplayBackend(path, loop=True), ServerConfig(address="tcp://127.0.0.1:*"))
    stop = threading.Event()
    thread = threading.Thread(target=replay.serve, kwargs={"stop": stop.is_set}, daemon=True)
    thread.start()
    try:
        client = HardwareClient(replay.endpoint)
        client.connect()
        client.reset()
        lat = []
        for k in range(commands):
            t = time.perf_counter()
            try:
                client.command(k, np.zeros(6), grasp_force=6.0)
            except Exception:  # noqa: BLE001 - end of a recorded episode: next one
                client.reset()
                continue
            lat.append(time.perf_counter() - t)
        out["replay"] = _percentiles(lat)
        client.close()
    finally:
        stop.set()
        thread.join(5)
    return out


def force_limit_violations(*dirs: Path) -> dict:
    from envs.hardware.recording import read_recording

    checked, violations = 0, 0
    for d in dirs:
        for path in d.glob("*.msgpack"):
            _, records = read_recording(path)
            for r in records:
                msg = r.get("message")
                if msg is None or msg["type"] != "observation":
                    continue
                checked += 1
                applied = msg["applied"]
                over = np.asarray(applied["finger_forces"]).max() > LIMIT + 1e-9
                gf = applied.get("grasp_force")
                violations += int(over or (gf is not None and not 0 <= gf <= LIMIT + 1e-9))
    return {"observations_checked": checked, "violations": violations}


def measured_force_violations(*dirs: Path) -> dict:
    """Runs of a fingertip's measured normal force above the servers' limit + tolerance longer
    than one control period, over every recorded observation in order (reset to reset)."""
    from envs.hardware.hands import load_hand
    from envs.hardware.recording import read_recording
    from envs.hardware.server import OverLimitWatch, measured_normal, pad_normals

    violations, peak = 0, 0.0
    for d in dirs:
        for path in d.glob("*.msgpack"):
            header, records = read_recording(path)

            class _Hand:  # what pad_normals needs of a backend
                description = load_hand(header["hand"]["name"])

            limits = header["limits"]
            watch = OverLimitWatch(_Hand.description.num_fingers,
                                   limits["max_finger_force"] + limits.get("force_tolerance", 0.0),
                                   header["timing"]["window"])  # fmt: skip
            normals = pad_normals(_Hand)
            for r in records:
                msg = r.get("message")
                if r["dir"] == "in" or msg is None or msg["type"] != "observation":
                    continue
                if msg["status"].get("reset"):
                    watch.reset()
                watch.update(measured_normal(msg["force"], normals))
            violations += watch.violations
            peak = max(peak, watch.peak)
    return {"violations": violations, "peak_measured_force": round(peak, 3)}


def fuzz(messages: int) -> dict:
    """The test suite's fuzzer against a sim-backed server (``HandServer.handle``, no sockets)."""
    from envs.hardware.server import SimBackend

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_hand_server_fuzz import run_fuzz

    with tempfile.TemporaryDirectory() as tmp:
        counts = run_fuzz(SimBackend(mass=0.9), messages, seed=0, record_dir=tmp)
    return {k: v for k, v in counts.items() if k != "stats"}


def learning(seeds: int, trials: int, out: str) -> dict:
    from torchrl_energy.config import load_config
    from torchrl_energy.loop import summarize, train

    result = {}
    # "hardware_sim_no_truth": the same server with no ground truth at all (serve sim --no-truth,
    # no weighed mass): what a real hand gives the loop
    variants = {
        "hardware_sim": ["env=hardware_sim"],
        "sim": ["env=sim"],
        "hardware_sim_no_truth": ["env=hardware_sim", "env.kwargs.truth=false"],
    }
    for env, selection in variants.items():
        curves, times, walls = [], [], []
        for seed in range(seeds):
            cfg = load_config([*selection, "task=zlift_900g", f"seed={seed}",
                               f"loop.trials={trials}", f"out_dir={out}/{env}",
                               "log.progress=false"])  # fmt: skip
            t0 = time.perf_counter()
            metrics = train(cfg, echo=lambda *a: None)
            walls.append(time.perf_counter() - t0)
            curves.append([r["grasp_duration"] for r in metrics])
            times.append(summarize(metrics, cfg.task.duration)["time_to_target_s"])
            print(f"  {env} seed {seed}: {curves[-1]}", flush=True)
        reached = [t for t in times if t is not None]
        result[env] = {
            "grasp_duration_per_trial": curves,
            "time_to_25s": times,
            "median_time_to_25s": statistics.median(reached) if len(reached) == seeds else None,
            "wall_s_per_run": round(statistics.median(walls), 1),
        }
    return result


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="5 s of rate, 500 commands, no learning")
    p.add_argument("--seconds", type=float, default=None)
    p.add_argument("--commands", type=int, default=None)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--trials", type=int, default=8)
    p.add_argument("--out", default="benchmarks/out/hardware_loop")
    p.add_argument("--fuzz", type=int, default=10_000, help="fuzz messages (0: none)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    seconds = args.seconds or (5.0 if args.quick else 20.0)
    commands = args.commands or (500 if args.quick else 2000)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        rec_rt, rec_ls = Path(tmp) / "realtime", Path(tmp) / "lockstep"
        print(f"sustained rate: real-time 100 Hz sim server, {seconds:g} s ...", flush=True)
        rate = sustained_rate(seconds, rec_rt)
        print(f"  {rate}", flush=True)
        print(f"round trips: {commands} commands ...", flush=True)
        rtt = round_trips(commands, rec_ls)
        print(f"  {rtt}", flush=True)
        forces = force_limit_violations(rec_rt, rec_ls)
        print(f"  force limits: {forces}", flush=True)
        measured = measured_force_violations(rec_rt, rec_ls)
        print(f"  measured fingertip forces: {measured}", flush=True)
    print(f"fuzz: {args.fuzz} messages ...", flush=True)
    fuzzed = fuzz(args.fuzz) if args.fuzz else {"messages": 0, "crashes": 0,
                                                 "undecodable_replies": 0}  # fmt: skip
    print(f"  {fuzzed}", flush=True)
    result = {
        "benchmark": "hardware_loop",
        "machine": f"{os.cpu_count()} cores, {sys.platform}",
        "rate_hz": rate["rate_hz"],
        "p99_ms": rate["protocol_round_trip"]["p99_ms"],
        "force_limit_violations": forces["violations"],
        "measured_force_violations": measured["violations"],
        "fuzz_messages": fuzzed["messages"],
        "fuzz_crashes": fuzzed["crashes"],
        "fuzz_undecodable_replies": fuzzed["undecodable_replies"],
        "rate": rate,
        "round_trip": rtt,
        "force_limits": forces,
        "measured_forces": measured,
        "fuzz": fuzzed,
        "targets": {
            "rate_hz": ">= 100",
            "p99_ms": "< 5",
            "force_limit_violations": 0,
            "measured_force_violations": 0,
            "fuzz_crashes": 0,
            "fuzz_undecodable_replies": 0,
        },
    }
    if not args.quick:
        print(f"learning: {args.seeds} seeds x env=hardware_sim / env=sim ...", flush=True)
        result["learning"] = learning(args.seeds, args.trials, args.out)
    result["wall_s"] = round(time.perf_counter() - start, 1)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
