# The bench, its nodes and their tools in one image; docker-compose.yml runs each node as its
# own service in one shared network namespace (see the README, "Docker").
#
# BASE_IMAGE: any Debian-like image with Python 3.11+ and pip on the PATH (CI builds a
# stand-in with debootstrap where the registry cannot be reached). Wheels in ./wheelhouse
# (`python -m pip wheel --wheel-dir wheelhouse .` on a machine with internet) make the
# install offline: pip then takes everything from there and never asks an index.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

RUN apt-get update \
    && apt-get install -y --no-install-recommends iproute2 kmod \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /bench
COPY wheelhouse/ /wheelhouse/
COPY pyproject.toml README.md ./
COPY bench ./bench
COPY plant ./plant
COPY brake_unit_emulator ./brake_unit_emulator
COPY estimator_node ./estimator_node
COPY dbc ./dbc
# editable: the DBC stays at dbc/bench.dbc where the bench looks for it
RUN if ls /wheelhouse/*.whl > /dev/null 2>&1; then \
        pip install --no-cache-dir --no-index --find-links /wheelhouse -e . ; \
    else \
        pip install --no-cache-dir -e . ; \
    fi \
    && rm -rf /wheelhouse
# compile the kernels into the image (numba's cache beside the sources): a short
# lock-step run and its report call every kernel a run and a report call (the nodes', the
# log decode's, the replayed estimators'), so no container compiles at start or at the end
RUN MPLBACKEND=Agg bench run --lockstep --scenario smoke --out /tmp/warm > /dev/null \
    && rm -rf /tmp/warm

ENV PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg
CMD ["bench", "--help"]
