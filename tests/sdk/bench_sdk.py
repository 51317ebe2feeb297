"""The servo benchmark's baseline: ROBOTIS's Python SDK doing the driver's transactions against the
same virtual MX-64. Usage: python bench_sdk.py /dev/pts/N COUNT. Prints one JSON line (ms)."""
import json
import statistics
import sys
import time

from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

path, count = sys.argv[1], int(sys.argv[2])
port = PortHandler(path)
assert port.openPort()
port.setBaudRate(1000000)
ph = PacketHandler(2.0)


def timed(fn):
    out = []
    for i in range(count):
        t = time.perf_counter()
        fn(i)
        out.append((time.perf_counter() - t) * 1e3)
    out.sort()
    return statistics.median(out), out[int(0.99 * (len(out) - 1))]


def read(_):
    _, res, _ = ph.read4ByteTxRx(port, 1, 132)
    assert res == COMM_SUCCESS, res


def tick(i):
    res, _ = ph.write2ByteTxRx(port, 1, 102, 100 + i % 50)
    assert res == COMM_SUCCESS, res
    _, res, _ = ph.readTxRx(port, 1, 126, 21)
    assert res == COMM_SUCCESS, res


timed(read)  # warm-up
read_median, read_p99 = timed(read)
tick_median, tick_p99 = timed(tick)
print(json.dumps({"read_median_ms": read_median, "read_p99_ms": read_p99, "tick_median_ms": tick_median, "tick_p99_ms": tick_p99}))
