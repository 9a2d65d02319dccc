# The bench, its nodes and their tools in one image; docker-compose.yml runs each node as its
# own service in one shared network namespace (see the README, "Docker").
FROM python:3.11-slim

RUN apt-get update \
    && apt-get install -y --no-install-recommends iproute2 kmod \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /bench
COPY pyproject.toml README.md ./
COPY bench ./bench
COPY plant ./plant
COPY brake_unit_emulator ./brake_unit_emulator
COPY estimator_node ./estimator_node
COPY dbc ./dbc
# editable: the DBC stays at dbc/bench.dbc where the bench looks for it
RUN pip install --no-cache-dir -e .

ENV PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg
CMD ["bench", "--help"]
