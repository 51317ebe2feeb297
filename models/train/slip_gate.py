"""The live gates and the slip-event rule, as the service runs them (server/perception/gate.rs),
with their constants read from models/slip_gate.json. Pure Python, no dependencies: the training
scripts import it, and the service's parity test (tests/slip_gate_parity.rs) runs it as a script on
the same probability sequences as the Rust rule.

A slip detector may be sure of a frame on its own (SlipDetector::is_sure): the feature GRU of a
rating of GATE["gru_sure"] or more, or of GATE["gru_nearly_sure"] or more on a frame whose own
motion features say slip (gru_is_sure, sure_frames), the fused detector when its GRU is (and its
rating of that frame is then the GRU's). Such a frame at or over the threshold, whose own touch rating is
at or over the touch threshold, turns slip on at once, and starts slip being watched while the grip
settles.

As a script it reads from stdin
  {"touch_threshold": T, "slip_threshold": S, "settle_frames": N,
   "sequences": [{"touch": [...], "slip": [...], "sure": [0/1...] (optional)}]}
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


# The columns of a frame's features (perception::features::NAMES) the sure rule reads.
CONTACT_SHARE, COMMON_MOTION, IMPRINT_MOTION = 0, 2, 12
FEATURE_NAMES = {CONTACT_SHARE: "contact_share", COMMON_MOTION: "common_motion", IMPRINT_MOTION: "imprint_motion"}


def gru_is_sure(gru, features):
    """Per frame, whether the feature GRU is sure of its rating `gru` (LearnedSlip::is_sure): at
    GATE["gru_sure"] (slip_gru::SURE), or at GATE["gru_nearly_sure"] (slip_gru::NEARLY_SURE) where
    the frame's own motion says slip: the markers' common motion or the imprint's motion over them
    at GATE["slip_motion_px"]. `features`: the frames' feature rows, in NAMES order."""
    sure, nearly, px = GATE["gru_sure"], GATE["gru_nearly_sure"], GATE["slip_motion_px"]
    return [p >= sure or (p >= nearly and (f[COMMON_MOTION] >= px["markers"] or f[IMPRINT_MOTION] >= px["imprint"]))
            for p, f in zip(gru, features)]


def sure_frames(gru, features):
    """Per frame, whether the feature GRU is sure of the slip on a frame that shows touch itself:
    its rating `gru` sure (gru_is_sure) and the touch baseline's changed share (the features'
    first column) at touch probability 0.5 (the training's touch rating, as for its contact gate;
    the gate's own-touch rule in gate.rs)."""
    return [s and f[CONTACT_SHARE] >= CONTACT_ON for s, f in zip(gru_is_sure(gru, features), features)]


def hysteresis(above_on, below_off, on_frames, off_frames, turn_on=None):
    """Per frame, the debounced decision (Hysteresis in gate.rs): on after `on_frames` frames in a
    row above the on level, off after `off_frames` in a row below the off level; on at once where
    `turn_on` says so."""
    active, run, out = False, 0, []
    for t, (up, down) in enumerate(zip(above_on, below_off)):
        if turn_on is not None and turn_on[t]:
            active, run = True, 0
        else:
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


def slip_decisions(prob, contact, threshold, on_frames=SLIP["on_frames"], sure=None):
    """The live slip decision per frame, and where a sure frame turned it on (Percept::sure):
    decided in contact only, starting over out of contact. `sure`: the detector's per-frame
    sureness, None for a detector that is never sure. `on_frames` other than the live value is
    for calibrate_slip.py."""
    slipping, sure_on, start = [False] * len(prob), [False] * len(prob), None
    for t, c in enumerate(list(contact) + [False]):
        if c and start is None:
            start = t
        elif not c and start is not None:
            seg = prob[start:t]
            if sure is not None:
                sure_on[start:t] = [bool(s) and p >= threshold for p, s in zip(seg, sure[start:t])]
            slipping[start:t] = hysteresis([p >= threshold for p in seg],
                                           [p < SLIP["off_ratio"] * threshold for p in seg],
                                           on_frames, SLIP["off_frames"], sure_on[start:t])
            start = None
    return slipping, sure_on


def slip_gate(prob, contact, threshold, on_frames=SLIP["on_frames"], sure=None):
    """The live slip decision per frame (slip_decisions without where sure frames were)."""
    return slip_decisions(prob, contact, threshold, on_frames, sure)[0]


def slip_events(slipping, watching):
    """SlipEvents in gate.rs: each episode counts once, at its onset while watched, or when watching
    begins while it goes on."""
    counted, out = False, []
    for s, w in zip(slipping, watching):
        counts = s and w and not counted
        counted = s and (counted or counts)
        out.append(counts)
    return out


def watching(contact, settle=SETTLE_FRAMES, sure_on=None):
    """Slip is watched once contact has lasted past the settle time, or from a frame the detector
    was sure of while it settled (`sure_on`), while contact lasts (the controller's Holding)."""
    run, watched, out = 0, False, []
    for t, c in enumerate(contact):
        run = run + 1 if c else 0
        watched = bool(c) and (watched or run > settle or (sure_on is not None and sure_on[t]))
        out.append(watched)
    return out


def first_alarm(prob, contact, threshold, on_frames=SLIP["on_frames"], sure=None):
    """The first frame where a counted slip event fires, or None (as `sixthfinger eval slip`).
    `sure`: as slip_decisions."""
    contact = [bool(c) for c in contact]
    slipping, sure_on = slip_decisions(prob, contact, threshold, on_frames, sure)
    events = slip_events(slipping, watching(contact, sure_on=sure_on))
    return next((t for t, e in enumerate(events) if e), None)


def main():
    request = json.load(sys.stdin)
    for seq in request["sequences"]:
        contact = contact_from_probability(seq["touch"], request["touch_threshold"])
        sure = seq.get("sure")
        if sure is not None:  # a frame is sure of a slip only where it shows touch itself
            sure = [bool(s) and t >= request["touch_threshold"] for s, t in zip(sure, seq["touch"])]
        slipping, sure_on = slip_decisions(seq["slip"], contact, request["slip_threshold"], sure=sure)
        events = slip_events(slipping, watching(contact, request["settle_frames"], sure_on))
        print(json.dumps({
            "contact": [int(c) for c in contact],
            "slipping": [int(s) for s in slipping],
            "events": [int(e) for e in events],
            "first_alarm": next((t for t, e in enumerate(events) if e), None),
        }))


if __name__ == "__main__":
    main()
