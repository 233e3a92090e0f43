"""Micro-benchmark of the shared-memory layer (not a test).

Prints the writer's cost per record for each accepted record form, the reader's bulk throughput
(alone, and against a concurrent writer process at full speed), and the cost of the per-tick
status and command calls. Run from the project root::

    .venv/bin/python benchmarks/bench_shm.py [--records N] [--json]
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing
import multiprocessing.synchronize
import os
import time
import timeit
import uuid
from collections.abc import Callable
from typing import Any

from control_core.runtime.shm import (
    CommandChannel,
    CommandKind,
    RingReader,
    StatusBlock,
    TelemetryRing,
    cleanup,
    segment_names,
)
from control_core.runtime.telemetry import empty_records


def per_call_us(func: Callable[[], object], number: int) -> float:
    """Best of five runs of ``number`` calls, in µs per call."""
    return min(timeit.repeat(func, number=number, repeat=5)) / number * 1e6


def _free_running_writer(name: str, seconds: float, ready: multiprocessing.synchronize.Event) -> None:
    row = empty_records(1).reshape(())
    ring = TelemetryRing.create(name, 65_536)
    ready.set()
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        for _ in range(1000):
            ring.write(row)
    ring.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=100_000, help="records per timing run")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    n = args.records
    names = segment_names(f"r2rbench_{os.getpid()}_{uuid.uuid4().hex[:6]}")
    result: dict[str, float] = {}
    try:
        with TelemetryRing.create(names.ring, 65_536) as ring, RingReader.attach(names.ring) as reader:
            record = empty_records(1)
            forms: dict[str, Any] = {
                "0d_array": record.reshape(()),
                "void": record[0],
                "1_element_array": record,
                "tuple": tuple(record[0].tolist()),
            }
            for label, form in forms.items():
                result[f"write_us_{label}"] = per_call_us(functools.partial(ring.write, form), n)
            reader.read_new(65_536)
            for _ in range(60_000):
                ring.write(forms["0d_array"])
            start = time.perf_counter()
            got = 0
            while got < 60_000:
                got += len(reader.read_new(4096)[0])
            result["read_records_per_s_uncontended"] = got / (time.perf_counter() - start)
        cleanup([names.ring])

        fork = multiprocessing.get_context("fork")
        ready = fork.Event()
        writer = fork.Process(target=_free_running_writer, args=(names.ring + "w", 1.0, ready))
        writer.start()
        ready.wait(10)
        with RingReader.attach(names.ring + "w", start="latest") as reader:
            got = skipped = 0
            start = time.perf_counter()
            while time.perf_counter() - start < 0.5:
                records, lost = reader.read_new(4096)
                got += len(records)
                skipped += lost
            elapsed = time.perf_counter() - start
        writer.join(10)
        result["read_records_per_s_vs_free_running_writer"] = got / elapsed
        result["writer_records_per_s_free_running"] = (got + skipped) / elapsed

        with StatusBlock.create(names.status) as status:
            result["status_beat_worker_us"] = per_call_us(lambda: status.beat_worker(1), n)
            result["status_update_us"] = per_call_us(lambda: status.update(deadline_misses=3), n // 10)
            result["status_snapshot_us"] = per_call_us(status.snapshot, n // 10)
        with CommandChannel.create(names.commands) as supervisor, CommandChannel.attach(names.commands) as worker:
            result["command_poll_empty_us"] = per_call_us(worker.poll, n)

            def round_trip() -> None:
                command_id = supervisor.send(CommandKind.START, {"recipe": "paper-fig9"})
                for command in worker.poll():
                    worker.ack(command.command_id, True, "ok")
                supervisor.wait_result(command_id, 1.0)

            result["command_round_trip_same_process_us"] = per_call_us(round_trip, n // 100)
    finally:
        cleanup([*names.all(), names.ring + "w"])

    if args.json:
        print(json.dumps({k: round(v, 3) for k, v in result.items()}))
    else:
        for key, value in result.items():
            print(f"{key:45s} {value:14,.3f}")


if __name__ == "__main__":
    main()
