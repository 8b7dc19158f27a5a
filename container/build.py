"""Build the project's images on a machine that reaches Debian's mirrors and PyPI but maybe no
container registry (``make image`` runs this).

    python container/build.py [--target production|ground|all] [--base auto|official|debootstrap]

Steps, each skipped when its result is already there:

1. **Engine.** Use the running Docker engine, or start ``dockerd`` by hand (no systemd here)
   and leave it running; :func:`start_engine` returns its process so a caller can stop it.
2. **Base.** ``python:3.11-slim`` is used when present or pullable. Otherwise a stand-in is
   made under that tag from ``debootstrap --variant=minbase bookworm`` (Debian's Python 3.11,
   python3-venv) and ``docker import``; it is labelled with the hash of this recipe so a changed
   recipe rebuilds it.
3. **Wheels.** The host downloads binary wheels for the image's platform into
   ``container/wheels/<set>/`` (the onboard set: the project's base dependencies only; the
   ground set: ``.[ground]``), pinned to the versions installed in the interpreter running this
   script where it has them. A key file (hash of ``pyproject.toml`` and the platform) skips the
   download when nothing changed.
4. **Images.** ``docker build --network=none --build-arg PIP_NO_INDEX=1`` of the targets,
   tagged ``NAME:VERSION`` (the project version from ``pyproject.toml``) and ``NAME:latest``,
   labelled with the version and the git revision.

Exit status 2 with one line on stderr when a step fails (which step, the command, its output).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WHEELS = ROOT / "container" / "wheels"
BASE_TAG = "python:3.11-slim"
#: The stand-in base per platform (one tag holds one architecture in Docker's image store).
BASE_TAGS = {"linux/amd64": BASE_TAG, "linux/arm64": "local/python-arm64:3.11-slim"}
SUITE = "bookworm"  # Debian 12 ships Python 3.11, as the official base does
#: Image names per Dockerfile target; the tag is the project version.
IMAGES = {"production": "cubesat-flight", "ground": "cubesat-ground"}
#: Label on the stand-in base: the hash of the recipe that made it.
RECIPE_LABEL = "org.cubesat-rl.base-recipe"
BASE_PACKAGES = ("python3", "python3-venv", "python-is-python3", "ca-certificates")
#: Docker's platform -> the wheel platform's machine name.
MACHINES = {"linux/amd64": "x86_64", "linux/arm64": "aarch64"}
#: Pure-Python dependencies published as source only (hydra-core's parser runtime): the host
#: builds their wheels, since a download for another platform takes wheels only.
SOURCE_ONLY = {"ground": ("antlr4-python3-runtime",)}


class BuildError(Exception):
    """A build step failed; the message says which and why."""


@dataclass
class Engine:
    """A Docker engine: the client to call, and the daemon if this process started it."""

    docker: str
    process: subprocess.Popen | None = None
    log: Path | None = None

    def stop(self, timeout: float = 30.0) -> None:
        """Stop the daemon this process started (nothing if it was already running)."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.terminate()
        try:
            self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=10)


def docker_client() -> str:
    """Debian's client (``/usr/bin/docker``) when installed, else the first on PATH."""
    if Path("/usr/bin/docker").is_file():
        return "/usr/bin/docker"
    found = shutil.which("docker")
    if found is None:
        raise BuildError("no docker client: install Debian's docker.io (apt-get install docker.io)")
    return found


def _run(cmd: list[str], what: str, timeout: float = 1800, **kw) -> subprocess.CompletedProcess:
    try:
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise BuildError(f"{what}: {' '.join(cmd)}: {exc}") from exc
    if result.returncode != 0:
        tail = "\n".join((result.stdout + result.stderr).strip().splitlines()[-30:])
        raise BuildError(f"{what}: {' '.join(cmd)} exited {result.returncode}:\n{tail}")
    return result


