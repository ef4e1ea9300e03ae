# atc-bias-estimator service image: one image for the API, the workers and the migration job
# (docker-compose.yml picks the command). Build: docker build -t atc-bias-estimator .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    ATCBIAS_DATA_DIR=/data

WORKDIR /app

# dependencies first (layer cache): the exact versions of requirements.lock (the product's dependencies with
# its [service] and [s3] extras; no test or lint tools)
COPY requirements.lock ./
RUN pip install -r requirements.lock

# the product: a wheel install without dependencies (the migrations are a package of it); the sources go after
COPY pyproject.toml README.md /tmp/src/
COPY migrations /tmp/src/migrations
COPY estimator /tmp/src/estimator
COPY simulator /tmp/src/simulator
COPY recording /tmp/src/recording
COPY atcbias /tmp/src/atcbias
COPY api /tmp/src/api
COPY worker /tmp/src/worker
COPY cli /tmp/src/cli
COPY htmlreport /tmp/src/htmlreport
RUN pip install --no-deps /tmp/src \
    && rm -rf /tmp/src \
    && useradd --create-home --uid 10001 atc \
    && mkdir -p /data \
    && chown atc:atc /data

USER atc
VOLUME ["/data"]
EXPOSE 8000

# default: the API; the worker and the migration job override the command
CMD ["atcbias", "api", "--host", "0.0.0.0", "--port", "8000"]
