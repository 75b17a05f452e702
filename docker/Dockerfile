# doorkit service image: FastAPI + viser, CPU-only torch and Open3D, non-root, data in the /data volume.
# Build from the repository root (options and measured size: docs/containers.md):
#   docker build -f docker/Dockerfile -t doorkit .
#   --build-arg BASE=IMAGE             any Debian bookworm image, with or without Python
#                                      (make docker-test: localhost/debian-base:bookworm, made by debootstrap)
#   --secret id=ca,src=BUNDLE          a TLS-intercepting proxy's CA bundle for pip; never stored in the image
#   --build-context wheels=DIR         a folder of local wheels (pip find-links), e.g. the CPU torch wheel
#   --build-arg TORCH_INDEX_URL=URL    where CPU torch comes from ("" = PyPI and the wheels folder only)
#   --build-arg PIP_INDEX_URL=URL      a PyPI mirror
# Run: docker run -e DOORKIT_API_TOKEN=... -v doorkit-data:/data -p 127.0.0.1:8000:8000 doorkit
ARG BASE=python:3.11-slim-bookworm

# Empty unless the build names a folder: --build-context wheels=DIR.
FROM scratch AS wheels

# What the service needs at run time: libusb-1.0 and libgomp for open3d, and libGL/libEGL, which open3d
# links but never calls here (it renders nothing): the GL dispatch libraries are unpacked from Debian's
# libgl1/libglx0/libegl1 without the Mesa drivers those packages pull in (LLVM, DRI: ~260 MB).
# A base without Python (plain Debian) gets Debian's python3.11; the python image keeps its own.
FROM ${BASE} AS runtime
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates libusb-1.0-0 libgomp1 libglvnd0 libx11-6 \
 && { command -v python3 >/dev/null || apt-get install -y --no-install-recommends python3 python3-venv; } \
 && cd /tmp && apt-get download libgl1 libglx0 libegl1 && for deb in ./*.deb; do dpkg-deb -x "$deb" /; done \
 && rm -f ./*.deb && ldconfig && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH

# The virtual environment, built apart so that what is trimmed from it never reaches a layer.
FROM runtime AS venv
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG PIP_INDEX_URL=https://pypi.org/simple
RUN apt-get update && apt-get install -y --no-install-recommends binutils && rm -rf /var/lib/apt/lists/*
RUN python3 -m venv /opt/venv
# CPU torch first, pinned, so nothing below pulls a CUDA build: 2.13.0+cpu (the CPU index or the
# wheels folder) sorts above PyPI's 2.13.0. The CA secret, if given, is read where it is mounted.
RUN --mount=type=secret,id=ca --mount=type=bind,from=wheels,target=/wheels \
    if [ -s /run/secrets/ca ]; then export PIP_CERT=/run/secrets/ca; fi \
 && pip install --find-links /wheels ${TORCH_INDEX_URL:+--extra-index-url "$TORCH_INDEX_URL"} torch==2.13.0
# pyproject.toml's dependencies, with open3d-cpu for open3d: the same Open3D without its CUDA kernels
# (320 MB instead of 900 MB installed). setuptools and wheel for the offline editable install below.
COPY pyproject.toml /tmp/
RUN --mount=type=secret,id=ca --mount=type=bind,from=wheels,target=/wheels \
    if [ -s /run/secrets/ca ]; then export PIP_CERT=/run/secrets/ca; fi \
 && python3 -c "import tomllib; print(*tomllib.load(open('/tmp/pyproject.toml', 'rb'))['project']['dependencies'], sep='\n')" \
    | sed -E 's/^open3d([<>=]|$)/open3d-cpu\1/' > /tmp/requirements.txt \
 && pip install --find-links /wheels -r /tmp/requirements.txt 'setuptools>=69' wheel
# Not needed to run: C/C++ headers, the packages' own test suites, torch's test programs, Open3D's
# TensorFlow/PyTorch ops (open3d.ml, unused); torch's libraries lose their symbol tables.
RUN site=/opt/venv/lib/python3.11/site-packages \
 && rm -rf "$site/cmeel.prefix/include" "$site/torch/include" "$site/torch/test" \
           "$site"/torch/bin/*[Tt]est* "$site"/torch/bin/protoc* "$site"/open3d/open3d_*_ops.so \
 && find "$site" -type d -name tests -prune -exec rm -rf {} + \
 && strip --strip-unneeded "$site"/torch/lib/*.so

FROM runtime
COPY --from=venv /opt/venv /opt/venv
WORKDIR /opt/doorkit
COPY pyproject.toml README.md LICENSE ./
COPY pipeline ./pipeline
COPY app ./app
COPY web ./web
COPY maps ./maps
# Editable, as make deps does: the package's root stays /opt/doorkit, so web/ and maps/ are found there.
# Fail the build, not the first request, if a compiled dependency cannot load here.
RUN pip install --no-deps --no-build-isolation --no-index -e . && doorkit --help >/dev/null \
 && python3 -c "import open3d, torch, pinocchio, ompl, onnxruntime, cv2, mujoco, foxglove, mcap"

RUN useradd --uid 10001 --create-home --home-dir /home/doorkit doorkit \
 && mkdir -p /data && chown doorkit:doorkit /data
USER doorkit
# the container publishes the 3D view too (outside it viser would stay on loopback): both need the token
ENV DOORKIT_DATA_DIR=/data DOORKIT_HOST=0.0.0.0 DOORKIT_PORT=8000 DOORKIT_VISER_HOST=0.0.0.0
VOLUME ["/data"]
EXPOSE 8000 8081

HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 CMD ["python3", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/api/health' % os.environ.get('DOORKIT_PORT', '8000'), timeout=4)"]
# A bind off loopback needs DOORKIT_API_TOKEN: doorkit serve refuses open writes there (exit 2).
CMD ["sh", "-c", "exec doorkit serve --host \"$DOORKIT_HOST\" --port \"$DOORKIT_PORT\""]
