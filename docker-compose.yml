# docker compose up --exit-code-from bench bench: the HIL rig as one container per node,
# running seed condition C1 (SCENARIO=C4 for another, BENCH_ARGS="--latency 50ms" for more
# of bench run's flags); the report lands in ./runs/SCENARIO-YYYYmmdd-HHMMSS. See the README,
# "Docker".
#
# All services share the network namespace of "bus", which creates vcan0 / vcan1 when the
# host kernel has vcan (CAP_NET_ADMIN, not privileged) and otherwise tells the others to use
# udp_multicast on the shared loopback. The node services run `bench agent NODE`: each waits
# for the bench service's run to publish its invitation in ./runs, runs its node with the
# command `bench run` gives it (the same as for a node it starts itself), writes its report
# into the run directory and exits with the run. SYS_NICE lets each node take SCHED_FIFO
# (--rt-priority auto); where the host refuses it, a node says so in its report and runs on
# the normal scheduler.

x-node: &node
  image: braking-hil-bench
  build: .
  network_mode: "service:bus"
  cap_add: [SYS_NICE]
  depends_on:
    bus:
      condition: service_healthy
  volumes:
    - ./runs:/bench/runs
  restart: "no"

services:
  bus:
    image: braking-hil-bench
    build: .
    cap_add: [NET_ADMIN]
    command: ["bench", "bus", "setup", "--hold", "--until-run-ends", "runs",
              "--status-file", "/tmp/bus-ready"]
    volumes:
      - ./runs:/bench/runs
    healthcheck:
      test: ["CMD", "test", "-f", "/tmp/bus-ready"]
      interval: 1s
      retries: 30

  gateway:
    <<: *node
    command: ["bench", "agent", "gateway"]

  plant:
    <<: *node
    command: ["bench", "agent", "plant"]

  brake_unit:
    <<: *node
    command: ["bench", "agent", "brake_unit"]

  estimator:
    <<: *node
    command: ["bench", "agent", "estimator"]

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
    command: >-
      bench run --scenario ${SCENARIO:-C1} ${BENCH_ARGS:-}
      --attach gateway,plant,brake_unit,estimator
