# platoon: one image for every process of a run (world, agents, recorder).
#   docker build -f docker/Dockerfile -t platoon .
#   docker run --rm platoon --help
# Not built on the development machines, which cannot run Docker (see README).
FROM python:3.11-slim

# Wheels exist for every dependency on amd64 and arm64, so no compiler is installed.
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONUNBUFFERED=1

WORKDIR /opt/platoon
COPY pyproject.toml README.md ./
COPY protocol/ protocol/
COPY world/ world/
COPY agents/ agents/
COPY tools/ tools/
COPY src/platoon/ src/platoon/
RUN pip install . && useradd --create-home --uid 1000 platoon
COPY scenarios/ scenarios/

# Runs write here; the compose file mounts a volume on it.
RUN mkdir /data && chown platoon /data
VOLUME /data
USER platoon
EXPOSE 7447
ENTRYPOINT ["platoon"]
CMD ["--help"]
