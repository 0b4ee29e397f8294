# One image for every role: the server, a local-executor worker, and Ray head/worker nodes.
# GPU workers use the same image on a host with the NVIDIA container toolkit; torch sees the GPU through
# the device reservation in docker-compose.yml.
FROM python:3.11-slim-bookworm

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OMP_NUM_THREADS=1

# curl for the health checks; libgl/libvulkan for Gymnasium and ManiSkill rendering-free envs.
RUN apt-get update \
    && apt-get install -y --no-install-recommends curl libgl1 libglib2.0-0 libvulkan1 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY requirements.txt pyproject.toml ./
# Dependencies first so that a code change does not reinstall them; ray for the Ray executor and nodes.
RUN pip install -r requirements.txt ray==2.61.0
COPY . .
RUN pip install --no-deps -e .

RUN useradd --create-home --uid 1000 canary && mkdir -p /data /artifacts && chown canary /data /artifacts
USER canary
VOLUME ["/data", "/artifacts"]
EXPOSE 8000

# The server binds 0.0.0.0 inside the container; docker-compose.yml publishes it on the host's loopback.
CMD ["python", "-m", "server", "--host", "0.0.0.0", "--port", "8000", "--data", "/data"]
