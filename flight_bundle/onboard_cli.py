"""The ``flight-bundle`` command line (argparse: the onboard image carries no typer or rich).

    flight-bundle verify BUNDLE
    flight-bundle serve BUNDLE --telemetry SOURCE --exchange DIR --outbox DIR
    flight-bundle health [--heartbeat FILE] [--max-age S]

Errors print one line to stderr and exit 2 (a traceback only with ``--debug``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from schemas.errors import PipelineError, TelemetryError


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flight-bundle",
        description="Onboard runtime of a flight bundle: verify it, or serve recommendations.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)
    verify = sub.add_parser("verify", help="check every file's sha256 and the specs")
    verify.add_argument("bundle", type=Path, help="bundle directory or .tar.zst archive")
    serve = sub.add_parser("serve", help="translate telemetry, infer, recommend, downlink")
    serve.add_argument("bundle", type=Path, help="bundle directory or .tar.zst archive")
    serve.add_argument(
        "--telemetry", required=True,
        help="udp:PORT or tcp:PORT on localhost (udp:0.0.0.0:PORT: every interface, for a "
        "container), or a .csv / .jsonl file to replay",
    )
    serve.add_argument("--exchange", type=Path, default=None, help="drop-in update directory")
    serve.add_argument("--outbox", type=Path, required=True, help="downlink outbox directory")
    serve.add_argument(
        "--outbox-format", choices=("ccsds", "jsonl"), default="ccsds",
        help="ccsds: downlink packets (default); jsonl: decisions.jsonl/events.jsonl (debugging)",
    )
    serve.add_argument("--max-cycles", type=int, default=None, help="stop after N cycles")
    serve.add_argument(
        "--operator", action="store_true",
        help="print each recommendation with its operator instructions to stdout",
    )
    serve.add_argument(
        "--announce", action="store_true",
        help="print 'ready udp:PORT' to stderr once listening (for udp:0 / tcp:0)",
    )
    serve.add_argument(
        "--heartbeat", type=Path, default=_default_heartbeat(),
        help="file rewritten while the loop is alive, read by `flight-bundle health` "
        "(default: $FLIGHT_BUNDLE_HEARTBEAT, else none)",
    )
    health = sub.add_parser("health", help="exit 0 if the serve loop's heartbeat is recent")
    health.add_argument("--heartbeat", type=Path, default=_default_heartbeat(),
                        help="heartbeat file (default: $FLIGHT_BUNDLE_HEARTBEAT)")
    health.add_argument("--max-age", type=float, default=300.0,
                        help="[s] oldest acceptable heartbeat (default 300)")
    return parser


def _default_heartbeat() -> Path | None:
    value = os.environ.get("FLIGHT_BUNDLE_HEARTBEAT")
    return Path(value) if value else None


def _health(args: argparse.Namespace) -> int:
    from flight_bundle.serve import check_heartbeat

    if args.heartbeat is None:
        raise TelemetryError("no heartbeat file: pass --heartbeat or set FLIGHT_BUNDLE_HEARTBEAT")
    print(check_heartbeat(args.heartbeat, args.max_age))
    return 0


def _verify(bundle: Path) -> int:
    from flight_bundle.bundle import load_bundle

    b = load_bundle(bundle)
    m = b.manifest
    passed = m.validation.passed
    validation = "passed" if passed else "FAILED" if passed is False else "unknown"
    print(
        f"ok {bundle}: mission {m.mission!r}, bundle {m.bundle_version}, {len(m.files)} files "
        f"verified (sha256), {m.observation_size} inputs -> {list(m.action_names)}, "
        f"validation {validation}"
        f"{' (FORCED)' if m.forced else ''}"
    )
    return 0


def _serve(args: argparse.Namespace) -> int:
    from flight_bundle.serve import serve

    def ready(port: int) -> None:
        if args.announce:
            print(f"ready {args.telemetry.split(':')[0]}:{port}", file=sys.stderr, flush=True)

    def health(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    runtime = serve(
        args.bundle, args.telemetry, args.outbox, exchange=args.exchange,
        max_cycles=args.max_cycles, on_ready=ready, log=health,
        outbox_format=args.outbox_format, heartbeat=args.heartbeat,
        operator=(lambda text: print(text, flush=True)) if args.operator else None,
    )
    s = runtime.stats
    print(json.dumps({"cycles": s.cycles, "recommendations": s.recommendations,
                      "refused": s.refused, "commands": s.commands,
                      "refused_by_reason": s.refused_by_reason, "dropped": s.dropped,
                      "columns_refused": s.columns_refused}))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "verify":
            return _verify(args.bundle)
        if args.command == "health":
            return _health(args)
        return _serve(args)
    except PipelineError as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
