# The simulated fleet client of docker/compose.yaml: the Python client's CLAMP-LF demo loop.
#   docker build -f docker/fleet-client.Dockerfile -t clamp-fleet-client .
FROM python:3.12-slim
WORKDIR /app
COPY clients/python /app/clients/python
RUN pip install --no-cache-dir /app/clients/python
USER 65532:65532
ENTRYPOINT ["python", "-m", "clamp_planner.demo"]
CMD ["--target", "127.0.0.1:50051", "--steps", "50"]
