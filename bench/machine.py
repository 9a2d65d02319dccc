"""What this machine gives the bench: real-time scheduling, its cgroup budget, vcan, cores,
Docker, a browser; and, for a run that missed its deadlines on the normal scheduler, what
to change on this kind of host.

Each probe reads the kernel's own files (``/proc``, ``/sys/fs/cgroup``) or asks for the
thing itself (SCHED_FIFO is requested and given back), so ``bench doctor`` and a failed
run's message say what the nodes will actually get, not what a rule of thumb predicts.
The probing functions take the file-system root as a parameter where they read files, so
the rules can be tested on a tree made by the test.
"""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from bench.runtime.clock import AUTO_PRIORITY, CPU_LATENCY_DEVICE
from bench.transport.vcan import kernel_has_can, link_exists

CAP_SYS_NICE = 23


@dataclass(frozen=True)
class Finding:
    """One line of ``bench doctor``: what was found, and what it means for a run."""

    name: str
    ok: bool
    found: str
    meaning: str


@dataclass(frozen=True)
class Scheduling:
    """What a process of this machine can get, and where it runs."""

    fifo: bool  # SCHED_FIFO was granted when asked for
    refusal: str  # why not ("" when granted)
    root: bool
    cap_sys_nice: bool
    rtprio_limit: int  # RLIMIT_RTPRIO's soft limit (0: none)
    container: str  # "docker", "podman", "container" or "" (not in one)
    cgroup: str  # "v1" or "v2"
    rt_group_sched: bool  # cgroup v1 with real-time group scheduling (cpu.rt_runtime_us)
    rt_runtime_us: int | None  # this process's cgroup's real-time budget per period


def try_fifo(priority: int = AUTO_PRIORITY) -> tuple[bool, str]:
    """Ask for SCHED_FIFO and give it back at once: (granted, the kernel's refusal)."""
    try:
        before = os.sched_getscheduler(0)
        param = os.sched_getparam(0)
    except (OSError, AttributeError) as exc:
        return False, str(exc)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        return False, exc.strerror or str(exc)
    os.sched_setscheduler(0, before, param)
    return True, ""


def capabilities(root: Path = Path("/")) -> int:
    """This process's effective capability set (0 when unreadable)."""
    try:
        for line in (root / "proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:"):
                return int(line.split()[1], 16)
    except (OSError, ValueError, IndexError):
        pass
    return 0


def container_kind(root: Path = Path("/")) -> str:
    """``docker``, ``podman``, ``container`` (another engine) or ``""`` (not in one).

    ``/.dockerenv`` alone is not proof (a virtual machine built from an image keeps it):
    on cgroup v1 a container's processes sit in the engine's cgroups, so there it counts
    only with them; on cgroup v2 a container sees its own cgroup as ``/`` and the file is
    all there is to go by."""
    if (root / "run/.containerenv").exists():
        return "podman"
    try:
        cgroups = (root / "proc/1/cgroup").read_text()
    except OSError:
        cgroups = ""
    if "docker" in cgroups:
        return "docker"
    if any(word in cgroups for word in ("containerd", "kubepods", "lxc", "libpod")):
        return "container"
    v2 = (root / "sys/fs/cgroup/cgroup.controllers").exists()
    if (root / ".dockerenv").exists() and v2:
        return "docker"
    return ""


def cpu_cgroup_dir(root: Path = Path("/")) -> tuple[str, Path | None]:
    """(cgroup version, the directory of this process's cpu controller)."""
    base = root / "sys/fs/cgroup"
    if (base / "cgroup.controllers").exists():
        return "v2", None
    try:
        lines = (root / "proc/self/cgroup").read_text().splitlines()
    except OSError:
        lines = []
    for line in lines:
        _, controllers, path = [*line.split(":", 2), "", ""][:3]
        if "cpu" in controllers.split(","):
            for mount in ("cpu", "cpu,cpuacct", "cpuacct,cpu"):
                own = base / mount / path.lstrip("/")
                if own.is_dir():
                    return "v1", own
                # a container sees its own cgroup at the mount point itself
                if (base / mount).is_dir():
                    return "v1", base / mount
    return "v1", base / "cpu" if (base / "cpu").is_dir() else None


def read_int(path: Path) -> int | None:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def scheduling(root: Path = Path("/"), fifo: tuple[bool, str] | None = None) -> Scheduling:
    """Probe this process's scheduling: ``fifo`` is :func:`try_fifo`'s answer (asked for
    here when not given)."""
    granted, refusal = fifo if fifo is not None else try_fifo()
    version, cpu_dir = cpu_cgroup_dir(root)
    budget = read_int(cpu_dir / "cpu.rt_runtime_us") if cpu_dir is not None else None
    try:
        rtprio = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    except (AttributeError, ValueError, OSError):
        rtprio = 0
    return Scheduling(
        fifo=granted,
        refusal=refusal,
        root=os.geteuid() == 0,
        cap_sys_nice=bool(capabilities(root) >> CAP_SYS_NICE & 1),
        rtprio_limit=max(0, rtprio if rtprio != resource.RLIM_INFINITY else 99),
        container=container_kind(root),
        cgroup=version,
        rt_group_sched=version == "v1" and budget is not None,
        rt_runtime_us=budget,
    )


