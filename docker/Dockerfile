# A clean Debian 12 machine like the one the project is built and tested on (SPEC.md section 8).
# Build from the repository root:  docker build -f docker/Dockerfile -t cqtd .
FROM debian:12

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive LANG=C.UTF-8
# torch from PyPI pulls several GB of CUDA libraries; PyTorch's CPU index offers the same
# version as `<version>+cpu`, which pip then prefers.
ENV PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu
WORKDIR /repo

# The Debian packages in their own layer, so that source changes do not reinstall them
# (scripts/setup.sh would install the same list; here it then finds them all present).
COPY docker/ros-packages.txt docker/ros-packages.txt
RUN apt-get update \
 && sed -e 's/#.*//' docker/ros-packages.txt | xargs apt-get install -y --no-install-recommends \
 && rm -rf /var/lib/apt/lists/*

# .venv, Python requirements, the core (editable) and the catkin workspace
COPY . .
RUN scripts/setup.sh && rm -rf /root/.cache/pip

CMD ["make", "test"]
