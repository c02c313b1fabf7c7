"""Ingest throughput: serial frame decoding, a pty line, MCAP reading.

Run ``python benchmarks/decode.py``; prints measured figures only.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
import tty
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from replay.frames import Decoder, encode_flight, encode_imu  # noqa: E402
from replay.recording import read_recording, write_recording  # noqa: E402
from service.serial_source import SerialSource  # noqa: E402


def line_bytes(seconds: float, imu_rate: int = 4000, flight_rate: int = 100) -> tuple[bytes, int]:
    """A flight's frames: IMU at ``imu_rate``, flight conditions at ``flight_rate``."""
    parts = []
    every = imu_rate // flight_rate
    n = int(seconds * imu_rate)
    for k in range(n):
        t_us = k * 1_000_000 // imu_rate
        if k % every == 0:
            parts.append(encode_flight(k // every, t_us, 300.0, 5.0e4, 60.0))
        parts.append(encode_imu(k, t_us, 0.01 * k % 1, -0.2, 3.0, -4.0))
    return b"".join(parts), n + (n + every - 1) // every


def best_of(fn, repeat=3):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_decode(data: bytes, frames: int) -> None:
    for chunk in (4096, 65536, len(data)):
        def run():
            d = Decoder()
            n = 0
            for i in range(0, len(data), chunk):
                n += len(d.feed(data[i:i + chunk]))
            n += len(d.flush())
            assert n == frames
        dt = best_of(run)
        label = "whole stream" if chunk == len(data) else f"{chunk} B reads"
        print(f"decode ({label:>12}): {frames / dt:>10,.0f} frames/s  {len(data) / dt / 1e6:6.1f} MB/s")
    noisy = bytearray(data)
    rng = np.random.default_rng(1)
    for pos in rng.integers(0, len(noisy), len(noisy) // 1000):   # one flipped byte per kB
        noisy[pos] ^= 0xFF
    d = Decoder()
    t0 = time.perf_counter()
    n = len(d.feed(bytes(noisy))) + len(d.flush())
    dt = time.perf_counter() - t0
    print(f"decode (1 flip per kB):  {n / dt:>10,.0f} frames/s  {len(noisy) / dt / 1e6:6.1f} MB/s"
          f"  ({d.stats.crc_errors} CRC errors, {d.stats.bytes_skipped} bytes skipped)")


def bench_pty(data: bytes, frames: int) -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        with SerialSource(os.ttyname(slave)) as src:
            t0 = time.perf_counter()
            view = memoryview(data)
            got = 0
            while view:                       # write and read in turns: the pty holds ~20 KB
                n = os.write(master, view[:16384])
                view = view[n:]
                got += len(src.read(0))
            while got < frames and time.perf_counter() - t0 < 60:
                got += len(src.read(0.05))
            dt = time.perf_counter() - t0
    finally:
        os.close(master)
        os.close(slave)
    print(f"pty line + SerialSource: {got / dt:>10,.0f} frames/s  {len(data) / dt / 1e6:6.1f} MB/s"
          f"  (921600 baud carries ~{92160 / 34:,.0f} IMU frames/s)")


def bench_mcap(seconds: float = 60.0) -> None:
    t = np.arange(int(seconds * 1000)) / 1000
    imu = np.column_stack([np.sin(t), np.cos(t), 3 * np.sin(2 * t), -np.cos(3 * t)])
    ft = np.arange(int(seconds * 100)) / 100
    fl = np.column_stack([300 - ft, 5e4 + ft, 60 + 0 * ft])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        t0 = time.perf_counter()
        write_recording(path, t, imu, ft, fl, {"vehicle": {"mass": 1, "inertia_lateral": 1, "inertia_roll": 1,
                                                           "diameter": 1, "ref_area": 1}})
        wt = time.perf_counter() - t0
        n = t.size + ft.size
        rt = best_of(lambda: read_recording(path))
        size = path.stat().st_size
    print(f"MCAP write: {n / wt:>10,.0f} messages/s")
    print(f"MCAP read:  {n / rt:>10,.0f} messages/s  ({n:,} messages, {size / 1e6:.1f} MB)")


def main() -> None:
    data, frames = line_bytes(30.0)
    print(f"{frames:,} frames, {len(data) / 1e6:.1f} MB (30 s of 4 kHz IMU + 100 Hz flight)")
    bench_decode(data, frames)
    part = data[: len(data) // 4]
    bench_pty(part, _count(part))
    bench_mcap()


def _count(data: bytes) -> int:
    d = Decoder()
    return len(d.feed(data)) + len(d.flush())


if __name__ == "__main__":
    main()
