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

# dependencies first (layer cache): the pinned list of pyproject.toml, installed without the sources
COPY pyproject.toml README.md ./
RUN python -c "import tomllib; d = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
print('\n'.join(d['dependencies']))" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt

# the product (editable install keeps alembic.ini and migrations/ next to the packages)
COPY alembic.ini ./
COPY migrations ./migrations
COPY estimator ./estimator
COPY simulator ./simulator
COPY recording ./recording
COPY atcbias ./atcbias
COPY api ./api
COPY worker ./worker
COPY cli ./cli
RUN pip install --no-deps -e . \
    && useradd --create-home --uid 10001 atc \
    && mkdir -p /data \
    && chown atc:atc /data

USER atc
VOLUME ["/data"]
EXPOSE 8000

# default: the API; the worker and the migration job override the command
CMD ["atcbias", "api", "--host", "0.0.0.0", "--port", "8000"]
