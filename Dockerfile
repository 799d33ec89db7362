# LoopScope service image: the web app, and (same image) the Dask scheduler and workers.
#   docker build -t loopscope .
#   docker run -p 8000:8000 -v loopscope-data:/data -e LOOPSCOPE_ADMIN_TOKEN=... loopscope
# Any Debian-like image with Python 3.11 and pip will do as the base: CI, which
# reaches no image registry, passes one built from Debian's packages
# (docker/base-image.sh; README "Deployment").
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

# How pip reaches its index where the builder's network needs it (.ci/run passes the
# machine's own pip settings); unset, pip uses PyPI as usual.
ARG PIP_INDEX_URL
ARG PIP_EXTRA_INDEX_URL
ARG PIP_TRUSTED_HOST
ARG PIP_DEFAULT_TIMEOUT

# One BLAS thread per process: each process (the app's analyses, every Dask worker) runs one
# loop at a time and the processes fill the cores (issue 19: two OpenBLAS threads per process
# cost 2-3x the CPU per loop). The DASK_* settings are app.jobs.OWN_CLUSTER_CONFIG for the
# separate `dask scheduler` / `dask worker` processes of docker-compose.yml: no statistical
# profiler, slower housekeeping ticks (measured: scheduler and worker CPU per loop-day halved).
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/var/cache/loopscope/numba \
    LOOPSCOPE_DATA_DIR=/data/data \
    LOOPSCOPE_DB=sqlite:////data/loopscope.db \
    OPENBLAS_NUM_THREADS=1 \
    OMP_NUM_THREADS=1 \
    DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False \
    DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL=1s \
    DASK_DISTRIBUTED__ADMIN__SYSTEM_MONITOR__INTERVAL=5s \
    DASK_DISTRIBUTED__WORKER__MEMORY__MONITOR_INTERVAL=500ms

WORKDIR /opt/loopscope

# Dependencies first: this layer is rebuilt only when pyproject.toml changes.
COPY pyproject.toml ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

# Then the source (engine, service, dashboard) and the package itself, without deps.
COPY README.md ./
COPY engine ./engine
COPY app ./app
COPY static ./static
# Bytecode of the source compiled once here (PYTHONDONTWRITEBYTECODE: no process writes it
# later), so that each process start (a CLI run, a worker) does not compile ~30 modules.
RUN pip install --no-deps -e . \
    && python -m compileall -q engine app \
    && useradd --system --uid 10001 --create-home --home-dir /home/loopscope loopscope \
    && mkdir -p /data "$NUMBA_CACHE_DIR" \
    && chown loopscope:loopscope /data "$NUMBA_CACHE_DIR"

USER loopscope
# The numba cache, built now as the image's user: the engine's kernels compile here
# (a minute of CPU), not in every fresh container's first analyses (the app, the
# Dask workers and `loopscope analyze` all read NUMBA_CACHE_DIR). docker/warm_numba.py
# exercises every kernel and fails the build if a second pass would still compile.
COPY docker/warm_numba.py /tmp/warm_numba.py
RUN python /tmp/warm_numba.py
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]

CMD ["loopscope", "serve", "--host", "0.0.0.0", "--port", "8000"]
