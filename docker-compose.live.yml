# The live page of a compose run (bench run --live): the monitor runs in the bench
# container, in the rig's network namespace, which belongs to the bus service, so the port
# is published there, on this machine's loopback only.
#
#   BENCH_ARGS="--live --live-host 0.0.0.0" \
#       docker compose -f docker-compose.yml -f docker-compose.live.yml up --exit-code-from bench bench
#
# then open http://127.0.0.1:8050/ while it runs.

services:
  bus:
    ports:
      - "127.0.0.1:8050:8050"