def engine_running(docker: str) -> bool:
    try:
        return subprocess.run([docker, "info"], capture_output=True, timeout=30).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def start_engine(log_dir: Path | None = None, wait_s: float = 60.0) -> Engine:
    """The running engine, or ``dockerd`` started by hand (its process in ``Engine.process``).

    Raises:
        BuildError: no client or daemon is installed, or the daemon did not answer in time
            (with the tail of its log).
    """
    docker = docker_client()
    if engine_running(docker):
        return Engine(docker)
    dockerd = shutil.which("dockerd") or ("/usr/sbin/dockerd" if Path("/usr/sbin/dockerd").exists()
                                          else None)
    if dockerd is None:
        raise BuildError("no Docker engine runs and no dockerd is installed "
                         "(apt-get install docker.io)")
    log_dir = Path(log_dir or tempfile.mkdtemp(prefix="dockerd-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    log = log_dir / "dockerd.log"
    with log.open("ab") as out:
        # its own session: a Ctrl-C in the caller's terminal does not reach it
        process = subprocess.Popen([dockerd], stdout=out, stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL, start_new_session=True)
    engine = Engine(docker, process, log)
    end = time.monotonic() + wait_s
    while time.monotonic() < end:
        if engine_running(docker):
            return engine
        if process.poll() is not None:
            break
        time.sleep(0.5)
    code = process.poll()
    engine.stop()
    tail = "\n".join(log.read_text(errors="replace").splitlines()[-20:])
    what = f"dockerd exited {code}" if code is not None else f"no answer within {wait_s:.0f} s"
    raise BuildError(f"the Docker engine did not start ({what}); {log}: {tail}")


def image_exists(docker: str, ref: str) -> bool:
    return subprocess.run([docker, "image", "inspect", ref], capture_output=True).returncode == 0


def _recipe_hash() -> str:
    text = json.dumps([SUITE, BASE_PACKAGES, Path(__file__).name], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _apt_site(suite: str) -> str:
    """The Debian mirror apt already uses on this host (same sources for the base)."""
    result = _run(["apt-get", "indextargets", "--format", "$(SITE)", "Identifier: Packages",
                   f"Codename: {suite}"], "finding the host's Debian mirror")
    sites = [s for s in result.stdout.split() if s]
    return sites[0] if sites else "http://deb.debian.org/debian"


def _apt_sources(suite: str) -> str:
    result = _run(["apt-get", "indextargets", "--format", "$(SITE) $(CODENAME)",
                   "Identifier: Packages"], "reading the host's apt sources")
    lines = sorted({line.strip() for line in result.stdout.splitlines()
                    if line.split(" ")[-1] in (suite, f"{suite}-updates", f"{suite}-security")})
    return "".join(f"deb {line} main\n" for line in lines)


def ensure_base(docker: str, mode: str = "auto", log=print, platform: str = "linux/amd64") -> str:
    """Make sure ``python:3.11-slim`` exists locally; return where it came from.

    ``mode``: ``official`` pulls it (fails without a registry), ``debootstrap`` builds the
    stand-in, ``auto`` uses a present tag, else tries a pull, else builds the stand-in.

    Raises:
        BuildError: the pull (``official``) or the stand-in's build failed.
    """
    recipe = _recipe_hash()
    tag = BASE_TAGS[platform]
    if platform != "linux/amd64":
        mode = "debootstrap" if mode == "auto" and not image_exists(docker, tag) else mode
    if image_exists(docker, tag) and mode != "debootstrap":
        label = _run([docker, "image", "inspect", "--format",
                      f'{{{{index .Config.Labels "{RECIPE_LABEL}"}}}}', tag],
                     "inspecting the base").stdout.strip()
        if label in ("", "<no value>"):
            return "present (not built here)"
        if label == recipe:
            return "stand-in, cached"
        log(f"stand-in base made by another recipe ({label}): rebuilding")
    elif mode in ("auto", "official"):
        try:
            _run([docker, "pull", BASE_TAG], "pulling the official base", timeout=600)
            return "official, pulled"
        except BuildError as exc:
            if mode == "official":
                raise
            log(f"no registry ({str(exc).splitlines()[-1][:160]}): building a stand-in base")
    _build_stand_in(docker, recipe, log, platform)
    return "stand-in, built"


def _build_stand_in(docker: str, recipe: str, log, platform: str = "linux/amd64") -> None:
    if shutil.which("debootstrap") is None:
        raise BuildError(f"no {BASE_TAG} image and no debootstrap to make one "
                         "(apt-get install debootstrap)")
    with tempfile.TemporaryDirectory(prefix="base-rootfs-") as tmp:
        try:
            _stand_in_rootfs(docker, recipe, log, platform, Path(tmp) / "rootfs")
        finally:  # debootstrap mounts proc and sys in the target; never delete through them
            _unmount_under(Path(tmp))


def _unmount_under(path: Path) -> None:
    mounts = [line.split()[1] for line in Path("/proc/mounts").read_text().splitlines()]
    for point in sorted((m for m in mounts if m.startswith(str(path) + "/")), reverse=True):
        subprocess.run(["umount", "--lazy", point], capture_output=True)


def _stand_in_rootfs(docker: str, recipe: str, log, platform: str, rootfs: Path) -> None:
    t0 = time.monotonic()
    arch = platform.split("/")[1]
    if platform == "linux/amd64":
        _run(["debootstrap", "--variant=minbase", SUITE, str(rootfs), _apt_site(SUITE)],
             "debootstrap of the base", timeout=1800)
    else:  # foreign: the second stage runs under QEMU user emulation (binfmt)
        _run(["debootstrap", "--variant=minbase", "--foreign", f"--arch={arch}", SUITE,
              str(rootfs), _apt_site(SUITE)], f"debootstrap of the {arch} base",
             timeout=3600)
        _run(["chroot", str(rootfs), "/debootstrap/debootstrap", "--second-stage"],
             f"the {arch} base's second stage (needs a qemu binfmt handler)", timeout=7200,
             env={**os.environ, "PATH": "/usr/sbin:/usr/bin:/sbin:/bin"})
    log(f"debootstrap {SUITE}: {time.monotonic() - t0:.0f} s")
    (rootfs / "etc/apt/sources.list").write_text(_apt_sources(SUITE))
    script = ("set -e; export DEBIAN_FRONTEND=noninteractive; apt-get update -q; "
              "apt-get -y -q upgrade; apt-get install -y -q --no-install-recommends "
              f"{' '.join(BASE_PACKAGES)}; apt-get clean")
    _run(["chroot", str(rootfs), "sh", "-c", script], "installing Python in the base",
         timeout=7200, env={**os.environ, "PATH": "/usr/sbin:/usr/bin:/sbin:/bin"})
    for junk in ("var/lib/apt/lists", "var/log/apt", "var/cache/apt"):
        for p in (rootfs / junk).glob("*"):
            if p.is_file():
                p.unlink()
    for p in (rootfs / "var/cache/debconf").glob("*-old"):
        p.unlink()
    log(f"base packages: {time.monotonic() - t0:.0f} s")
    tar = subprocess.Popen(["tar", "--numeric-owner", "-C", str(rootfs), "-c", "."],
                           stdout=subprocess.PIPE)
    changes = ["ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
               "ENV LANG=C.UTF-8", 'CMD ["python3"]', f"LABEL {RECIPE_LABEL}={recipe}",
               f'LABEL org.opencontainers.image.description="stand-in for {BASE_TAG}, '
               f'debootstrap {SUITE}"']
    cmd = [docker, "import"] + ([] if platform == "linux/amd64" else [f"--platform={platform}"])
    cmd += [a for c in changes for a in ("--change", c)] + ["-", BASE_TAGS[platform]]
    result = subprocess.run(cmd, stdin=tar.stdout, capture_output=True, text=True)
    tar.stdout.close()
    if tar.wait() != 0 or result.returncode != 0:
        raise BuildError(f"importing the base: {' '.join(cmd)}: {result.stderr.strip()}")
    if platform != "linux/amd64":
        _set_architecture(docker, BASE_TAGS[platform], platform.split("/")[1])
    log(f"stand-in {BASE_TAGS[platform]} imported: {time.monotonic() - t0:.0f} s")


def _set_architecture(docker: str, tag: str, arch: str) -> None:
    """Give an imported image its architecture: Docker 20.10 ignores ``docker import
    --platform`` without an experimental daemon, and BuildKit then looks for the base in a
    registry. The ``docker save`` archive's config is rewritten and loaded back."""
    with tempfile.TemporaryDirectory(prefix="base-arch-") as tmp:
        root = Path(tmp) / "x"
        root.mkdir()
        _run([docker, "save", "-o", str(Path(tmp) / "in.tar"), tag], "saving the base")
        _run(["tar", "-xf", str(Path(tmp) / "in.tar"), "-C", str(root)], "unpacking the base")
        manifest = json.loads((root / "manifest.json").read_text())
        old = root / manifest[0]["Config"]
        config = json.loads(old.read_text())
        config["architecture"] = arch
        data = json.dumps(config).encode()
        name = hashlib.sha256(data).hexdigest() + ".json"
        old.unlink()
        (root / name).write_bytes(data)
        manifest[0]["Config"] = name
        (root / "manifest.json").write_text(json.dumps(manifest))
        _run(["tar", "-cf", str(Path(tmp) / "out.tar"), "-C", str(root), "."], "packing the base")
        _run([docker, "load", "-i", str(Path(tmp) / "out.tar")], "loading the base")


def project_version() -> str:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]


def revision() -> str:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short=12", "HEAD"],
                             capture_output=True, text=True, timeout=30)
    except OSError:
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def requirements(wheel_set: str) -> list[str]:
    """What a wheelhouse must hold: the build backend, plus the onboard or the ground set."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    reqs = list(project["build-system"]["requires"]) + list(project["project"]["dependencies"])
    if wheel_set == "ground":
        reqs += project["project"]["optional-dependencies"]["ground"]
    return reqs


def _pins() -> list[str]:
    """``name==version`` of every distribution installed where this script runs."""
    from importlib.metadata import distributions

    pins = {}
    for dist in distributions():
        name = (dist.metadata["Name"] or "").lower().replace("_", "-")
        if name and dist.version:
            pins[name] = dist.version
    pins.pop("cubesat-rl-pipeline", None)  # the project itself is built in the image
    return [f"{n}=={v}" for n, v in sorted(pins.items())]


def download_wheels(wheel_set: str, platform: str = "linux/amd64", log=print) -> Path:
    """Fill ``container/wheels/<set>/`` (``<set>-arm64`` for arm64) with binary wheels.

    Raises:
        BuildError: pip could not find a wheel (its output names the requirement).
    """
    machine = MACHINES[platform]
    dest = WHEELS / (wheel_set if platform == "linux/amd64" else f"{wheel_set}-{machine}")
    pins = _pins()
    key = hashlib.sha256(json.dumps([requirements(wheel_set), pins, machine]).encode()).hexdigest()
    stamp = dest / ".key"
    if stamp.is_file() and stamp.read_text() == key:
        return dest
    dest.mkdir(parents=True, exist_ok=True)
    for old in dest.glob("*.whl"):
        old.unlink()
    with tempfile.TemporaryDirectory() as tmp:
        req, con = Path(tmp) / "requirements.txt", Path(tmp) / "constraints.txt"
        req.write_text("\n".join(requirements(wheel_set)) + "\n")
        con.write_text("\n".join(pins) + "\n")
        # older pips do not expand manylinux_2_X: list every glibc up to bookworm's 2.36
        platforms = [f"manylinux_2_{v}_{machine}" for v in range(17, 37)] + [
            f"manylinux2014_{machine}", f"linux_{machine}"]
        cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--only-binary=:all:",
               "--python-version", "3.11", "--implementation", "cp", "--abi", "cp311",
               "--abi", "abi3", "--abi", "none", "-d", str(dest), "-r", str(req), "-c", str(con)]
        cmd += [a for p in platforms for a in ("--platform", p)]
        t0 = time.monotonic()
        for name in SOURCE_ONLY.get(wheel_set, ()):
            _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(dest),
                  "-c", str(con), name], f"building a wheel of {name}", timeout=1800)
        cmd += ["--find-links", str(dest)]
        _run(cmd, f"downloading the {wheel_set} wheels", timeout=3600)
    size = sum(p.stat().st_size for p in dest.glob("*.whl"))
    log(f"{wheel_set} wheels ({machine}): {len(list(dest.glob('*.whl')))} files, "
        f"{size / 2**20:.0f} MiB, {time.monotonic() - t0:.0f} s")
    stamp.write_text(key)
    return dest


def tags(target: str, platform: str = "linux/amd64") -> list[str]:
    name = IMAGES[target] + ("" if platform == "linux/amd64" else "-" + platform.split("/")[1])
    return [f"{name}:{project_version()}", f"{name}:latest"]


def build_image(docker: str, target: str, platform: str = "linux/amd64", log=print) -> str:
    """``docker build --network=none`` of one target from the downloaded wheels; its first tag.

    Raises:
        BuildError: the build failed (with the tail of its output).
    """
    wheel_set = "onboard" if target == "production" else "ground"
    wheels = download_wheels(wheel_set, platform, log=log)
    refs = tags(target, platform)
    cmd = [docker, "build", "--network=none", "--target", target, "--build-arg", "PIP_NO_INDEX=1",
           "--build-arg", f"VERSION={project_version()}", "--build-arg", f"REVISION={revision()}"]
    if platform != "linux/amd64":
        cmd += ["--platform", platform, "--build-arg", f"BASE_IMAGE={BASE_TAGS[platform]}",
                "--build-arg", f"WHEELHOUSE={wheels.relative_to(ROOT)}"]
    cmd += [a for r in refs for a in ("-t", r)] + [str(ROOT)]
    t0 = time.monotonic()
    _run(cmd, f"building the {target} image", timeout=3600,
         env={**os.environ, "DOCKER_BUILDKIT": "1"})
    log(f"{refs[0]} built: {time.monotonic() - t0:.0f} s")
    return refs[0]


def build(targets: list[str], base: str = "auto", platform: str = "linux/amd64",
          log=print) -> dict[str, str]:
    """Engine, base, wheels, images: the whole of ``make image``. Returns target -> tag."""
    engine = start_engine()
    log(f"engine: {'started dockerd, pid ' + str(engine.process.pid) if engine.process else 'running'}")
    log(f"base {BASE_TAGS[platform]}: {ensure_base(engine.docker, base, log, platform)}")
    return {t: build_image(engine.docker, t, platform, log=log) for t in targets}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="container/build.py", description=__doc__.split("\n")[0])
    parser.add_argument("--target", choices=("production", "ground", "all"), default="all")
    parser.add_argument("--base", choices=("auto", "official", "debootstrap"), default="auto")
    parser.add_argument("--platform", choices=tuple(MACHINES), default="linux/amd64")
    args = parser.parse_args(argv)
    targets = ["production", "ground"] if args.target == "all" else [args.target]
    try:
        built = build(targets, args.base, args.platform)
    except BuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for target, ref in built.items():
        print(f"{target}: {ref}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
