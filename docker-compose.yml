# docker compose up bench: the HIL rig as one container per node, running seed condition C1;
# the report lands in ./runs/C1. All services share the network namespace of "bus", which
# creates vcan0 / vcan1 when the host kernel has vcan (CAP_NET_ADMIN, not privileged) and
# otherwise tells the others to use udp_multicast on the shared loopback.
#
# The node commands carry what `bench run` would pass them for C1 at the nominal 100 ms:
# a 0.21 s loop delay (2 x 100 ms + the 10 ms sensor window) for the WSP's compensation
# and the estimator's pressure alignment. SYS_NICE lets each node take SCHED_FIFO
# (--rt-priority auto, the default); where the host refuses it, a node says so in its report
# and runs on the normal scheduler.

x-node: &node
  image: braking-hil-bench
  build: .
  network_mode: "service:bus"
  cap_add: [SYS_NICE]
  depends_on:
    bus:
      condition: service_healthy
  restart: "no"

services:
  bus:
    image: braking-hil-bench
    build: .
    cap_add: [NET_ADMIN]
    command: ["bench", "bus", "setup", "--hold", "--status-file", "/tmp/bus-ready"]
    healthcheck:
      test: ["CMD", "test", "-f", "/tmp/bus-ready"]
      interval: 1s
      retries: 30

  gateway:
    <<: *node
    command: ["python", "-m", "bench.gateway", "--scenario", "C1"]

  plant:
    <<: *node
    command: ["plant-node", "--scenario", "C1"]

  brake_unit:
    <<: *node
    command: ["brake-unit-node", "--wsp-loop-delay", "0.21", "--startup-timeout", "600"]

  estimator:
    <<: *node
    command: ["estimator-node", "--transport", "auto", "--pressure-delay", "0.21"]

  bench:
    <<: *node
    depends_on:
      bus:
        condition: service_healthy
      gateway:
        condition: service_started
      plant:
        condition: service_started
      brake_unit:
        condition: service_started
      estimator:
        condition: service_started
    command: ["bench", "run", "--scenario", "C1", "--out", "/runs/C1",
              "--attach", "gateway,plant,brake_unit,estimator"]
    volumes:
      - ./runs:/runs
