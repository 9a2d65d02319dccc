"""bench doctor's probes and the remedy a failed run names, on file trees made here (the
kernel's files as a container, a cgroup-v1 host or a cgroup-v2 host shows them) and on
this machine itself."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.machine import (
    FALLBACK_TIME_SCALE,
    Scheduling,
    container_kind,
    cpu_cgroup_dir,
    realtime_remedy,
    scheduling,
    time_scale_for,
    try_fifo,
)
from bench.rig.supervisor import deadline_verdict


def _tree(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_a_docker_container_on_cgroup_v1_without_a_real_time_budget(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            ".dockerenv": "",
            "proc/1/cgroup": "4:cpu,cpuacct:/docker/abc\n1:name=systemd:/docker/abc\n",
            "proc/self/cgroup": "4:cpu,cpuacct:/docker/abc\n",
            "proc/self/status": "Name:\tpython\nCapEff:\t00000000a80425fb\n",
            # the container sees its own cgroup at the mount point
            "sys/fs/cgroup/cpu,cpuacct/cpu.rt_runtime_us": "0\n",
        },
    )
    assert container_kind(root) == "docker"
    assert cpu_cgroup_dir(root) == ("v1", root / "sys/fs/cgroup/cpu,cpuacct")
    s = scheduling(root, fifo=(False, "Operation not permitted"))
    assert s.rt_group_sched and s.rt_runtime_us == 0 and s.container == "docker"
    remedy = realtime_remedy(s)
    assert "--cpu-rt-runtime" in remedy and "docker-compose.rt.yml" in remedy
    assert ("rtprio" in remedy) is not s.root  # a user that is not root needs a limit too


def test_a_host_on_cgroup_v1_is_not_taken_for_a_container(tmp_path: Path) -> None:
    """A machine built from an image keeps /.dockerenv; its cgroups are the host's."""
    root = _tree(
        tmp_path,
        {
            ".dockerenv": "",
            "proc/1/cgroup": "1:cpu:/\n0::/\n",
            "proc/self/cgroup": "1:cpu:/user.slice\n",
            "sys/fs/cgroup/cpu/user.slice/cpu.rt_runtime_us": "950000\n",
        },
    )
    assert container_kind(root) == ""
    s = scheduling(root, fifo=(True, ""))
    assert s.rt_runtime_us == 950000 and realtime_remedy(s) == ""


def test_a_docker_container_on_cgroup_v2(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            ".dockerenv": "",
            "proc/1/cgroup": "0::/\n",
            "sys/fs/cgroup/cgroup.controllers": "cpu io memory\n",
        },
    )
    assert container_kind(root) == "docker"
    s = scheduling(root, fifo=(False, "Operation not permitted"))
    assert s.cgroup == "v2" and not s.rt_group_sched
    root_user = Scheduling(**{**s.__dict__, "root": True})
    assert "SYS_NICE" in realtime_remedy(root_user)
    plain_user = Scheduling(**{**s.__dict__, "root": False})
    assert "rtprio" in realtime_remedy(plain_user)


def test_an_ordinary_user_on_a_host_is_told_how_to_get_real_time(tmp_path: Path) -> None:
    root = _tree(tmp_path, {"sys/fs/cgroup/cgroup.controllers": "cpu\n"})
    s = Scheduling(**{**scheduling(root, (False, "x")).__dict__, "root": False})
    assert s.container == "" and not s.cap_sys_nice
    remedy = realtime_remedy(s)
    assert "CAP_SYS_NICE" in remedy and "rtprio" in remedy and "limits.d" in remedy


def _report(ticks: int, overruns: int, policy: str) -> dict:
    return {
        "report": {
            "ticks": ticks,
            "overruns": overruns,
            "lateness": {"p99_ms": 0.9},
            "rt_policy": policy,
        }
    }


def test_a_failed_run_on_the_normal_scheduler_names_the_cause_and_the_remedy() -> None:
    refused = "SCHED_OTHER (SCHED_FIFO not permitted: [Errno 1] Operation not permitted)"
    nodes = {
        "gateway": _report(64000, 1470, refused),
        "plant": _report(88000, 5368, refused),
        "estimator": _report(17000, 3, refused),
    }
    ok, line = deadline_verdict(nodes, 0.02, "train stopped", remedy=lambda: "DO THIS")
    assert not ok and "\n" not in line
    assert "gateway, plant ran on the normal scheduler because SCHED_FIFO was refused" in line
    assert line.endswith(": DO THIS")
    # on SCHED_FIFO, or on the normal scheduler by choice, there is nothing to remedy
    for policy in ("SCHED_FIFO 12", "SCHED_OTHER (--rt-priority off)"):
        nodes = {"plant": _report(88000, 5368, policy)}
        ok, line = deadline_verdict(nodes, 0.02, "x", remedy=lambda: "DO THIS")
        assert not ok and "normal scheduler" not in line and "DO THIS" not in line


def test_try_fifo_leaves_this_process_as_it_was() -> None:
    import os

    before = os.sched_getscheduler(0)
    granted, refusal = try_fifo()
    assert os.sched_getscheduler(0) == before
    assert granted == (refusal == "")


def test_bench_doctor_prints_every_probe() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "bench", "doctor", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    names = [f["name"] for f in json.loads(done.stdout)]
    for probe in ("python", "cores", "SCHED_FIFO", "cgroup", "cpu_dma_latency", "vcan"):
        assert probe in names
    assert "docker" in names and "browser" in names
    text = subprocess.run(
        [sys.executable, "-m", "bench", "doctor"], capture_output=True, text=True, timeout=60
    ).stdout
    assert "SCHED_FIFO" in text and "cgroup" in text


@pytest.mark.parametrize("granted", [True, False])
def test_the_fifo_finding_follows_what_the_kernel_said(granted: bool) -> None:
    s = scheduling(fifo=(granted, "" if granted else "Operation not permitted"))
    assert s.fifo is granted
    assert (realtime_remedy(s) == "") is granted


def test_the_time_scale_falls_back_only_where_sched_fifo_is_refused(tmp_path: Path) -> None:
    root = _tree(tmp_path, {"sys/fs/cgroup/cgroup.controllers": "cpu\n"})
    refused = Scheduling(**{**scheduling(root, (False, "Operation not permitted")).__dict__})
    granted = Scheduling(**{**refused.__dict__, "fifo": True, "refusal": ""})
    scale, why = time_scale_for(None, "auto", refused)
    assert scale == FALLBACK_TIME_SCALE < 1.0
    assert "Operation not permitted" in why and realtime_remedy(refused) in why
    assert time_scale_for(None, "auto", granted) == (1.0, "")
    # asked for: kept, whatever the machine gives
    assert time_scale_for(1.0, "auto", refused) == (1.0, "")
    assert time_scale_for(0.25, "auto", granted) == (0.25, "")
    # the normal scheduler by choice (or a priority that must succeed) is no refusal
    assert time_scale_for(None, "off", refused) == (1.0, "")
    assert time_scale_for(None, 20, refused) == (1.0, "")
