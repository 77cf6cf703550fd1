"""One wrk run of the service benchmark and what it measured (see ``benchmarks/service.py``)."""

from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from pathlib import Path

from service_processes import children_cpu, machine_idle

from loadtests.processes import (
    cpu_seconds,
)

SCRIPT = Path(__file__).resolve().parent / "service" / "wrk.lua"


# -- one wrk run --------------------------------------------------------------------------------


@dataclass
class WrkRun:
    requests: int
    seconds: float  # the time the generator was sending (shorter if a reward pool ran out)
    p50_ms: float
    p99_ms: float
    errors: dict[str, int]
    issued: list[int]  # per wrk thread: the last event id number it sent
    wrk_cpu: float  # CPU seconds of the wrk process
    cpu: dict[str, float]  # CPU seconds per component ("api <pid>": per API process)
    idle: float  # share of the machine's CPU left idle during the run


def run_wrk(
    url: str,
    args: list[str],
    connections: int,
    threads: int,
    duration: int,
    generator_cpu: int | None,
    components: dict[str, list[int]],
) -> WrkRun:
    threads = min(threads, connections)
    command = [
        "wrk",
        f"-t{threads}",
        f"-c{connections}",
        f"-d{duration}s",
        "--timeout",
        "10s",
        "-s",
        str(SCRIPT),
        url,
        "--",
        *args,
    ]
    if generator_cpu is not None:
        command = ["taskset", "-c", str(generator_cpu), *command]

    def sample() -> dict[str, float]:
        cpu = {
            name: sum(cpu_seconds(p, reaped=False) for p in pids)
            for name, pids in components.items()
        }
        redis_pids = components.get("redis", [])
        cpu["redis forks"] = sum(cpu_seconds(p) - cpu_seconds(p, reaped=False) for p in redis_pids)
        cpu.update({f"api {pid}": cpu_seconds(pid, reaped=False) for pid in components["api"]})
        return cpu

    before = sample()
    idle0, total0 = machine_idle()
    children0 = children_cpu()  # the servers are not reaped meanwhile: this is wrk's alone
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    stdout, stderr = process.communicate()
    wrk_cpu = children_cpu() - children0
    idle1, total1 = machine_idle()
    after = sample()
    lines = [line for line in stdout.decode().splitlines() if line.startswith("RESULT ")]
    if process.returncode != 0 or not lines:
        raise RuntimeError(f"wrk failed ({process.returncode}): {stderr.decode()}{stdout.decode()}")
    result = json.loads(lines[-1].removeprefix("RESULT "))
    seconds = result["duration_us"] / 1e6
    stops = [t["stopped_at"] - t["started_at"] for t in result["threads"] if t["stopped_at"] > 0]
    if stops:  # a reward pool ran out: rate over the time the threads actually sent
        seconds = min(seconds, max(stops))
    return WrkRun(
        requests=result["requests"],
        seconds=seconds,
        p50_ms=result["p50_us"] / 1e3,
        p99_ms=result["p99_us"] / 1e3,
        errors={k: v for k, v in result["errors"].items() if v},
        issued=[t["issued"] for t in sorted(result["threads"], key=lambda t: t["tid"])],
        wrk_cpu=wrk_cpu,
        cpu={name: after[name] - before[name] for name in before},
        idle=(idle1 - idle0) / max(total1 - total0, 1e-9),
    )
