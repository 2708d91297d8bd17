# ia_bench in a container: installs the project and runs its test suite.
#   docker build -t ia_bench .                        (CPU torch)
#   docker run --rm -v "$PWD/store:/store" -w /store ia_bench python -m ia_bench
FROM python:3.11-slim
ARG TORCH_SPEC="torch==2.13.0"
RUN apt-get update && apt-get install -y --no-install-recommends git && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/ia_bench
COPY . .
RUN pip install --no-cache-dir "${TORCH_SPEC}" && pip install --no-cache-dir -e ".[dev]"
RUN python -m pytest -q
CMD ["python", "-m", "ia_bench"]
