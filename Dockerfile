# ia_bench in a container. The default image is CUDA-capable (a CUDA runtime and PyTorch's CUDA
# wheels); a CPU image swaps both by build argument:
#   docker build -t ia_bench .                                                   # GPU
#   docker build -t ia_bench:cpu --build-arg BASE=python:3.11-slim \
#       --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cpu .           # CPU
# A sweep with the MLflow store and the stage cache on a mounted volume (the app writes both to
# its working directory, /store), then the MLflow UI on the same volume:
#   docker run --rm --gpus all -v "$PWD/store:/store" ia_bench \
#       python -m ia_bench -m --config-dir /opt/ia_bench/sweeps --config-name table1_encoders scale=mini pretrain.device=cuda
#   docker run --rm -p 5000:5000 -e MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false -v "$PWD/store:/store" ia_bench \
#       mlflow ui --host 0.0.0.0 --backend-store-uri sqlite:////store/mlflow.db --workers 1
ARG BASE=nvidia/cuda:12.4.1-cudnn-runtime-ubuntu22.04
FROM ${BASE}
ARG TORCH_INDEX=https://download.pytorch.org/whl/cu124
ARG TORCH_SPEC="torch>=2.4"
ARG RUN_TESTS=0

ENV DEBIAN_FRONTEND=noninteractive PIP_NO_CACHE_DIR=1 PYTHONUNBUFFERED=1
# The CUDA base has no Python of its own; python:3.11-slim has one (only git is added there).
RUN apt-get update \
    && apt-get install -y --no-install-recommends git \
    && (command -v python3 >/dev/null || apt-get install -y --no-install-recommends python3 python3-venv python3-pip) \
    && rm -rf /var/lib/apt/lists/*
RUN python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH

WORKDIR /opt/ia_bench
COPY . .
RUN pip install --index-url "${TORCH_INDEX}" "${TORCH_SPEC}" \
    && pip install -e ".[dev,launchers]"
# RUN_TESTS=1: the test suite at build time (about 10 minutes on 2 cores; no GPU needed)
RUN if [ "${RUN_TESTS}" = "1" ]; then python -m pytest -q; fi
WORKDIR /store
CMD ["python", "-m", "ia_bench"]
