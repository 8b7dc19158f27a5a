"""The onboard image's figures: size, memory, cycle time inside vs outside, start-up.

    .venv/bin/python benchmarks/container.py [--records 2000] [--rounds 3] [--no-ground]
    .venv/bin/python benchmarks/container.py --arm64     # QEMU user emulation (not in CI)

Builds what is missing with ``container/build.py`` (engine, base, wheels, images), then prints:

1. Sizes: the onboard image uncompressed, its ``docker save`` stream compressed (zstd -19 and
   gzip -9: what is uplinked), the layers (``docker history``), the layers above the base, and
   the ground image.
2. Memory inside the container, seen from the host: the serve process's resident set while
   idle (UDP, no telemetry) and its peak while serving a replayed telemetry file, plus the
   container's cgroup usage.
3. Median cycle (translate + infer + encode), the same telemetry file replayed by
   ``flight-bundle serve`` in the container and on the host, alternating, in one run.
4. Start-up: ``docker run`` to the first recommendation written (the decision's row in the
   outbox's write-ahead), records sent over the container's own loopback from this process.

``--arm64`` registers QEMU's binfmt handler (Debian's ``qemu-user-static``), makes an arm64
stand-in base with debootstrap, builds the onboard image for ``linux/arm64`` and replays the
telemetry in it under emulation.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# this script's own folder first on the path would shadow the ``container`` package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "benchmarks"]
sys.path.insert(0, str(ROOT))

from container import build  # noqa: E402
from tests.container.harness import RUN_FLAGS, own  # noqa: E402

CLONE_NEWNET = 0x40000000


def sh(*cmd: str, **kw) -> str:
    return subprocess.run(cmd, capture_output=True, text=True, check=True, **kw).stdout


def mib(n: float) -> str:
    return f"{n / 2**20:.1f} MiB"


def compressed(docker: str, image: str, cmd: list[str]) -> int:
    """Bytes of ``docker save IMAGE | CMD``."""
    save = subprocess.Popen([docker, "save", image], stdout=subprocess.PIPE)
    comp = subprocess.Popen(cmd, stdin=save.stdout, stdout=subprocess.PIPE)
    save.stdout.close()
    total = 0
    while chunk := comp.stdout.read(1 << 20):
        total += len(chunk)
    if comp.wait() != 0 or save.wait() != 0:
        raise SystemExit(f"docker save {image} | {' '.join(cmd)} failed")
    return total


def sizes(docker: str, image: str, ground: str | None) -> None:
    size = int(sh(docker, "image", "inspect", "--format", "{{.Size}}", image))
    base = int(sh(docker, "image", "inspect", "--format", "{{.Size}}", build.BASE_TAG))
    print(f"onboard image {image}: {mib(size)} uncompressed ({size / 1e6:.0f} MB); "
          f"base {build.BASE_TAG} {mib(base)}; above the base {mib(size - base)} "
          f"({(size - base) / 1e6:.0f} MB, target < 130 MB)")
    zst = compressed(docker, image, ["zstd", "-19", "-T0", "-q", "-c"])
    gz = compressed(docker, image, ["gzip", "-9", "-c"])
    print(f"  docker save | zstd -19: {mib(zst)}; | gzip -9: {mib(gz)}")
    print("  layers (docker history):")
    for line in sh(docker, "history", "--no-trunc", "--format", "{{.Size}}\t{{.CreatedBy}}",
                   image).splitlines():
        size_s, created = line.split("\t", 1)
        if size_s not in ("0B", "0"):
            print(f"    {size_s:>8}  {created[:90]}")
    if ground:
        g = int(sh(docker, "image", "inspect", "--format", "{{.Size}}", ground))
        gzst = compressed(docker, ground, ["zstd", "-3", "-T0", "-q", "-c"])
        print(f"ground image {ground}: {mib(g)} uncompressed ({g / 1e9:.2f} GB); "
              f"docker save | zstd -3: {mib(gzst)}")


def make_bundle(tmp: Path, n_records: int):
    import importlib.util

    # the same bundle and telemetry as benchmarks/onboard.py
    spec = importlib.util.spec_from_file_location("onboard_bench", ROOT / "benchmarks/onboard.py")
    onboard = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(onboard)
    mission, built, telemetry, n = onboard.build(tmp, n_records)
    return mission, built, telemetry, n


def run_flags(bundle: Path, outbox: Path, exchange: Path) -> list[str]:
    return [*RUN_FLAGS, f"--volume={bundle}:/bundle:ro", f"--volume={exchange}:/exchange",
            f"--volume={outbox}:/outbox"]


def health_of(stderr: str) -> dict:
    lines = [json.loads(x.split(" ", 1)[1]) for x in stderr.splitlines() if x.startswith("health ")]
    if not lines:
        raise SystemExit(f"no health line in:\n{stderr[-2000:]}")
    return lines[-1]


def replay_inside(docker: str, image: str, bundle: Path, telemetry: Path, tmp: Path) -> dict:
    outbox, exchange = own(Path(tempfile.mkdtemp(dir=tmp))), own(Path(tempfile.mkdtemp(dir=tmp)))
    out = subprocess.run(
        [docker, "run", "--rm", *run_flags(bundle, outbox, exchange),
         f"--volume={telemetry}:/telemetry/t.jsonl:ro", image, "/bundle", "--telemetry",
         "/telemetry/t.jsonl", "--outbox", "/outbox"],
        capture_output=True, text=True, timeout=900)
    if out.returncode != 0:
        raise SystemExit(f"serve in the container failed: {out.stderr[-2000:]}")
    return health_of(out.stderr)


def replay_outside(bundle: Path, telemetry: Path, tmp: Path) -> dict:
    outbox = Path(tempfile.mkdtemp(dir=tmp))
    out = subprocess.run(
        [sys.executable, "-m", "flight_bundle.onboard_cli", "serve", str(bundle), "--telemetry",
         str(telemetry), "--outbox", str(outbox)], capture_output=True, text=True, timeout=900,
        cwd=ROOT)
    if out.returncode != 0:
        raise SystemExit(f"serve on the host failed: {out.stderr[-2000:]}")
    return health_of(out.stderr)


def netns_socket(pid: int):
    """A UDP socket created in the network namespace of host process ``pid`` (a thread enters
    the namespace, makes the socket and ends; the socket stays where it was made)."""
    import socket

    libc = ctypes.CDLL(None, use_errno=True)
    made: list = []

    def enter():
        fd = os.open(f"/proc/{pid}/ns/net", os.O_RDONLY)
        try:
            if libc.setns(fd, CLONE_NEWNET) != 0:
                made.append(OSError(ctypes.get_errno(), "setns"))
                return
            made.append(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
        finally:
            os.close(fd)

    t = threading.Thread(target=enter)
    t.start()
    t.join()
    if isinstance(made[0], OSError):
        raise made[0]
    return made[0]


def startup(docker: str, image: str, bundle: Path, record: dict, tmp: Path) -> float:
    """[s] ``docker run`` to the first decision in the outbox's write-ahead."""
    from flight_bundle.downlink.journal import JOURNAL_FILE, read_journal

    outbox, exchange = own(Path(tempfile.mkdtemp(dir=tmp))), own(Path(tempfile.mkdtemp(dir=tmp)))
    name = f"flight-bench-{os.getpid()}"
    subprocess.run([docker, "rm", "-f", name], capture_output=True)
    t0 = time.monotonic()
    sh(docker, "run", "--detach", f"--name={name}", *run_flags(bundle, outbox, exchange), image)
    try:
        pid = int(sh(docker, "inspect", "--format", "{{.State.Pid}}", name))
        sock = netns_socket(pid)
        data = json.dumps(record).encode()
        while time.monotonic() - t0 < 120:
            sock.sendto(data, ("127.0.0.1", 5005))  # refused until the loop binds: sent again
            j = read_journal(outbox / JOURNAL_FILE)
            if j is not None and j.rows:
                return time.monotonic() - t0
            time.sleep(0.02)
        raise SystemExit("no recommendation within 120 s")
    finally:
        subprocess.run([docker, "rm", "-f", name], capture_output=True)


