#!/usr/bin/env python3
"""A Foxglove WebSocket client for the bridge benchmark: connects to a `tdcctl foxglove`
bridge, subscribes to a topic, counts the messages it receives until the bridge closes
or --seconds pass, and prints the count (on the `websockets` package).

usage: ws_subscribe.py URL [--topic /tdc/state] [--seconds S]
"""
import argparse
import json
import sys
import time

from websockets.sync.client import connect


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("--topic", default="/tdc/state")
    ap.add_argument("--seconds", type=float, default=60.0)
    a = ap.parse_args()
    deadline = time.monotonic() + a.seconds
    # The bridge may still be starting: try for 5 s.
    for _ in range(50):
        try:
            ws = connect(a.url, subprotocols=["foxglove.sdk.v1"], open_timeout=1)
            break
        except OSError:
            time.sleep(0.1)
    else:
        print(f"{a.url}: no bridge", file=sys.stderr)
        return 1
    received, subscribed = 0, False
    with ws:
        while time.monotonic() < deadline:
            try:
                m = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break
            except Exception:  # the bridge closed: the run ended
                break
            if isinstance(m, str):
                msg = json.loads(m)
                if msg.get("op") == "advertise" and not subscribed:
                    for ch in msg.get("channels", []):
                        if ch.get("topic") == a.topic:
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": 1, "channelId": ch["id"]}]}))
                            subscribed = True
            elif m[:1] == b"\x01":  # a message data frame
                received += 1
    print(f"{a.url} {a.topic}: {received} messages")
    return 0 if subscribed and received > 0 else 1


if __name__ == "__main__":
    sys.exit(main())
