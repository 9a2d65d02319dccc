# For hosts whose kernel gives real-time CPU time per cgroup (cgroup v1 with
# CONFIG_RT_GROUP_SCHED, where /sys/fs/cgroup/cpu/cpu.rt_runtime_us exists): there a
# container gets none unless dockerd was started with --cpu-rt-runtime (e.g. 950000) and the
# container asks for a share, so without this file every node runs on the normal scheduler.
#
#   docker compose -f docker-compose.yml -f docker-compose.rt.yml up --exit-code-from bench bench
#
# A container's share is what its SCHED_FIFO tasks may run per second before the kernel
# throttles them. The plant steps at 1 kHz and uses 0.15-0.25 of a core (23 % measured on a
# slow day of a 2-core machine, when 150 ms left it throttled: overruns and a degraded
# estimate), so it gets 350 ms; the others 150 ms, the estimator 100 ms (900 ms of dockerd's
# 950 in all). /dev/cpu_dma_latency lets a node keep idle cores from deep sleep while it
# runs (its wake-ups are then ~0.3 ms sooner), as on the host.

x-rt: &rt
  cpu_rt_runtime: 150000
  devices:
    - /dev/cpu_dma_latency

services:
  gateway: *rt
  plant:
    <<: *rt
    cpu_rt_runtime: 350000
  brake_unit: *rt
  estimator:
    <<: *rt
    cpu_rt_runtime: 100000
  bench: *rt