def rss_kib(pid: int, field: str = "VmRSS") -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise SystemExit(f"no {field} for pid {pid}")


def idle_memory(docker: str, image: str, bundle: Path, tmp: Path) -> tuple[int, str]:
    """The serve process's resident set after 5 s idle, and the container's cgroup usage."""
    outbox, exchange = own(Path(tempfile.mkdtemp(dir=tmp))), own(Path(tempfile.mkdtemp(dir=tmp)))
    name = f"flight-idle-{os.getpid()}"
    subprocess.run([docker, "rm", "-f", name], capture_output=True)
    sh(docker, "run", "--detach", f"--name={name}", *run_flags(bundle, outbox, exchange), image)
    try:
        time.sleep(5)
        init = int(sh(docker, "inspect", "--format", "{{.State.Pid}}", name))
        children = Path(f"/proc/{init}/task/{init}/children").read_text().split()
        rss = rss_kib(int(children[0]) if children else init)
        usage = sh(docker, "stats", "--no-stream", "--format", "{{.MemUsage}}", name).strip()
        return rss, usage
    finally:
        subprocess.run([docker, "rm", "-f", name], capture_output=True)


def arm64(docker: str, tmp: Path, telemetry: Path, bundle: Path) -> None:
    """Try the onboard image for linux/arm64 under QEMU user emulation; say why when it fails."""
    binfmt = Path("/proc/sys/fs/binfmt_misc")
    if not (binfmt / "register").exists():
        r = subprocess.run(["mount", "-t", "binfmt_misc", "binfmt_misc", str(binfmt)],
                           capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"arm64: cannot mount binfmt_misc: {r.stderr.strip()}")
    if not (binfmt / "qemu-aarch64").exists():
        if shutil.which("update-binfmts") is None:
            raise SystemExit("arm64: apt-get install qemu-user-static binfmt-support")
        r = subprocess.run(["update-binfmts", "--enable", "qemu-aarch64"], capture_output=True,
                           text=True)
        if r.returncode != 0 or not (binfmt / "qemu-aarch64").exists():
            raise SystemExit(f"arm64: binfmt handler not registered: {r.stderr.strip()}")
    print("arm64: binfmt " + (binfmt / "qemu-aarch64").read_text().split("\n")[0])
    t0 = time.monotonic()
    how = build.ensure_base(docker, log=lambda m: print("  " + m), platform="linux/arm64")
    print(f"arm64 base {build.BASE_TAGS['linux/arm64']}: {how}, {time.monotonic() - t0:.0f} s")
    t0 = time.monotonic()
    image = build.build_image(docker, "production", "linux/arm64", log=lambda m: print("  " + m))
    arch = sh(docker, "image", "inspect", "--format", "{{.Architecture}}", image).strip()
    size = int(sh(docker, "image", "inspect", "--format", "{{.Size}}", image))
    print(f"arm64 image {image} ({arch}): {mib(size)}, built in {time.monotonic() - t0:.0f} s")
    t0 = time.monotonic()
    health = replay_inside(docker, image, bundle, telemetry, tmp)
    print(f"arm64 smoke test under emulation: {health['cycles']} cycles, "
          f"{health['recommendations']} recommendations, median cycle "
          f"{health['median_cycle_us']:.0f} us, {time.monotonic() - t0:.0f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--records", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-ground", action="store_true", help="skip the ground image")
    parser.add_argument("--arm64", action="store_true", help="the arm64 build under QEMU only")
    args = parser.parse_args()
    engine = build.start_engine()
    try:
        docker = engine.docker
        build.ensure_base(docker, log=print)
        image = build.build_image(docker, "production", log=print)
        with tempfile.TemporaryDirectory(prefix="container-bench-") as t:
            tmp = Path(t)
            os.chmod(tmp, 0o755)
            mission, built, telemetry, n = make_bundle(tmp, args.records)
            os.chmod(telemetry, 0o644)
            if args.arm64:
                arm64(docker, tmp, telemetry, built.directory)
                return
            ground = None if args.no_ground else build.build_image(docker, "ground", log=print)
            inside, outside = [], []
            for _ in range(args.rounds):  # alternating, so both see the same machine load
                outside.append(replay_outside(built.directory, telemetry, tmp))
                inside.append(replay_inside(docker, image, built.directory, telemetry, tmp))

            def med(runs, key):
                return statistics.median(r[key] for r in runs)

            print(f"median cycle, {n} records replayed, median of {args.rounds} runs each: "
                  f"inside {med(inside, 'median_cycle_us'):.0f} us, outside "
                  f"{med(outside, 'median_cycle_us'):.0f} us")
            print(f"peak RSS while serving (VmHWM): inside {med(inside, 'max_rss_kib') / 1024:.1f} "
                  f"MiB, outside {med(outside, 'max_rss_kib') / 1024:.1f} MiB")
            rss, usage = idle_memory(docker, image, built.directory, tmp)
            print(f"idle, UDP listening: serve RSS {rss / 1024:.1f} MiB; container (cgroup) {usage}")
            from tests.flight_bundle.test_translator import good_record

            times = [startup(docker, image, built.directory, good_record(), tmp)
                     for _ in range(args.rounds)]
            print(f"start-up, docker run to the first recommendation: median "
                  f"{statistics.median(times):.2f} s ({', '.join(f'{x:.2f}' for x in times)})")
            sizes(docker, image, ground)  # last: compressing takes the longest
    finally:
        engine.stop()


if __name__ == "__main__":
    main()
