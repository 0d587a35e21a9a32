#!/usr/bin/env python3
"""Decode a file of concatenated MAVLink 2 frames with pymavlink and print one JSON object per
message. Used by tests/pymavlink_decode.rs to check our bytes against an independent decoder.

    pip install pymavlink
    python3 scripts/decode_mavlink.py FRAMES.bin
"""
import json
import math
import sys

from pymavlink.dialects.v20 import common as mavlink


def clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, (list, tuple)):
        return [clean(x) for x in v]
    return v


def main():
    data = open(sys.argv[1], "rb").read()
    m = mavlink.MAVLink(None)
    m.robust_parsing = False
    msgs = m.parse_buffer(data) or []
    for msg in msgs:
        d = {k: clean(v) for k, v in msg.to_dict().items()}
        d["_srcSystem"] = msg.get_srcSystem()
        d["_srcComponent"] = msg.get_srcComponent()
        print(json.dumps(d))


if __name__ == "__main__":
    main()