def realtime_remedy(s: Scheduling) -> str:
    """What gives the nodes SCHED_FIFO on this host, in one sentence ("" if they have it)."""
    if s.fifo:
        return ""
    if s.container:
        if s.rt_group_sched and not s.rt_runtime_us:
            user = "" if s.root else " --ulimit rtprio=99"
            return (
                "this container has no real-time CPU budget (cgroup v1 with real-time group "
                "scheduling): start dockerd with --cpu-rt-runtime=950000 and give the "
                "container a share: docker compose -f docker-compose.yml -f "
                "docker-compose.rt.yml up --exit-code-from bench bench, or docker run "
                f"--cpu-rt-runtime=900000{user} (docs/docker.md)"
            )
        if s.root:
            return (
                "give the container CAP_SYS_NICE (compose: cap_add: [SYS_NICE]; "
                "docker run --cap-add SYS_NICE)"
            )
        return (
            "the container's user is not root: let it have real-time priority "
            "(docker run --ulimit rtprio=99; compose: ulimits: {rtprio: 99})"
        )
    if s.rt_group_sched and not s.rt_runtime_us:
        return (
            "this process's cgroup has no real-time CPU budget (cgroup v1 with real-time group "
            "scheduling, cpu.rt_runtime_us = 0): run the bench from a cgroup with one, e.g. as "
            "root outside a user slice"
        )
    if not s.root and not s.cap_sys_nice:
        return (
            "run it as root, with CAP_SYS_NICE, or allow your user real-time priority "
            "(a line 'USER - rtprio 99' in /etc/security/limits.d/bench.conf, then log in again)"
        )
    return f"SCHED_FIFO was refused ({s.refusal}) although this process may ask for it"


#: How much slower than real time ``bench run`` runs the rig when its nodes are refused
#: SCHED_FIFO: on the normal scheduler of a 2-core machine a real-time C1 missed 7.6-18 %
#: of the plant's 1 ms deadlines (host / container); at half speed 0.5 %.
FALLBACK_TIME_SCALE = 0.5


def time_scale_for(
    requested: float | None, rt_priority: int | str, s: Scheduling
) -> tuple[float, str]:
    """The time scale of a real-time run and, when it is not what was asked for, why.

    Given (``--time-scale``), it is kept. Otherwise 1, unless the nodes will ask for
    SCHED_FIFO (``--rt-priority auto``) and this machine refuses it: then the rig runs at
    :data:`FALLBACK_TIME_SCALE`, where the normal scheduler keeps its deadlines, and the
    note says so and how to get real time. (``--rt-priority off`` is a choice, not a
    refusal: real time is kept.)"""
    if requested is not None:
        return requested, ""
    if rt_priority != "auto" or s.fifo:
        return 1.0, ""
    return FALLBACK_TIME_SCALE, (
        f"SCHED_FIFO is refused here ({s.refusal}): the rig runs at {FALLBACK_TIME_SCALE:g} x "
        "real time, where the normal scheduler keeps its deadlines (--time-scale 1 for real "
        f"time anyway). For real time: {realtime_remedy(s)}"
    )


def realtime_findings(s: Scheduling) -> list[Finding]:
    who = "root" if s.root else ("CAP_SYS_NICE" if s.cap_sys_nice else "an ordinary user")
    where = f"in a {s.container} container" if s.container else "on the host"
    out = [
        Finding(
            "SCHED_FIFO",
            s.fifo,
            "granted" if s.fifo else f"refused ({s.refusal})",
            "the nodes keep their deadlines beside other work"
            if s.fifo
            else "the nodes run on the normal scheduler, and bench run at "
            f"{FALLBACK_TIME_SCALE:g} x real time unless told --time-scale; for real time: "
            + realtime_remedy(s),
        ),
        Finding(
            "privileges",
            s.root or s.cap_sys_nice or s.rtprio_limit > 0,
            f"{who} {where}, RLIMIT_RTPRIO {s.rtprio_limit}",
            "any of root, CAP_SYS_NICE or an rtprio limit lets a node ask for SCHED_FIFO",
        ),
    ]
    if s.cgroup == "v2":
        budget = "cgroup v2 (no real-time budget per group)"
        meaning = "real-time tasks need no cgroup budget here"
        ok = True
    elif s.rt_group_sched:
        budget = f"cgroup v1, real-time group scheduling, this cgroup's budget {s.rt_runtime_us} us"
        ok = bool(s.rt_runtime_us)
        meaning = (
            "a real-time budget for this cgroup: SCHED_FIFO can run"
            if ok
            else "no real-time budget: SCHED_FIFO is refused in this cgroup whatever the "
            "privileges (containers: dockerd --cpu-rt-runtime and docker-compose.rt.yml)"
        )
    else:
        budget, ok, meaning = "cgroup v1", True, "no real-time budget per group"
    out.append(Finding("cgroup", ok, budget, meaning))
    return out


