# The simulated fleet client of docker/compose.yaml: the Python client's CLAMP-LF demo loop.
#   docker build -f docker/fleet-client.Dockerfile -t clamp-fleet-client .
# Any Python >= 3.10 image with pip will do as the base. Where none can be pulled (the machine
# this project is tested on), docker/smoke-test.sh builds a Debian one with debootstrap and
# installs from a host-built wheelhouse: --build-arg PYTHON_IMAGE=... PIP_NO_INDEX=1
# PIP_FIND_LINKS=/wheels, with the wheels mounted at /wheels (podman build -v).
ARG PYTHON_IMAGE=python:3.12-slim
FROM ${PYTHON_IMAGE}
# pip reads these from the environment; empty (the default) leaves PyPI as the index.
ARG PIP_NO_INDEX
ARG PIP_FIND_LINKS
WORKDIR /app
COPY clients/python /app/clients/python
# Installed as root into the image; it runs as 65532 (below).
RUN pip install --no-cache-dir --root-user-action=ignore /app/clients/python
USER 65532:65532
ENTRYPOINT ["python", "-m", "clamp_planner.demo"]
CMD ["--target", "127.0.0.1:50051", "--steps", "50"]
