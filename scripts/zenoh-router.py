#!/usr/bin/env python3
"""A Zenoh router for a fleet of pourit daemons: a router-mode session of the Zenoh engine
(zenoh-python, the same Zenoh 1.x the daemon links), so no `zenohd` build is needed. It routes,
authenticates (usrpwd / TLS) and applies access control exactly as `zenohd -c FILE` does with the
same JSON5 file (the config keys are the engine's; zenohd only adds plugins such as the REST API,
which a fleet does not need).

    python scripts/zenoh-router.py --config config/fleet/router.json5
    python scripts/zenoh-router.py --config config/fleet/router.json5 --listen tcp/0.0.0.0:7447

Relative paths inside the file (dictionary_file, certificates) resolve against the working
directory, as with zenohd. Prints `router listening on [...]` on stdout once the session is open,
then runs until SIGTERM or SIGINT (exit 0). docs/fleet.md has the set-up.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True, help="Zenoh JSON5 configuration (mode router)")
    ap.add_argument("--listen", action="append", default=[], help="endpoint(s) replacing the file's listen/endpoints")
    ap.add_argument("--connect", action="append", default=[], help="endpoint(s) replacing the file's connect/endpoints (router to router)")
    args = ap.parse_args()

    import zenoh

    conf = zenoh.Config.from_file(args.config)
    conf.insert_json5("mode", '"router"')
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    zenoh.init_log_from_env_or("warn")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    session = zenoh.open(conf)
    print(f"router listening on {conf.get_json('listen/endpoints')} (zid {session.info.zid()})", flush=True)
    while not stop.wait(0.5):
        pass
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
