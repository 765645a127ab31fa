# refcart: one image for the service, the tracker and the simulated carts (see docker-compose.yml).
#   docker build -t refcart .
#   docker run --rm refcart --help
# REFCART_PYTHON_IMAGE: the base (a Debian with `python` 3.11 and `pip` on PATH, pip free to install).
# `make compose-up` passes a debootstrapped one where no registry can be reached (docs/deploy-compose.md).
ARG REFCART_PYTHON_IMAGE=python:3.11-slim
FROM ${REFCART_PYTHON_IMAGE}

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/refcart
# dependencies first (pinned by constraints.txt), so a code change does not reinstall them
COPY pyproject.toml constraints.txt README.md ./
# REFCART_EXTRAS: optional dependency groups too, comma-separated (docker-compose's ros2-adapter: "ros2")
ARG REFCART_EXTRAS=""
# The machine's own CA certificates (docker/build-ca/*.crt, copied there at build time by scripts/compose.sh,
# never committed) and its package index (PIP_INDEX_URL, empty: pip's default): for pip behind a
# TLS-inspecting proxy.  The certificates serve the two pip installs only.
ARG PIP_INDEX_URL=""
COPY docker/build-ca/ /tmp/build-ca/
RUN if ls /tmp/build-ca/*.crt >/dev/null 2>&1; then \
        cat /etc/ssl/certs/ca-certificates.crt /tmp/build-ca/*.crt > /tmp/build-ca/bundle.pem \
        && export PIP_CERT=/tmp/build-ca/bundle.pem; fi \
    && if [ -z "$PIP_INDEX_URL" ]; then unset PIP_INDEX_URL; fi \
    && python -c "import os, tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; print(chr(10).join(p['dependencies'] + [d for e in os.environ['REFCART_EXTRAS'].split(',') if e for d in p['optional-dependencies'][e]]))" \
        > /tmp/requirements.txt \
    && pip install -c constraints.txt -r /tmp/requirements.txt

COPY control control
COPY planner planner
COPY traffic traffic
COPY offline offline
COPY wire wire
COPY session session
COPY process process
COPY tracker tracker
COPY robots robots
COPY service service
COPY clients clients
COPY refcart refcart
COPY examples examples
# (pip fetches the build backend: the same certificates and index, then they are removed)
RUN if [ -f /tmp/build-ca/bundle.pem ]; then export PIP_CERT=/tmp/build-ca/bundle.pem; fi \
    && if [ -z "$PIP_INDEX_URL" ]; then unset PIP_INDEX_URL; fi \
    && pip install --no-deps . \
    && rm -rf /tmp/build-ca \
    && useradd --system --create-home --uid 10001 refcart \
    && mkdir -p /data && chown refcart /data

USER refcart
WORKDIR /data
EXPOSE 8000
ENTRYPOINT ["refcart"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000", "--db", "/data/refcart.sqlite3"]
