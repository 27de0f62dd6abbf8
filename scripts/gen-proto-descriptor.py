#!/usr/bin/env python3
"""Compiles proto/pourit/v1/pourit.proto into the binary FileDescriptorSet stored in MCAP schema
records (proto/pourit/v1/pourit.fds), with the protoc bundled in the `grpcio-tools` wheel.

    python scripts/gen-proto-descriptor.py            # rewrite the .fds
    python scripts/gen-proto-descriptor.py --check    # exit 1 if the committed .fds differs

The set holds only pourit.proto (it imports nothing), without source info, so the bytes depend
only on the .proto text and protoc's descriptor encoding.
"""
import argparse
import pathlib
import sys
import tempfile

REPO = pathlib.Path(__file__).resolve().parent.parent
PROTO_ROOT = REPO / "proto"
PROTO = "pourit/v1/pourit.proto"
FDS = PROTO_ROOT / "pourit/v1/pourit.fds"


def compile_descriptor() -> bytes:
    from grpc_tools import protoc

    with tempfile.TemporaryDirectory() as d:
        out = pathlib.Path(d) / "pourit.fds"
        rc = protoc.main(["protoc", f"-I{PROTO_ROOT}", f"--descriptor_set_out={out}", PROTO])
        if rc != 0:
            raise SystemExit(f"protoc failed on {PROTO} (exit {rc})")
        return out.read_bytes()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true")
    a = ap.parse_args()
    data = compile_descriptor()
    if a.check:
        if not FDS.is_file() or FDS.read_bytes() != data:
            print(f"{FDS} is out of date: run python scripts/gen-proto-descriptor.py", file=sys.stderr)
            return 1
        print(f"{FDS.relative_to(REPO)} matches {PROTO}")
        return 0
    FDS.write_bytes(data)
    print(f"wrote {FDS.relative_to(REPO)} ({len(data)} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
