# doorkit service image: FastAPI + viser, CPU-only torch. Build from the repository root:
#   docker build -f docker/Dockerfile -t doorkit .
FROM python:3.11-slim-bookworm

# open3d needs libusb-1.0 and libgomp; curl for the health check
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 libgl1 libglib2.0-0 curl \
 && rm -rf /var/lib/apt/lists/*

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /opt/doorkit

# CPU torch first, pinned, so the project install below never pulls a CUDA build.
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
RUN pip install --index-url "${TORCH_INDEX_URL}" torch==2.13.0

COPY pyproject.toml README.md LICENSE ./
COPY pipeline ./pipeline
COPY app ./app
COPY web ./web
COPY maps ./maps
RUN pip install .

RUN useradd --system --create-home --home-dir /home/doorkit doorkit \
 && mkdir -p /data && chown doorkit /data
USER doorkit
ENV DOORKIT_DATA_DIR=/data DOORKIT_WEB_DIR=/opt/doorkit/web DOORKIT_DEMO_MAP_DIR=/opt/doorkit/maps/office
VOLUME ["/data"]
EXPOSE 8000 8081

HEALTHCHECK --interval=10s --timeout=3s --start-period=30s CMD curl -fsS http://127.0.0.1:8000/api/health || exit 1
# Binding 0.0.0.0 needs DOORKIT_API_TOKEN (doorkit serve refuses open writes off loopback).
CMD ["doorkit", "serve", "--host", "0.0.0.0", "--port", "8000"]
