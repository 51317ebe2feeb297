"""Conformance of our virtual MX-64 with ROBOTIS's official Python SDK (dynamixel-sdk).

Usage: python conformance.py /dev/pts/N [ID]

The SDK is an independent implementation of Protocol 2.0: where it and the virtual servo disagree,
the servo is wrong. Every check prints a line; the last line is a JSON summary; the exit status is
non-zero when any check failed.
"""
import json
import sys

from dynamixel_sdk import (COMM_RX_TIMEOUT, COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler,
                           PortHandler)

ERR_RANGE, ERR_LIMIT, ERR_ACCESS, ERR_CRC, ERR_RESULT = 4, 6, 7, 3, 1

path = sys.argv[1]
dxl_id = int(sys.argv[2]) if len(sys.argv) > 2 else 1
port = PortHandler(path)
assert port.openPort(), f"cannot open {path}"
port.setBaudRate(1000000)
ph = PacketHandler(2.0)
results = []


def check(name, ok, detail=""):
    results.append((name, bool(ok)))
    print(("ok   " if ok else "FAIL ") + name + (f"  ({detail})" if detail else ""), flush=True)


def write(size, addr, value):
    fn = {1: ph.write1ByteTxRx, 2: ph.write2ByteTxRx, 4: ph.write4ByteTxRx}[size]
    return fn(port, dxl_id, addr, value & ((1 << (8 * size)) - 1))


def read(size, addr, signed=False):
    fn = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx, 4: ph.read4ByteTxRx}[size]
    value, res, err = fn(port, dxl_id, addr)
    if signed and value >= 1 << (8 * size - 1):
        value -= 1 << (8 * size)
    return value, res, err


model, res, err = ph.ping(port, dxl_id)
check("ping answers with model 311", res == COMM_SUCCESS and err == 0 and model == 311, f"model={model} res={res} err={err}")
_, res, _ = ph.ping(port, (dxl_id + 1) % 253)
check("ping of an absent ID times out", res == COMM_RX_TIMEOUT, f"res={res}")
fw, res, _ = read(1, 6)
check("firmware version readable", res == COMM_SUCCESS and fw >= 39, f"fw={fw}")

# The registers the driver writes at init (torque off first: they are EEPROM).
res, err = write(1, 64, 0)
check("torque off", res == COMM_SUCCESS and err == 0)
for name, size, addr, value in [("return delay time", 1, 9, 0), ("operating mode 5", 1, 11, 5),
                                ("current limit", 2, 38, 1200), ("temperature limit", 1, 31, 75)]:
    res, err = write(size, addr, value)
    back, res2, _ = read(size, addr)
    check(f"write/read {name}", res == COMM_SUCCESS and err == 0 and res2 == COMM_SUCCESS and back == value,
          f"wrote {value}, read {back}, err={err}")
for name, size, addr, value in [("profile acceleration", 4, 108, 100), ("profile velocity", 4, 112, 200),
                                ("torque enable", 1, 64, 1), ("goal current", 2, 102, 300),
                                ("goal position", 4, 116, 2500)]:
    res, err = write(size, addr, value)
    back, res2, _ = read(size, addr)
    check(f"write/read {name}", res == COMM_SUCCESS and err == 0 and back == value, f"wrote {value}, read {back}, err={err}")

# Present values the driver reads once per tick, as one block.
data, res, err = ph.readTxRx(port, dxl_id, 126, 21)
check("status block read (126, 21 bytes)", res == COMM_SUCCESS and err == 0 and len(data) == 21, f"len={len(data)}")
temp, res, _ = read(1, 146)
check("present temperature plausible", res == COMM_SUCCESS and 15 <= temp <= 80, f"{temp} °C")
volt, res, _ = read(2, 144)
check("present input voltage 12.0 V", res == COMM_SUCCESS and volt == 120, f"{volt}")
cur, res, _ = read(2, 126, signed=True)
check("present current readable (signed)", res == COMM_SUCCESS and -2000 < cur < 2000, f"{cur}")

# Error replies.
res, err = write(1, 11, 3)
check("EEPROM write with torque on: access error", res == COMM_SUCCESS and err & 0x7F == ERR_ACCESS, f"err={err}")
res, err = write(2, 102, 1300)
check("goal current above current limit: data limit error", err & 0x7F == ERR_LIMIT, f"err={err}")
res, err = write(4, 116, 2_000_000)
check("goal position out of range: data range error", err & 0x7F == ERR_RANGE, f"err={err}")
res, err = write(2, 126, 5)
check("write to read-only present current: access error", err & 0x7F == ERR_ACCESS, f"err={err}")
packet = [0xFF, 0xFF, 0xFD, 0x00, dxl_id, 0x03, 0x00, 0x01, 0x00, 0x00]  # PING with a wrong CRC
port.clearPort()
port.writePort(packet)
port.setPacketTimeout(11)
rx, res = ph.rxPacket(port, False)
check("corrupted instruction: CRC error reply", res == COMM_SUCCESS and len(rx) >= 9 and rx[8] & 0x7F == ERR_CRC,
      f"res={res} rx={rx}")

# Sync write and sync read, as a multi-servo controller would use them.
sw = GroupSyncWrite(port, ph, 102, 2)
sw.addParam(dxl_id, [0x2C, 0x01])  # 300
res = sw.txPacket()
back, _, _ = read(2, 102)
check("sync write of goal current", res == COMM_SUCCESS and back == 300, f"read {back}")
sr = GroupSyncRead(port, ph, 126, 21)
sr.addParam(dxl_id)
res = sr.txRxPacket()
ok = res == COMM_SUCCESS and sr.isAvailable(dxl_id, 146, 1)
check("sync read of the status block", ok, f"res={res}")
if ok:
    check("sync read temperature matches a plain read", abs(sr.getData(dxl_id, 146, 1) - read(1, 146)[0]) <= 1)

res, err = ph.reboot(port, dxl_id)
torque, _, _ = read(1, 64)
check("reboot answers and leaves torque off", res == COMM_SUCCESS and err == 0 and torque == 0, f"torque={torque}")
mode, _, _ = read(1, 11)
check("EEPROM survives a reboot", mode == 5, f"mode={mode}")

port.closePort()
failed = [n for n, ok in results if not ok]
print(json.dumps({"checks": len(results), "failed": failed}))
sys.exit(1 if failed else 0)
