# The swarmbed image: every process of a run (router, world, radio, agent, record) from one
# image whose entry point is `swarmbed`.
#
# The build context is not the repository: `swarmbed deploy image` writes it (or
# `swarmbed deploy image --context-only DIR`), with
#   requirements.txt   the runtime dependencies, pinned by the checkout's constraints.txt (the lock)
#   wheels/            a wheel for each of them (installed with --no-index: no network needed)
#   project/           the project's own wheel
# Where a registry is reachable:  docker build --build-arg BASE_IMAGE=python:3.11-slim -t swarmbed:X DIR
# Where none is (this project's machines), `swarmbed deploy image` makes the base from
# Debian's packages with mmdebstrap + docker import and passes it as BASE_IMAGE.
# Any base with python3 >= 3.11 and its venv module works.

ARG BASE_IMAGE=python:3.11-slim

# Stage 1, the dependencies: its own stage so the wheels never reach the final image, and
# its own layer cache, reused until requirements.txt or a wheel changes.
FROM ${BASE_IMAGE} AS deps
RUN python3 -m venv /opt/swarmbed
COPY requirements.txt /tmp/build/requirements.txt
COPY wheels/ /tmp/build/wheels/
RUN /opt/swarmbed/bin/pip install --no-cache-dir --no-index --find-links /tmp/build/wheels \
        --disable-pip-version-check -r /tmp/build/requirements.txt

# Stage 2, the runtime: the dependency venv as one layer, then the project's wheel (small,
# rebuilt whenever the code changes).
FROM ${BASE_IMAGE}
COPY --from=deps /opt/swarmbed /opt/swarmbed
COPY project/ /tmp/project/
RUN /opt/swarmbed/bin/pip install --no-cache-dir --no-index --no-deps --disable-pip-version-check \
        /tmp/project/*.whl \
    && rm -rf /tmp/project
# HOME in /tmp: containers run as the caller's uid (compose) or 10001 (Kubernetes), with no
# passwd entry and a read-only root; /tmp is their tmpfs.
ENV PATH=/opt/swarmbed/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    HOME=/tmp
WORKDIR /tmp
ENTRYPOINT ["swarmbed"]
CMD ["--help"]