def cpu_latency_finding() -> Finding:
    try:
        fd = os.open(CPU_LATENCY_DEVICE, os.O_WRONLY)
    except OSError as exc:
        return Finding(
            "cpu_dma_latency",
            False,
            f"not writable ({exc.strerror})",
            "idle cores may wake the nodes some 0.3 ms late (root holds them awake)",
        )
    os.close(fd)
    return Finding(
        "cpu_dma_latency",
        True,
        "writable",
        "the nodes keep idle cores from deep sleep while they run",
    )


def vcan_finding() -> Finding:
    can, why = kernel_has_can()
    if not can:
        return Finding(
            "vcan", False, why, "runs use udp_multicast on loopback (auto picks it; it works)"
        )
    links = [name for name in ("vcan0", "vcan1") if link_exists(name)]
    if len(links) == 2:
        return Finding("vcan", True, "vcan0 and vcan1 are up", "runs use SocketCAN (auto)")
    creatable = os.geteuid() == 0
    return Finding(
        "vcan",
        creatable,
        f"kernel CAN, links present: {', '.join(links) or 'none'}",
        "auto creates vcan0 / vcan1 (root)"
        if creatable
        else "create them (sudo ip link add vcan0 type vcan; ...) or runs use udp_multicast",
    )


def cores_finding() -> Finding:
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    usable = usable or 1
    return Finding(
        "cores",
        usable >= 2,
        f"{usable} usable",
        "a real-time rig uses about 0.8 of a core; two cores leave room for the rest"
        if usable >= 2
        else "one core: real-time runs will miss deadlines; the lock-step (--lockstep) holds",
    )


def _answers(command: list[str], timeout: float = 5.0) -> str | None:
    """The first line a command prints, or None if it fails or is not there."""
    if shutil.which(command[0]) is None:
        return None
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    if done.returncode != 0:
        return None
    return (done.stdout.strip().splitlines() or [""])[0]


def docker_findings() -> list[Finding]:
    client = _answers(["docker", "--version"])
    if client is None:
        return [
            Finding("docker", False, "not found", "docker compose up bench needs Docker Engine")
        ]
    engine = _answers(["docker", "info", "--format", "{{.ServerVersion}}"])
    compose = _answers(["docker", "compose", "version", "--short"])
    compose = compose and f"docker compose {compose}"
    compose = compose or _answers(["docker-compose", "--version"])
    out = [
        Finding(
            "docker",
            engine is not None,
            f"{client}; engine {engine or 'not reachable'}",
            "the compose rig can run"
            if engine
            else "start dockerd (or add yourself to the docker group) for docker compose",
        ),
        Finding(
            "compose",
            compose is not None,
            compose or "not found",
            "docker compose up --exit-code-from bench bench"
            if compose
            else "install compose (Debian: docker-compose, or the compose plugin)",
        ),
    ]
    return out


def browser_finding() -> Finding:
    names = ("chromium", "chromium-browser", "google-chrome")
    browser = next((shutil.which(b) for b in names if shutil.which(b)), None)
    driver = shutil.which("chromedriver")
    try:
        import selenium  # noqa: F401

        has_selenium = True
    except ImportError:
        has_selenium = False
    found = f"browser {browser or 'none'}, chromedriver {driver or 'none'}, " + (
        "selenium installed" if has_selenium else "no selenium"
    )
    return Finding(
        "browser",
        browser is not None,
        found,
        "bench run --live and bench monitor serve a page any browser opens; the page tests "
        "need chromium, chromedriver and selenium (pip install -e '.[browser]')",
    )


def python_finding() -> Finding:
    venv = sys.prefix != sys.base_prefix
    version = ".".join(map(str, sys.version_info[:3]))
    return Finding(
        "python",
        sys.version_info >= (3, 11),
        f"{version} at {sys.executable}" + (" (a virtual environment)" if venv else ""),
        "3.11 or newer is needed",
    )


def findings() -> list[Finding]:
    """Every probe of ``bench doctor``, in the order it prints them."""
    return [
        python_finding(),
        cores_finding(),
        *realtime_findings(scheduling()),
        cpu_latency_finding(),
        vcan_finding(),
        *docker_findings(),
        browser_finding(),
    ]
