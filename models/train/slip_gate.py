"""The live gates and the slip-event rule, as the service runs them (server/perception/gate.rs),
with their constants read from models/slip_gate.json. Pure Python, no dependencies: the training
scripts import it, and the service's parity test (tests/slip_gate_parity.rs) runs it as a script on
the same probability sequences as the Rust rule.

As a script it reads from stdin
  {"touch_threshold": T, "slip_threshold": S, "settle_frames": N, "sequences": [{"touch": [...], "slip": [...]}]}
and writes one line of JSON per sequence: {"contact": [0/1...], "slipping": [...], "events": [...],
"first_alarm": frame or null}.
"""

import json
import math
import os
import sys

with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "slip_gate.json")) as _f:
    GATE = json.load(_f)
CONTACT, SLIP = GATE["contact"], GATE["slip"]


def _share_at(probability):
    """The touch baseline's changed share of the image at a touch probability (its logistic, inverted)."""
    d = GATE["difftouch"]
    return d["centre"] + d["width"] * math.log(probability / (1.0 - probability))


# The contact gate over the touch baseline's share, at the service's default touch threshold 0.5.
CONTACT_ON = _share_at(0.5)
CONTACT_OFF = _share_at(CONTACT["off_ratio"] * 0.5)


def settle_frames(fps=25.0):
    """Frames of contact before slip is watched: the controller's settle time at `fps`."""
    return math.ceil(GATE["settle_ms"] / 1000.0 * fps - 1e-9)


SETTLE_FRAMES = settle_frames()


def hysteresis(above_on, below_off, on_frames, off_frames):
    """Per frame, the debounced decision (Hysteresis in gate.rs): on after `on_frames` frames in a
    row above the on level, off after `off_frames` in a row below the off level."""
    active, run, out = False, 0, []
    for up, down in zip(above_on, below_off):
        run = run + 1 if (down if active else up) else 0
        if run >= (off_frames if active else on_frames):
            active, run = not active, 0
        out.append(active)
    return out


def contact_gate(share):
    """The live contact decision per frame from the touch baseline's changed share."""
    return hysteresis([s >= CONTACT_ON for s in share], [s < CONTACT_OFF for s in share],
                      CONTACT["on_frames"], CONTACT["off_frames"])


def contact_from_probability(touch, threshold):
    """The live contact decision per frame from touch probabilities."""
    return hysteresis([p >= threshold for p in touch], [p < CONTACT["off_ratio"] * threshold for p in touch],
                      CONTACT["on_frames"], CONTACT["off_frames"])


def slip_gate(prob, contact, threshold, on_frames=SLIP["on_frames"]):
    """The live slip decision per frame: decided in contact only, starting over out of contact.
    `on_frames` other than the live value is for calibrate_slip.py."""
    out, start = [False] * len(prob), None
    for t, c in enumerate(list(contact) + [False]):
        if c and start is None:
            start = t
        elif not c and start is not None:
            seg = prob[start:t]
            out[start:t] = hysteresis([p >= threshold for p in seg], [p < SLIP["off_ratio"] * threshold for p in seg],
                                      on_frames, SLIP["off_frames"])
            start = None
    return out


def slip_events(slipping, watching):
    """SlipEvents in gate.rs: each episode counts once, at its onset while watched, or when watching
    begins while it goes on."""
    counted, out = False, []
    for s, w in zip(slipping, watching):
        counts = s and w and not counted
        counted = s and (counted or counts)
        out.append(counts)
    return out


def watching(contact, settle=SETTLE_FRAMES):
    """Slip is watched once contact has lasted past the settle time (the controller's Holding)."""
    run, out = 0, []
    for c in contact:
        run = run + 1 if c else 0
        out.append(run > settle)
    return out


def first_alarm(prob, contact, threshold, on_frames=SLIP["on_frames"]):
    """The first frame where a counted slip event fires, or None (as `sixthfinger eval slip`)."""
    contact = [bool(c) for c in contact]
    events = slip_events(slip_gate(prob, contact, threshold, on_frames), watching(contact))
    return next((t for t, e in enumerate(events) if e), None)


def main():
    request = json.load(sys.stdin)
    for seq in request["sequences"]:
        contact = contact_from_probability(seq["touch"], request["touch_threshold"])
        slipping = slip_gate(seq["slip"], contact, request["slip_threshold"])
        events = slip_events(slipping, watching(contact, request["settle_frames"]))
        print(json.dumps({
            "contact": [int(c) for c in contact],
            "slipping": [int(s) for s in slipping],
            "events": [int(e) for e in events],
            "first_alarm": next((t for t, e in enumerate(events) if e), None),
        }))


if __name__ == "__main__":
    main()
