# For hosts whose kernel gives real-time CPU time per cgroup (cgroup v1 with
# CONFIG_RT_GROUP_SCHED, where /sys/fs/cgroup/cpu/cpu.rt_runtime_us exists): there a
# container gets none unless dockerd was started with --cpu-rt-runtime (e.g. 950000) and the
# container asks for a share, so without this file every node runs on the normal scheduler.
#
#   docker compose -f docker-compose.yml -f docker-compose.rt.yml up --exit-code-from bench bench
#
# Each real-time node gets 150 ms of every second (five of them: 750 ms of dockerd's 950),
# several times what one uses at 1 kHz. /dev/cpu_dma_latency lets a node keep idle cores
# from deep sleep while it runs (its wake-ups are then ~0.3 ms sooner), as on the host.

x-rt: &rt
  cpu_rt_runtime: 150000
  devices:
    - /dev/cpu_dma_latency

services:
  gateway: *rt
  plant: *rt
  brake_unit: *rt
  estimator: *rt
  bench: *rt
